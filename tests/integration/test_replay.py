# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Record and replay through the real nodes: a session flown on a lockstep sim graph (goals, a
stick on ``cmd_vel``, a stamped moving subject) is recorded by ``ccpr_record --use-sim-time``,
replayed by ``ccpr_replay --use-sim-time`` on a fresh lockstep graph, and the replayed carrier
path repeats the recorded one within 1 mm.

The metric: in both runs the test's client keeps every ``carrier_position`` (the plant's stamps,
graph time) and ``carrier_setpoint``; each run's time is counted from the tick at which its
reference first leaves the start (the first command taking effect); over the samples both runs have
at the same such time, the largest distance between the two carriers. (The bag of the first run
holds the same carrier path; the client reads it live because a recorder on a loaded host falls
seconds behind a lockstep graph and is cut short when stopped.) Both graphs run in lockstep, so the
physics do not depend on the host's load, and the trajectory generator takes each stamped command
at the tick its stamp names plus ``command_delay`` (0.05 s, 25 ticks), not at the tick DDS delivers
it, which depends on the load (one tick late moves a command's effect by ``max_speed * dt`` = 0.6
mm: 0.59-1.45 mm on three runs before). The margin: the session stamps its commands ``AHEAD`` of
its clock and the replay sends them 0.5 s ahead of their moved stamps, so a command is late only if
its sender lags the lockstep clock by more than 0.30 s (session) or 0.55 s (replay) of graph time;
the node counts late ones ('commands late (sim time)'), and the test reports them. Measured: 0.002
to 0.29 mm max over 7 runs beside a fresh-clone CI run with two CPU hogs, 0 commands late.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/conftest.py

import contextlib  # noqa: E402
from pathlib import Path  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from typing import Iterator  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.ros.bag.reader import read_messages  # noqa: E402
from ccpr_ros.tools.graph_session import GraphClient, ros_environment  # noqa: E402
from tests.support.graph import lockstep_graph  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# [s] the session's commands are stamped this far ahead of the client's clock, which lags the
# lockstep graph's: each is taken at its stamp plus command_delay, not late at its arrival
AHEAD = 0.25
START = np.array([1.6, 0.5, -0.5])
GOAL_1 = np.array([1.3, 0.7, -0.7])
STICK = np.array([0.12, -0.06, 0.05])  # [m/s]
GOAL_2 = np.array([1.5, 0.6, -0.6])


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def wait_graph(client: GraphClient, graph, seconds: float, wall_limit: float = 120.0) -> None:
    start = client.now_ns()
    client.spin_until(lambda: client.now_ns() - start >= seconds * 1e9, wall_limit,
                      f'{seconds} s of graph time', check=graph.failed)


@contextlib.contextmanager
def launched_recorder(folder: Path, namespace: str) -> Iterator[subprocess.Popen]:
    """``ccpr_record --use-sim-time`` in a process of its own, started with the graph (it finds
    the graph's topics as they appear), killed on the way out if it is still running."""
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.tools.record', str(folder), '--namespace', namespace,
         '--use-sim-time', '--ready-file', str(folder.with_suffix('.ready'))],
        env=ros_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield recorder
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.communicate(timeout=30)


def start_recorder(recorder: subprocess.Popen, folder: Path, namespace: str,
                   client: GraphClient, graph, sticks) -> subprocess.Popen:
    """Wait until the recorder of ``folder`` reads the graph's clock, carrier_position and
    carrier_setpoint and the client's command publishers (``carrier_goal`` and ``sticks`` on
    ``cmd_vel``)."""
    ready = folder.with_suffix('.ready')
    topics = [f'/{namespace}/{name}' for name in ('carrier_position', 'carrier_setpoint',
                                                  'clock')]
    client.spin_until(lambda: ready.exists() and client.subscribed(topics, 'ccpr_recorder'),
                      60.0, 'the recorder', check=lambda: graph.failed() or (
                          f'recorder exited {recorder.returncode}' if recorder.poll() is not None
                          else None))
    client.spin_until(lambda: client.goal_pub.get_subscription_count() >= 2
                      and sticks.get_subscription_count() >= 2, 30.0,
                      'the recorder on carrier_goal and cmd_vel', check=graph.failed)
    return recorder


def stop_recorder(recorder: subprocess.Popen) -> None:
    recorder.terminate()
    out, _ = recorder.communicate(timeout=60)
    assert recorder.returncode == 0, out


def fly_session(client: GraphClient, graph, sticks) -> int:
    """Goal, stick, stamped subject, goal, each paced on the graph's clock; the number of
    commands sent."""
    rig = load_rig()
    sent = 0

    def go(goal) -> None:
        nonlocal sent
        client.send_goal(goal, rig.world_frame, ahead=AHEAD)
        sent += 1
        client.spin_until(lambda: client.status.state == 'reached', 120.0,
                          f'arrival at {list(goal)}', check=graph.failed)

    def stream(seconds: float, period: float, send) -> None:
        nonlocal sent
        t0 = client.now_ns()
        k = 0
        while (t := (client.now_ns() - t0) * 1e-9) < seconds:
            if t >= k * period:
                send(t)
                sent += 1
                k += 1
            client.executor.spin_once(timeout_sec=0.001)
            assert graph.failed() is None

    def stick(_t) -> None:
        from geometry_msgs.msg import TwistStamped
        from rclpy.duration import Duration
        msg = TwistStamped()
        msg.header.frame_id = rig.world_frame
        msg.header.stamp = (client.node.get_clock().now() + Duration(seconds=AHEAD)).to_msg()
        msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = STICK.tolist()
        sticks.publish(msg)

    def subject(t) -> None:  # a subject moving at 0.15 m/s along x, stamped (tracking)
        client.send_goal(GOAL_1 + np.array([0.15 * t, 0.0, 0.0]), rig.world_frame,
                         ahead=AHEAD)

    go(GOAL_1)
    wait_graph(client, graph, 0.3)
    stream(1.5, 0.05, stick)     # the stick at 20 Hz, then let go (dead man after 0.25 s)
    wait_graph(client, graph, 1.0)
    go(GOAL_1)                   # back, then the subject from there
    stream(2.0, 0.05, subject)
    go(GOAL_2)
    wait_graph(client, graph, 0.5)
    return sent


class Track:
    """Every ``carrier_position`` and ``carrier_setpoint`` the client receives, by stamp."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.positions: dict[int, tuple[float, float, float]] = {}
        self.setpoints: dict[int, tuple[float, float, float]] = {}
        client.node.create_subscription(PointStamped, 'carrier_position', lambda m: self
                                        .positions.__setitem__(_stamp(m), (m.point.x, m.point.y,
                                                                           m.point.z)), deep)
        client.node.create_subscription(MultiDOFJointTrajectory, 'carrier_setpoint', lambda m:
                                        self.setpoints.__setitem__(_stamp(m), _translation(m)),
                                        deep)
        self.late: str | None = None  # the trajectory generator's late commands (diagnostics)
        client.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                        50)

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith('trajectory_generator: goals'):
                self.late = {kv.key: kv.value for kv in status.values}.get(
                    'commands late (sim time)')

    def newest(self) -> int:
        return max(self.positions, default=0)

    def path(self, period_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t [ns] from the first command's effect, carrier positions)``."""
        stamps = sorted(self.setpoints)
        hold = np.array(self.setpoints[stamps[0]])
        k = next(k for k, t in enumerate(stamps)
                 if np.linalg.norm(np.array(self.setpoints[t]) - hold) > 1e-6)
        # the tick before it was received too, so this is the first moving one
        assert stamps[k] - stamps[k - 1] == period_ns, 'the departure tick was not received'
        times = np.array(sorted(self.positions), dtype=np.int64)
        return times - stamps[k], np.array([self.positions[t] for t in times])


def _translation(msg) -> tuple[float, float, float]:
    p = msg.points[0].transforms[0].translation
    return (p.x, p.y, p.z)


def _read(path: Path, topics: list[str]) -> list:
    return list(read_messages(path, topics))


def _assert_replayed_all(recorded: list, replayed: list) -> None:
    """Every recorded command is in the replayed bag: the same topic at its stamp moved by the
    replay's one offset (the most common difference of a replayed and a recorded stamp)."""
    before = [(topic, _stamp(m)) for topic, _, m in recorded]
    after = {(topic, _stamp(m)) for topic, _, m in replayed}
    differences = [b - a for _, a in before for _, b in after]
    offset = max(set(differences), key=differences.count)
    missing = [(k, topic.rsplit('/', 1)[-1]) for k, (topic, stamp) in enumerate(before)
               if (topic, stamp + offset) not in after]
    assert not missing and len(after) == len(before), (
        f'{len(after)} of {len(before)} commands replayed; missing (index, topic): {missing}')


def test_a_replayed_session_repeats_the_recorded_carrier_path_within_a_millimetre(tmp_path):
    from geometry_msgs.msg import TwistStamped

    namespace = f'replay{os.getpid()}'
    recorded, replayed = tmp_path / 'recorded', tmp_path / 'replayed'
    # 1. fly the session on one lockstep graph, recorded
    with launched_recorder(recorded, namespace) as recorder, \
            lockstep_graph(tmp_path / 'a', namespace, START, bringup=True,
                           client_name='fly') as (graph, client):
        sticks = client.command_publisher(TwistStamped, 'cmd_vel')
        track_a = Track(client)
        start_recorder(recorder, recorded, namespace, client, graph, sticks)
        try:
            client.spin_until(lambda: client.commands_heard() and sticks.get_subscription_count(),
                              30.0, 'the trajectory generator on cmd_vel', check=graph.failed)
            wait_graph(client, graph, 0.5)
            sent = fly_session(client, graph, sticks)
            end_a = client.now_ns()
            client.spin_until(lambda: track_a.newest() >= end_a and track_a.late is not None,
                              60.0, 'the last samples', check=graph.failed)
        finally:
            stop_recorder(recorder)
    commands = [f'/{namespace}/{name}' for name in ('carrier_goal', 'cmd_vel')]
    period = int(round(load_rig().control.period * 1e9))
    t_a, p_a = track_a.path(period)
    # the bag holds the same carrier path (the part the recorder had taken)
    in_bag = {_stamp(m): (m.point.x, m.point.y, m.point.z) for _, _, m in
              read_messages(recorded, [f'/{namespace}/carrier_position'])}
    shared = [t for t in track_a.positions if t in in_bag]
    assert len(shared) > 0.5 * len(track_a.positions)
    assert all(in_bag[t] == track_a.positions[t] for t in shared)
    # 2. replay it on a fresh one (recorded too: the replayed commands)
    with launched_recorder(replayed, namespace) as recorder, \
            lockstep_graph(tmp_path / 'b', namespace, START, bringup=True,
                           client_name='watch') as (graph, client):
        track_b = Track(client)
        # the client's idle command publishers have the recorder subscribe to the commands
        # before the replay sends them; the trajectory generator counts them before the replay
        # notes its counts (else it would take their match for its own)
        start_recorder(recorder, replayed, namespace, client, graph, client.command_publisher(
            TwistStamped, 'cmd_vel'))
        try:
            client.spin_until(client.commands_heard, 30.0, 'the trajectory generator on cmd_vel',
                              check=graph.failed)
            wait_graph(client, graph, 0.5)
            replay = subprocess.Popen(
                [sys.executable, '-m', 'ccpr_ros.tools.replay', str(recorded), '--namespace',
                 namespace, '--use-sim-time', '--quiet', '--wait', '30'],
                env=ros_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                text=True)
            try:
                client.spin_until(lambda: replay.poll() is not None, 600.0, 'the replay',
                                  check=graph.failed)
            finally:
                if replay.poll() is None:
                    replay.kill()
                out, _ = replay.communicate(timeout=30)
            print(out, end='')  # its warnings, if any (shown with the failure)
            assert replay.returncode == 0, out
            # on as long after the first command's effect as the first run went
            client.spin_until(lambda: track_b.path(period)[0][-1] >= t_a[-1]
                              and track_b.late is not None, 120.0,
                              'the replayed flight to its end', check=graph.failed)
        finally:
            stop_recorder(recorder)
    assert len(_read(recorded, commands)) == sent
    _assert_replayed_all(_read(recorded, commands), _read(replayed, commands))
    t_b, p_b = track_b.path(period)
    common, i, j = np.intersect1d(t_a, t_b, return_indices=True)
    keep = common >= 0
    i, j, common = i[keep], j[keep], common[keep]
    # The whole flight, sampled: carrier_position is KEEP_LAST 10 and a lockstep graph runs as
    # fast as it can, so a test process that stalls loses samples (68 % of the ticks were in
    # both tracks on a quiet host, 24 % at load 17). So: samples from start to end, no gap
    # between two longer than 0.5 s of graph time (150 mm of flight at 0.3 m/s: every leg
    # and turn of the session is compared), and at least a fifth of the ticks.
    assert common.size >= 0.2 * t_a[t_a >= 0].size, (common.size, t_a[t_a >= 0].size)
    assert common[0] <= int(0.5e9) and common[-1] >= t_a[-1] - int(0.5e9)
    assert np.diff(common).max() <= int(0.5e9), np.diff(common).max() * 1e-9
    moved = np.linalg.norm(p_a[i] - p_a[i][0], axis=1).max()
    gap = np.linalg.norm(p_a[i] - p_b[j], axis=1)
    worst = int(np.argmax(gap))
    late = f'commands late: {track_a.late} recorded, {track_b.late} replayed'
    print(f'replay: {sent} commands, {len(common)} samples over {common[-1] * 1e-9:.1f} s, '
          f'carrier moved up to {moved:.3f} m; recorded vs replayed: max {gap.max() * 1e3:.4f} '
          f'mm (at {common[worst] * 1e-9:.3f} s), p95 {np.percentile(gap, 95) * 1e3:.4f} mm; '
          f'{late}')
    assert moved > 0.2  # it flew
    assert gap.max() <= 1e-3, f'{gap.max() * 1e3:.3f} mm at {common[worst] * 1e-9:.3f} s; {late}'
