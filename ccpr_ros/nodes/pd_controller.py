# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""pd_controller: ``winch_setpoint`` + ``joint_states`` -> ``motor_commands`` (eq. 20).

The loop is clocked by the plant or drive: every ``joint_states`` sample is answered at once with
one ``motor_commands`` message (one DDS hop each way, no timer in the loop). The command's
``effort`` holds u_i in the unit of ``control.command_interface`` (``voltage``: V); its stamp is
the stamp of the ``joint_states`` sample it answers, so the plant or driver can measure the loop
delay.

Reference choice per sample:

* no ``winch_setpoint`` received yet: hold the first measured position (a restarted controller
  resumes without a jump);
* a setpoint older than ``setpoint_timeout``: hold its position with zero rate (a dead trajectory
  generator must not leave the winches chasing an old velocity);
* otherwise the setpoint itself.

Lockstep (``wait_for_setpoint``; ``auto`` = under ``use_sim_time``, until a newer state arrives
while one still waits, which shows the plant is not in lockstep): the plant then waits for
every command, so the controller may wait too. A ``joint_states`` sample stamped t is answered
once a ``winch_setpoint`` stamped >= t has arrived (the reference the trajectory generator made at
the same simulated instant), so the graph computes exactly the headless closed loop however
slowly the reference chain runs. If that setpoint is not in within ``setpoint_wait`` of wall time
the sample is answered with the latest setpoint, and waiting resumes with the next fresh one.

A watchdog timer reports an ERROR when ``joint_states`` stop for ``state_timeout``; as commands
are only sent in answer to a state, commanding stops with them. Gains (``control.kp``,
``control.kd``) and ``control.feedforward`` may change live, within the range in which the
sampled closed loop is stable at this rate (:mod:`ccpr_ros.core.control.stability`; the node also
refuses to start with unstable gains).

Checks on the inputs (:mod:`ccpr_ros.core.safety.checks`): a ``joint_states`` sample whose
winches moved more than their motors can turn them since the last accepted one is refused (not
answered); a ``winch_setpoint`` that puts the carrier outside the safety envelope, fits no
carrier position, or asks a rope speed above ``safety.max_speed`` is refused and the last good
one is held (its position, zero rate). So is one that moves a rope from the last good one
further than ``safety.max_speed`` allows in the time between their stamps, unless it restarts
at the measured state (:class:`~ccpr_ros.core.safety.continuity.StepLimit`), and one further
than :data:`MAX_LEAD` of rope from the measured state (no tracking error is that large).
Refusals are logged at most once a second per cause and shown on ``/diagnostics``.

Both inputs come from their one legitimate publisher only (:mod:`ccpr_ros.ros.source_guard`:
``joint_states`` from the plant, sim_plant, sim_can or can_driver in this namespace;
``winch_setpoint`` from inverse_kinematics); any other publisher is ignored and named once as an
ERROR and on ``/diagnostics`` (``sources``).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ccpr_ros.ros import conversions, diagnostics, params, qos, wire
from ccpr_ros.core.safety import checks
from ccpr_ros.core.safety.continuity import RESTART_ALLOWANCE, rope_step, StepLimit
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.control.feedforward import winch_feedforward
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.core.rig.memory import release_library_pages
from ccpr_ros.ros.node_settings import pd_settings
from ccpr_ros.core.control.stability import gain_problem
from ccpr_ros.nodes.common import run
from ccpr_ros.ros.source_guard import SourceGuard
from ccpr_ros.ros.supervision import ThrottledLog

NAME = 'pd_controller'
_WAIT_REPORTED = 0.25  # [s] a wait for winch_setpoint this long is a stall worth a WARN
#: [m] the most rope a set-point may ask beyond the measured state: more than any tracking
#: error of the rig (millimetres), less than a fabricated reference that would slacken a rope
MAX_LEAD = 0.1


class PdControllerNode(Node):
    """Answer each joint state with the PD voltage of eq. 20 per winch."""

    def __init__(self, sources: Mapping[str, Sequence[str] | str] | None = None,
                 **kwargs: Any) -> None:
        """:param sources: who may publish the inputs, for tests (``SourceGuard``); default
        the graph table."""
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self, NAME)
        self._settings = pd_settings(params.declare_node_settings(self, NAME))
        # run() applies it; on simulated time nothing has a wall-clock deadline, and a FIFO
        # lockstep loop would starve the reference chain it waits for
        self.realtime_priority = (0 if self.get_parameter('use_sim_time').value
                                  else self._settings.realtime_priority)
        problem = gain_problem(self._rig)
        if problem is not None:
            raise ConfigError(problem)
        release_library_pages('libllvmlite')  # the check loaded the model's compiled kernels
        self._controller = PdController.from_rig(self._rig)
        self._jumps = checks.StateJumpCheck(self._rig)
        self._setpoint_check = checks.SetpointCheck(self._rig)
        self._log = ThrottledLog(self.get_logger())
        # the references are shortened by the ropes' stretch: a restart may differ by it too
        self._steps = StepLimit.from_rig(self._rig, RESTART_ALLOWANCE
                                         + self._setpoint_check.consistency)
        self._last_good: tuple[np.ndarray, int] | None = None  # (theta [rad], stamp [ns])
        self._measured: tuple[np.ndarray, int] | None = None  # accepted joint_states
        n = len(self._rig.joints)
        self._setpoint: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._setpoint_time: int | None = None  # [ns] node clock at reception
        self._hold: np.ndarray | None = None
        self._last_state_time: int | None = None
        self._state_stale = False
        self._ff_guess: np.ndarray | None = None
        self._zero = np.zeros(n)
        self._monitor = LoopMonitor(self._rig.control.period)
        self._saturated_count = np.zeros(n, dtype=int)
        self._saturated_now = np.zeros(n, dtype=bool)
        self._last_u = np.zeros(n)
        self._commands = 0
        self._mode = 'waiting for joint_states'
        self._dropped = {'joint_states': 0, 'winch_setpoint': 0}
        self._last_error = ''
        mode = self._settings.wait_for_setpoint
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._sync = mode == 'always' or (mode == 'auto' and use_sim_time)
        self._setpoint_stamp = -1  # [ns] stamp of the latest setpoint
        self._state_stamp = -1  # [ns] stamp of the latest joint_states
        self._stream = False  # a setpoint stream keeps up with the states: wait for it
        self._pending: tuple | None = None  # (msg, theta, theta_dot, wall time) waiting
        self._sync_waits = 0
        self._sync_timeouts = 0
        self._longest_wait = 0.0  # [s] wall, this diagnostics window
        # lockstep: wall time between joint_states (a stopped plant stops the graph's clock, so
        # the state watchdog on that clock cannot see it; a gap this long is the plant's stall)
        self._last_state_wall: float | None = None
        self._longest_state_gap = 0.0  # [s] wall, this diagnostics window

        # The loop topics travel as bytes (ccpr_ros.ros.wire): cheaper than rclpy's conversion.
        self._writer = wire.JointStateWriter(self._rig.joints, ('effort',))
        self._pub = self.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
        self.sources = SourceGuard(self, sources)
        self.sources.subscribe(JointTrajectory, 'winch_setpoint', self._on_setpoint,
                               qos.LOOP_SUB, raw=True)
        self.sources.subscribe(JointState, 'joint_states', self._on_state, qos.LOOP_SUB,
                               raw=True)
        self._watchdog = self.create_timer(self._settings.state_timeout / 2.0, self._on_watchdog)
        if self._sync:
            self._sync_timer = self.create_timer(self._settings.setpoint_wait / 5.0,
                                                 self._on_sync_timer,
                                                 clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    # -- callbacks ------------------------------------------------------------------------------

    def _on_setpoint(self, data: bytes) -> None:
        try:
            msg = wire.read_joint_trajectory(data)
            setpoint = conversions.winch_setpoint_from_msg(msg, self._rig.joints)
        except conversions.MessageError as exc:
            self._drop('winch_setpoint', exc)
            return
        stamp = conversions.nanoseconds(msg.header.stamp)
        reason = self._setpoint_check.rejection(setpoint[0], setpoint[1])
        cause = 'setpoint outside the envelope'
        if reason is None:
            reason, cause = self._jump(setpoint[0], stamp), 'setpoint jump'
        if reason is not None:
            self._drop('winch_setpoint', f'refused, holding the last good one: {reason}',
                       cause=cause)
            if self._setpoint is None:
                return
            # hold the last good position (zero rate), as fresh as this message
            setpoint = (self._setpoint[0], self._zero, self._zero)
        else:
            self._last_good = (setpoint[0], stamp)
        self._setpoint = setpoint
        self._setpoint_time = self.get_clock().now().nanoseconds
        self._setpoint_stamp = stamp
        if self._setpoint_stamp >= self._state_stamp:
            self._stream = True
        if self._pending is not None \
                and self._setpoint_stamp >= conversions.nanoseconds(self._pending[0].header.stamp):
            pending, self._pending = self._pending, None
            self._longest_wait = max(self._longest_wait, time.monotonic() - pending[3])
            self._answer(*pending[:3])

    def _on_state(self, data: bytes) -> None:
        try:
            msg = wire.read_joint_state(data)
            theta, theta_dot = conversions.joint_state_values(
                msg, self._rig.joints, ('position', 'velocity'), 'joint_states')
        except conversions.MessageError as exc:
            self._drop('joint_states', exc)
            return
        stamp = conversions.nanoseconds(msg.header.stamp)
        if self._sync:
            wall = time.monotonic()
            if self._last_state_wall is not None:
                self._longest_state_gap = max(self._longest_state_gap,
                                              wall - self._last_state_wall)
            self._last_state_wall = wall
        clock = self.get_clock().now().nanoseconds  # 0 on sim time before the first /clock
        reason = self._jumps.rejection(stamp, theta, theta_dot, clock or None)
        if reason is not None:
            self._drop('joint_states', f'refused (not answered): {reason}',
                       cause='implausible joint_states')
            return
        now = self._last_state_time = self.get_clock().now().nanoseconds
        self._measured = (theta, stamp)
        if self._state_stale:
            self._state_stale = False
            self.get_logger().info('joint_states resumed: commanding again')
        self._state_stamp = stamp
        if self._pending is not None and conversions.nanoseconds(
                self._pending[0].header.stamp) < stamp:
            # A newer state while one waits: the plant does not wait for us (not lockstep).
            pending, self._pending = self._pending, None
            if self._settings.wait_for_setpoint == 'auto':
                self._sync = False
                self.get_logger().info('joint_states come without waiting for commands (the '
                                       'plant is not in lockstep): answering each at once')
            else:
                self._answer(*pending[:3])
        if self._sync and self._stream and self._setpoint_stamp < stamp:
            # keep the first wall time of a re-sent sample, so that waiting stays bounded
            since = self._pending[3] if self._pending is not None and conversions.nanoseconds(
                self._pending[0].header.stamp) == stamp else time.monotonic()
            self._pending = (msg, theta, theta_dot, since)
            self._sync_waits += 1
            return
        self._answer(msg, theta, theta_dot, now)

    def _on_sync_timer(self) -> None:
        if self._pending is None or time.monotonic() - self._pending[3] \
                < self._settings.setpoint_wait:
            return
        pending, self._pending = self._pending, None
        self._longest_wait = max(self._longest_wait, time.monotonic() - pending[3])
        self._stream = False
        self._sync_timeouts += 1
        self.get_logger().warning(
            f'no winch_setpoint for the joint_states of t = '
            f'{conversions.nanoseconds(pending[0].header.stamp) * 1e-9:.3f} s within '
            f'{self._settings.setpoint_wait} s: answering with the latest one',
            throttle_duration_sec=1.0)
        self._answer(*pending[:3])

    def _answer(self, msg: wire.JointState, theta: np.ndarray, theta_dot: np.ndarray,
                now: int | None = None) -> None:
        """Command for the state ``msg``; ``now`` [ns]: the node clock, if just read."""
        if now is None:
            now = self.get_clock().now().nanoseconds
        theta_ref, rate_ref, accel_ref = self._reference(now, theta)
        feedforward = None
        if self._controller.use_feedforward:
            feedforward, self._ff_guess = winch_feedforward(theta_ref, rate_ref, accel_ref,
                                                            self._rig, self._ff_guess)
        u, saturated = self._controller.command(theta_ref, rate_ref, theta, theta_dot,
                                                feedforward)
        self._pub.publish(self._writer.write(msg.header.stamp, u))
        self._last_u = u
        self._saturated_now = saturated
        self._saturated_count += saturated
        self._commands += 1
        self._monitor.tick(now * 1e-9)

    def _reference(self, now: int, theta: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._setpoint is None:
            if self._hold is None:
                self._hold = theta.copy()
                self.get_logger().info(f'no winch_setpoint yet: holding {theta.round(4).tolist()}')
            self._mode = 'holding measured position (no setpoint yet)'
            return self._hold, self._zero, self._zero
        age = (now - self._setpoint_time) * 1e-9
        if age > self._settings.setpoint_timeout:
            if self._mode != 'holding stale setpoint':
                self.get_logger().warning(f'winch_setpoint is {age:.3f} s old (timeout '
                                          f'{self._settings.setpoint_timeout} s): holding it')
            self._mode = 'holding stale setpoint'
            return self._setpoint[0], self._zero, self._zero
        self._mode = 'tracking'
        return self._setpoint

    def _on_watchdog(self) -> None:
        if self._last_state_time is None or self._state_stale:
            return
        age = (self.get_clock().now().nanoseconds - self._last_state_time) * 1e-9
        if age > self._settings.state_timeout:
            self._state_stale = True
            self.get_logger().error(f'no joint_states for {age:.3f} s (state_timeout '
                                    f'{self._settings.state_timeout} s): not commanding')
            self._diagnostics.publish()

    def _drop(self, topic: str, exc, cause: str | None = None) -> None:
        self._dropped[topic] += 1
        self._last_error = str(exc)
        self._log('warning', cause or f'malformed {topic}', f'dropped {topic}: {exc}')

    def _jump(self, theta: np.ndarray, stamp: int) -> str | None:
        """Why the winch set-point ``theta`` stamped ``stamp`` [ns] jumps too far from the last
        good one (and from the measured state), or lies too far from the measured state."""
        radius = self._rig.winch_radius
        measured = None
        if self._measured is not None:
            measured = rope_step(theta, self._measured[0], radius)
            if measured > MAX_LEAD + self._setpoint_check.consistency:
                return (f'it lies {measured * 1e3:.1f} mm of rope from the measured state (at '
                        f'most {MAX_LEAD * 1e3:g} mm + the stretch)')
        if self._last_good is None:
            return None
        return self._steps.rejection(
            rope_step(theta, self._last_good[0], radius), (stamp - self._last_good[1]) * 1e-9,
            measured, 0.0 if self._measured is None else (stamp - self._measured[1]) * 1e-9)

    def _on_set_parameters(self, parameters):
        try:
            rig = params.live_rig_update(self._rig, parameters)
            if not (np.array_equal(rig.control.kp, self._rig.control.kp)
                    and np.array_equal(rig.control.kd, self._rig.control.kd)):
                problem = gain_problem(rig)
                if problem is not None:
                    raise ConfigError(problem)
            controller = self._controller.with_gains(rig.control.kp, rig.control.kd)
            controller = controller.with_feedforward(rig.control.feedforward)
        except ConfigError as exc:
            return params.refuse(str(exc))
        self._rig, self._controller = rig, controller
        self.get_logger().info(f'gains kp={rig.control.kp.tolist()} kd={rig.control.kd.tolist()} '
                               f'feedforward={rig.control.feedforward}')
        return params.accept()

    # -- diagnostics ------------------------------------------------------------------------------

    def _statuses(self):
        stats = self._monitor.take()
        if self._state_stale:
            level, message = diagnostics.ERROR, 'joint_states stale: not commanding'
        elif self._last_state_time is None:
            level, message = diagnostics.WARN, 'waiting for joint_states'
        elif self._mode != 'tracking':
            level, message = diagnostics.WARN, self._mode
        else:
            level, message = diagnostics.OK, 'tracking winch_setpoint'
        values = diagnostics.loop_values(stats, self._rig.control.rate_hz)
        values.update({'mode': self._mode, 'commands': self._commands,
                       'dropped joint_states': self._dropped['joint_states'],
                       'dropped winch_setpoint': self._dropped['winch_setpoint'],
                       'feedforward': self._controller.use_feedforward,
                       'wait for setpoint': self._sync, 'waited samples': self._sync_waits,
                       'wait timeouts': self._sync_timeouts})
        if self._last_error:
            values['last drop'] = self._last_error
        for cause, count in sorted(self._log.counts.items()):
            values[f'refused: {cause}'] = count
        refused = self._log.take_recent()
        if refused:
            level = diagnostics.worst((level, diagnostics.WARN))
            message += f'; refused since the last report: {refused}'
        if self._longest_wait > _WAIT_REPORTED:
            level = diagnostics.worst((level, diagnostics.WARN))
            message += (f'; waited up to {self._longest_wait:.2f} s for winch_setpoint (the '
                        f'reference chain stalled)')
        self._longest_wait = 0.0
        if self._longest_state_gap > _WAIT_REPORTED:
            level = diagnostics.worst((level, diagnostics.WARN))
            message += (f'; waited up to {self._longest_state_gap:.2f} s for joint_states '
                        f'(lockstep: the plant stalled)')
        self._longest_state_gap = 0.0
        yield 'control loop', level, message, values
        yield from self.sources.statuses()

        for i, joint in enumerate(self._rig.joints):
            saturated = bool(self._saturated_now[i])
            yield (f'{joint} saturation', diagnostics.WARN if saturated else diagnostics.OK,
                   'saturated' if saturated else 'ok',
                   {'u [V]': float(self._last_u[i]),
                    'saturated samples': int(self._saturated_count[i]),
                    'voltage limit [V]': self._rig.motor.voltage_limit})


def main(args: list[str] | None = None) -> int:
    """Console script ``pd_controller``."""
    return run(NAME, PdControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
