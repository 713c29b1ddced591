# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_goto X Y Z``: send the carrier to a point and wait until it is there.

Examples::

    ccpr_goto 1.2 0.9 -0.9
    ccpr_goto 1.5 0.6 -0.6 --timeout 20 --namespace ccpr
    ccpr_goto --preset paper_end          # a named goal from `presets:` in ccpr.yaml

It publishes one ``carrier_goal`` (``geometry_msgs/PointStamped`` in the world frame) once the
trajectory generator has subscribed (so the goal is not lost), shows the distance left from
``carrier_position``, and exits

* 0 when the carrier is within ``trajectory.goal_tolerance`` of the goal,
* 1 when the trajectory generator rejects the goal (its reason is printed), or the move is
  stopped (``~/stop``) or replaced by another goal before arrival,
* 2 on bad arguments or a bad parameter file,
* 3 on timeout (the carrier did not arrive in time),
* 4 when nothing subscribes to ``carrier_goal`` (no graph running in this ROS domain).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Sequence

import numpy as np

from ccpr_ros.ros.graph import namespace_argument

EXIT_ARRIVED = 0
EXIT_REJECTED = 1
EXIT_TIMEOUT = 3
EXIT_NO_GRAPH = 4


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ccpr_goto', description='Send the carrier to a point and wait until it is there.',
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split('\n\n', 1)[1])
    for axis in 'XYZ':
        parser.add_argument(axis, type=float, nargs='?',
                            help=f'goal {axis.lower()} in the world frame [m]')
    parser.add_argument('--preset', default=None, metavar='NAME',
                        help='go to a named goal of `presets:` in the rig file instead')
    parser.add_argument('--timeout', type=float, default=None,
                        help='seconds to wait for arrival (default: move time + 10 s)')
    parser.add_argument('--namespace', default='ccpr', type=namespace_argument,
                        help='graph namespace (default: ccpr)')
    parser.add_argument('--params-file', default=None,
                        help='rig file for the tolerance and limits (default: shipped ccpr.yaml)')
    parser.add_argument('--frame', default=None, help='frame of the goal (default: world frame)')
    parser.add_argument('--wait', type=float, default=10.0,
                        help='seconds to wait for the trajectory generator (default: 10)')
    parser.add_argument('--quiet', action='store_true', help='no progress output')
    return parser


def move_time(distance: float, max_speed: float, max_acceleration: float) -> float:
    """Duration of a trapezoidal (or triangular) move from rest to rest [s]."""
    ramp = max_speed / max_acceleration
    if distance <= max_speed * ramp:
        return 2.0 * math.sqrt(distance / max_acceleration)
    return distance / max_speed + ramp


def stamp_text(stamp) -> str:
    """A stamp as the trajectory generator writes it in ``goal_status`` (``sec.nanosec``)."""
    return f'{stamp.sec}.{stamp.nanosec:09d}'


class GoalStatusListener:
    """Follows ``trajectory_generator/goal_status`` for one goal (matched by its stamp).

    The status is latched, so a status about an older goal arrives first; it is ignored because
    its ``stamp`` value differs. Only the trajectory generator's own status is heard
    (:class:`~ccpr_ros.ros.source_guard.SourceGuard`): a "rejected" from any other node is
    ignored and named.
    """

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus

        from ccpr_ros.ros import qos
        from ccpr_ros.ros.source_guard import SourceGuard
        self._stamp: str | None = None
        self.state: str | None = None
        self.message = ''
        self.available = False
        self.topic = node.resolve_topic_name('trajectory_generator/goal_status')
        self.sources = SourceGuard(node)
        self.sources.subscribe(DiagnosticStatus, self.topic, self._on_status, qos.LATCHED,
                               source_topic='trajectory_generator/goal_status')

    def expect(self, goal) -> None:
        """Listen for the status of ``goal`` (a PointStamped about to be published)."""
        self._stamp = stamp_text(goal.header.stamp)
        self.state = None

    def _on_status(self, msg) -> None:
        self.available = True
        values = {kv.key: kv.value for kv in msg.values}
        if self._stamp is None:
            return
        if values.get('stamp') != self._stamp:
            if self.accepted and values.get('state') == 'accepted':
                self.state, self.message = 'superseded', (
                    f"another goal ({values.get('x')}, {values.get('y')}, {values.get('z')}) "
                    'replaced this one')
            return
        self.state = values.get('state')
        self.message = msg.message

    @property
    def accepted(self) -> bool:
        return self.state in ('accepted', 'reached')

    def rejection(self) -> str | None:
        """The generator's reason if it refused the goal, else ``None``."""
        if self.state == 'rejected':
            return self.message.removeprefix('rejected: ') or 'no reason given'
        if self.state in ('stopping', 'stopped'):
            return f'the move was stopped (~/stop): {self.message}'
        if self.state in ('aborted', 'failed'):
            return f'the move {self.message}'
        if self.state == 'superseded':
            return self.message
        return None


class Progress:
    """One updating line on a terminal, a line a second otherwise."""

    def __init__(self, quiet: bool, stream=sys.stderr, every: float = 1.0) -> None:
        self.quiet = quiet
        self.every = every  # [s] between lines when not on a terminal
        self.stream = stream
        self.tty = stream.isatty()
        self._last = 0.0
        self._width = 0

    def show(self, text: str) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            if now - self._last >= 0.1:
                self.stream.write('\r' + text.ljust(self._width))
                self.stream.flush()
                self._width = len(text)
                self._last = now
        elif now - self._last >= self.every:
            self.stream.write(text + '\n')
            self.stream.flush()
            self._last = now

    def done(self, text: str) -> None:
        """Clear the progress line and print ``text`` (errors to stderr)."""
        if self.tty and not self.quiet:
            self.stream.write('\r' + ' ' * self._width + '\r')
            self.stream.flush()
        if text:
            print(text, file=sys.stderr if text.startswith('ccpr_goto: ') else sys.stdout)


def goto(goal: Sequence[float], *, namespace: str = 'ccpr', timeout: float | None = None,
         params_file: str | None = None, frame: str | None = None, wait: float = 10.0,
         quiet: bool = False) -> int:
    """Send one goal and wait for arrival; return the exit code (see the module docstring)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ccpr_ros.core.rig.config import load_rig

    rig = load_rig(params_file)
    tolerance = rig.trajectory.goal_tolerance
    frame = frame or rig.world_frame
    target = np.asarray(goal, dtype=float)
    progress = Progress(quiet)

    rclpy.init(args=['--ros-args', '--disable-rosout-logs'])
    node = rclpy.create_node(f'ccpr_goto_{os.getpid()}', namespace=namespace,
                             start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        from geometry_msgs.msg import PointStamped

        from ccpr_ros.ros import qos
        from ccpr_ros.ros.diagnostics import ConsumerMatch

        latest: dict[str, np.ndarray] = {}

        def on_position(msg: PointStamped) -> None:
            latest['p'] = np.array([msg.point.x, msg.point.y, msg.point.z])

        from ccpr_ros.ros.source_guard import SourceGuard
        SourceGuard(node).subscribe(PointStamped, 'carrier_position', on_position, qos.STATE_SUB)
        status = GoalStatusListener(node)
        # the goal goes out once the trajectory generator reports that it has matched this
        # publisher (a goal sent before would be lost to it): its count is heard first
        consumer = ConsumerMatch(node)
        deadline = time.monotonic() + wait
        while not consumer.heard() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        consumer.expect('carrier_goal')
        publisher = node.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
        topic = publisher.topic_name
        deadline = max(deadline, time.monotonic() + 2.0)  # a moment for the new publisher
        while publisher.get_subscription_count() == 0 or 'p' not in latest \
                or not consumer.matched():
            if time.monotonic() > deadline:
                if publisher.get_subscription_count() and 'p' in latest:
                    print(f'ccpr_goto: warning: /{consumer.consumer} has not reported that it '
                          f'hears {topic} after {wait:.0f} s: sending anyway', file=sys.stderr)
                    break
                missing = (f'nothing subscribes to {topic}'
                           if publisher.get_subscription_count() == 0
                           else f'nothing publishes {node.resolve_topic_name("carrier_position")}')
                progress.done(f'ccpr_goto: error: {missing} after {wait:.0f} s: is the graph '
                              f'running in namespace {namespace!r} and ROS_DOMAIN_ID '
                              f"{os.environ.get('ROS_DOMAIN_ID', '0')}? (ccpr_bringup sim)")
                return EXIT_NO_GRAPH
            executor.spin_once(timeout_sec=0.05)

        start = latest['p']
        distance0 = float(np.linalg.norm(target - start)) if np.all(np.isfinite(target)) else 0.0
        if timeout is None:
            timeout = move_time(distance0, rig.trajectory.max_speed,
                                rig.trajectory.max_acceleration) + 10.0

        msg = PointStamped()
        msg.header.frame_id = frame
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in target)
        status.expect(msg)
        publisher.publish(msg)
        sent = time.monotonic()
        if not quiet:
            print(f'goal {np.round(target, 4).tolist()} m sent on {topic}, '
                  f'{distance0:.3f} m away (tolerance {tolerance * 1e3:.1f} mm)', file=sys.stderr)

        while True:
            executor.spin_once(timeout_sec=0.02)
            elapsed = time.monotonic() - sent
            rejection = status.rejection()
            if rejection is not None:
                progress.done(f'ccpr_goto: goal not reached: {rejection}'
                              if status.state != 'rejected'
                              else f'ccpr_goto: goal rejected: {rejection}')
                return EXIT_REJECTED
            left = float(np.linalg.norm(target - latest['p']))
            if left <= tolerance and (status.accepted or elapsed > 1.0 or not status.available):
                progress.done(f'arrived at {np.round(latest["p"], 4).tolist()} m in '
                              f'{elapsed:.2f} s ({left * 1e3:.2f} mm from the goal)')
                return EXIT_ARRIVED
            if elapsed > timeout:
                progress.done(f'ccpr_goto: timeout: the carrier is still {left * 1e3:.1f} mm '
                              f'from the goal after {timeout:.1f} s (tolerance '
                              f'{tolerance * 1e3:.1f} mm)')
                return EXIT_TIMEOUT
            done = 1.0 - left / distance0 if distance0 > 0 else 1.0
            bar = '#' * int(20 * min(max(done, 0.0), 1.0))
            progress.show(f'[{bar:<20}] {left:.3f} m left, {elapsed:4.1f} s')
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def goal_point(point: Sequence[float | None], preset: str | None, params_file: str | None
               ) -> np.ndarray:
    """The goal of the command line: X Y Z, or the preset's point from the rig file.

    :raises CcprError: for a preset that does not exist (naming those that do), or for both
        or neither of a point and a preset.
    """
    from ccpr_ros.core.rig.config import load_rig
    from ccpr_ros.core.rig.errors import ConfigError
    given = [v for v in point if v is not None]
    if preset is None:
        if len(given) != 3:
            raise ConfigError('give the goal as X Y Z (three numbers) or --preset NAME')
        return np.asarray(point, dtype=float)
    if given:
        raise ConfigError(f'give either X Y Z or --preset {preset}, not both')
    presets = load_rig(params_file).presets
    if preset not in presets:
        raise ConfigError(f'no preset {preset!r} in the rig file; presets: '
                          f'{", ".join(sorted(presets)) or "none (add presets: to ccpr.yaml)"}')
    return presets[preset]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ccpr_goto``; returns the process exit code."""
    args = _parser().parse_args(argv)
    from ccpr_ros.core.rig.errors import CcprError
    try:
        point = goal_point((args.X, args.Y, args.Z), args.preset, args.params_file)
        return goto(point, namespace=args.namespace, timeout=args.timeout,
                    params_file=args.params_file, frame=args.frame, wait=args.wait,
                    quiet=args.quiet)
    except CcprError as exc:
        print(f'ccpr_goto: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('ccpr_goto: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
