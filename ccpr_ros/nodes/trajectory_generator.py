# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""trajectory_generator: ``carrier_goal`` -> reference (p, p_dot, p_ddot) at the control rate.

It starts by holding where the carrier is (first ``carrier_position``, or forward kinematics of
the first ``joint_states``) and publishes nothing before that, so the first setpoint never jumps.
From rest a goal is the paper's straight trapezoid; a goal arriving while moving is planned from
the current reference state (:class:`~ccpr_ros.core.motion.OnlinePlanner`). Stamped goals
are a stream (:meth:`~ccpr_ros.core.motion.OnlinePlanner.track`): the subject's velocity
and acceleration are estimated from the stamps and the reference is planned onto its predicted
moving state, so it follows a moving subject without lag (``goal_status``: 'tracking ...'); a
single goal, a far jump, an unstamped or repeated stamp or a subject that stands is an
ordinary move. What is a stream is decided by the stamps, however the goals arrive (evenly, in
bursts, as a backlog); a goal of a stream stamped more than 1 s before the tick it would be
planned at is dropped (a backlog's stale samples; 'stale goals dropped' in diagnostics). A
``carrier_path`` has at most ``trajectory.max_path_waypoints`` (1,000) waypoints, each checked
as a goal in the planning thread, not on the executor.

A goal is refused, and the current motion kept, if it is not in ``world``, not finite, outside
the workspace or where no static tension distribution holds the carrier
(:func:`~ccpr_ros.core.motion.goal_check.goal_rejection`).

Under sim time (a lockstep graph) a ``carrier_goal``, ``carrier_path`` or ``cmd_vel`` takes
effect at the first tick at or after its stamp plus ``command_delay`` (0.05 s), not at the tick
DDS happens to deliver it, so the same stamped commands give the same flight whatever the
host's load (a replay repeats its recording); one that arrives later than that is taken at once
and counted in diagnostics ('commands late (sim time)'). In real time every command is taken on
arrival.

Outputs: ``carrier_setpoint`` every control period, ``planned_path`` for each accepted goal and
``~/goal_status`` (diagnostic_msgs/DiagnosticStatus, latched): ``values`` hold ``state``
(``waiting`` | ``holding`` | ``accepted`` | ``reached`` | ``failed`` | ``rejected`` |
``stopping`` | ``stopped`` | ``aborted``), the goal's ``x``, ``y``, ``z`` and ``stamp``, and
``duration`` of the plan; ``message`` says why a goal was refused, failed or aborted. A goal is
``reached`` when its plan has ended and the measured carrier is within
``trajectory.goal_tolerance`` of it; ``failed`` if it is not ``arrival_timeout`` later.
``~/stop`` (std_srvs/Trigger) brakes within the limits and holds. The ``trajectory.*`` limits may
change live, within ``limits.*``; a change applies from the next goal.

Never ahead of the rig:

* the plant's ``safety_state`` (sim_plant, sim_can, can_driver): whenever the plant does not
  follow commands (waiting, disabled, a safety stop), the reference holds at the measured carrier
  and the goal under way is ``aborted``, so re-enabling or a fault reset starts from where the
  carrier is, with nothing to catch up;
* the plan's time follows the plant's state: in real time it does not advance while the newest
  ``carrier_position`` is more than five control periods old (so it never runs more than 10 ms
  ahead of the rig), and a tick of this node's own loop more than 25 periods late does not catch
  up; a gap longer than ``state_timeout`` is a stall: when the state returns the plan resumes,
  from the carrier if the two have come more than ``replan_error`` apart.
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, TwistStamped
from nav_msgs.msg import Path
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ccpr_ros.core.motion import goal_session as gs
from ccpr_ros.core.motion import TrajectoryError
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.nodes.common import LoopThread, run
from ccpr_ros.ros import conversions, diagnostics, params, qos, wire
from ccpr_ros.ros.node_settings import trajectory_settings
from ccpr_ros.ros.source_guard import SourceGuard
from ccpr_ros.ros.supervision import ThrottledLog

NAME = 'trajectory_generator'
_LEVELS = {gs.Level.OK: diagnostics.OK, gs.Level.WARN: diagnostics.WARN,
           gs.Level.ERROR: diagnostics.ERROR}


class TrajectoryGeneratorNode(Node):
    """Plan carrier motions to streamed goals and publish the reference at the control rate.

    The wiring of :class:`~ccpr_ros.core.motion.goal_session.GoalSession`: callbacks convert
    messages, call the session and publish what it returns (:meth:`_emit`).
    """

    def __init__(self, sources: Mapping[str, Sequence[str] | str] | None = None,
                 **kwargs: Any) -> None:
        """:param sources: who may publish the plant's topics, for tests (``SourceGuard``);
        default the graph table: the carrier, the winches and the supervisor's state come from
        the plant only, any other publisher is ignored and named."""
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self, NAME)
        sim_time = bool(self.get_parameter('use_sim_time').value)
        self._position_data: bytes | None = None  # the last carrier_position, serialized
        self._session = gs.GoalSession(
            self._rig, trajectory_settings(params.declare_node_settings(self, NAME)),
            realtime=not sim_time, measured=self._measured,
            clock=lambda: self.get_clock().now().nanoseconds)
        self._log = ThrottledLog(self.get_logger())

        # The 500 Hz topics travel as bytes (ccpr_ros.ros.wire): cheaper than rclpy's conversion.
        self._setpoint_writer = wire.MultiDOFJointTrajectoryWriter(conversions.CARRIER_JOINT,
                                                                   self._rig.world_frame)
        self._setpoint_pub = self.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint',
                                                   qos.COMMAND_PUB)
        self._path_pub = self.create_publisher(Path, 'planned_path', qos.STATE_PUB)
        self._status_pub = self.create_publisher(DiagnosticStatus, '~/goal_status', qos.LATCHED)
        # the command subscriptions, whose matched publishers the diagnostics report (a sender
        # waits for its own: diagnostics.ConsumerMatch)
        self._command_subs = (
            self.create_subscription(PointStamped, 'carrier_goal', self._timed(self._on_goal),
                                     qos.GOAL_SUB),
            self.create_subscription(TwistStamped, 'cmd_vel', self._timed(self._on_cmd_vel),
                                     qos.GOAL_SUB),
            self.create_subscription(Path, 'carrier_path', self._timed(self._on_path),
                                     qos.GOAL_SUB))
        self.sources = SourceGuard(self, sources)
        self.sources.subscribe(PointStamped, 'carrier_position', self._on_position,
                               qos.LOOP_SUB, raw=True)
        self._joint_states_sub = self.sources.subscribe(JointState, 'joint_states',
                                                        self._on_joint_states, qos.LOOP_SUB)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.sources.subscribe(DiagnosticStatus, 'safety_state', self._on_safety_state,
                               qos.LATCHED)
        self._jobs: queue.Queue | None = None  # real time: the planning thread's jobs
        if sim_time:
            # Under sim time every /clock sample is a tick: rclpy's sim-time timers fire late
            # and coarsely (doc/motion.md, "The goal session").
            self._loop = None
            self.create_subscription(ClockMsg, '/clock', self._on_clock, qos.LOOP_SUB)
        else:
            self._loop = LoopThread(self, 'trajectory_generator loop', self._rig.control.period,
                                    self._on_tick)
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._session.warm_up()
        self._emit(self._session.waiting())
        if self._loop is not None:
            self._loop.start()
            # goals and paths are planned in a thread of their own (_plan_worker), and a path's
            # next legs ahead of the loop's tick
            self._jobs = queue.Queue()
            self._worker = threading.Thread(target=self._plan_worker, daemon=True,
                                            name='trajectory_generator planning')
            self._worker.start()

    # -- what the session says ------------------------------------------------------------------

    def _emit(self, outputs: list) -> None:
        """Publish, log or run the session's outputs, in order."""
        for out in outputs:
            if isinstance(out, gs.Reference):
                self._setpoint_pub.publish(self._setpoint_writer.write(
                    wire.Time(*divmod(out.stamp, 1_000_000_000)), out.position, out.velocity,
                    out.acceleration))
            elif isinstance(out, gs.Status):
                self._status_pub.publish(diagnostics.status(
                    NAME, 'goal', _LEVELS[out.level], out.message, out.values()))
            elif isinstance(out, gs.Log):
                self._write_log(out)
            elif isinstance(out, gs.PlannedPath):
                self._path_pub.publish(conversions.path_msg(
                    out.positions, self._rig.world_frame, self.get_clock().now().to_msg()))
            elif isinstance(out, gs.PlanJob):
                self._submit(out.run)
            elif isinstance(out, gs.CarrierLocated) and self._joint_states_sub is not None:
                # joint_states only find the start; at 500 Hz they would cost CPU for nothing
                self._joint_states_sub.destroy()
                self._joint_states_sub = None

    def _emit_in_order(self, call) -> None:
        """Emit what ``call()`` returns holding the session's lock, so that no other thread's
        outputs come between: the holding status goes out before the loop's first setpoint,
        a tick's reference and statuses before the next command's."""
        with self._session.lock:
            self._emit(call())

    def _write_log(self, line: gs.Log) -> None:
        # one call site per severity: rclpy refuses a call site that changes its severity
        logger = self.get_logger()
        if line.cause is not None:
            self._log(line.level, line.cause, line.text)
        elif line.throttle is not None:
            logger.warning(line.text, throttle_duration_sec=line.throttle)
        elif line.level == 'info':
            logger.info(line.text)
        elif line.level == 'warning':
            logger.warning(line.text)
        else:
            logger.error(line.text)

    def _submit(self, job) -> None:
        """Plan a command: in the planning thread in real time (the executor goes on taking
        carrier_position, which the loop's clock follows); at once under sim time."""
        if self._jobs is None:
            self._emit(job())
        else:
            self._jobs.put(job)

    def _plan_worker(self) -> None:
        """Real time: the jobs the executor hands over, in order; between them, a path's next
        leg ahead of the loop (GoalSession.plan_leg_ahead)."""
        while self._loop is not None and not self._loop.stopped:
            try:
                job = self._jobs.get(timeout=0.02)
            except queue.Empty:
                job = self._session.plan_leg_ahead
            try:
                self._emit(job())
            except Exception as exc:  # noqa: BLE001 (a broken job must not end the thread)
                self._log('error', 'planning thread', f'planning failed: {type(exc).__name__}: '
                          f'{exc}')

    # -- where the carrier is -----------------------------------------------------------------

    def _on_position(self, data: bytes) -> None:
        # 500 Hz: keep the bytes; the session decodes the newest (_measured) when it compares.
        self._position_data = data
        if self._session.located:
            self._session.position_arrived()  # only its time, now
        else:
            self._emit_in_order(self._session.position_arrived)

    def _measured(self) -> np.ndarray | None:
        """The last carrier_position [m], or None (none yet, another frame, not finite)."""
        if self._position_data is None:
            return None
        try:
            msg = wire.read_point_stamped(self._position_data)
        except conversions.MessageError:
            return None
        p = conversions.vector(msg.point)
        if msg.header.frame_id not in ('', self._rig.world_frame) or not np.isfinite(p).all():
            return None
        return p

    def _on_joint_states(self, msg: JointState) -> None:
        if self._session.located:
            return
        try:
            (theta,) = conversions.joint_state_values(msg, self._rig.joints, ('position',),
                                                      'joint_states')
        except conversions.MessageError:
            return
        self._emit_in_order(lambda: self._session.joint_states(theta))

    def _on_safety_state(self, msg: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        self._emit_in_order(lambda: self._session.safety_state(values.get('state'), msg.name,
                                                               msg.message))

    # -- commands -------------------------------------------------------------------------------

    def _timed(self, take):
        """``take`` for each message, at the tick the message names under sim time
        (GoalSession.schedule; taken by _on_clock), else at once."""
        def on_message(msg) -> None:
            if not self._session.schedule(conversions.nanoseconds(msg.header.stamp),
                                          (take, msg)):
                take(msg)
        return on_message

    def _on_goal(self, msg: PointStamped) -> None:
        self._emit(self._session.goal(gs.GoalCommand(
            conversions.vector(msg.point), msg.header.frame_id,
            conversions.nanoseconds(msg.header.stamp))))

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        self._emit(self._session.cmd_vel(conversions.vector(msg.twist.linear),
                                         msg.header.frame_id))

    def _on_path(self, msg: Path) -> None:
        points = np.array([conversions.vector(pose.pose.position) for pose in msg.poses])
        self._emit(self._session.path(points, [pose.header.frame_id for pose in msg.poses],
                                      msg.header.frame_id,
                                      conversions.nanoseconds(msg.header.stamp)))

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message, outputs = self._session.stop()
        self._emit(outputs)
        return response

    # -- the reference ----------------------------------------------------------------------------

    def _on_clock(self, msg: ClockMsg) -> None:
        t = conversions.nanoseconds(msg.clock)
        due = self._session.clock_sample(t)  # None: a re-sent /clock (lockstep kick)
        if due is None:
            return
        for take, command in due:
            take(command)
        self._on_tick(t)

    def _on_tick(self, now: int | None = None) -> None:
        self._emit_in_order(lambda: self._session.tick(now))

    # -- parameters and diagnostics ---------------------------------------------------------------

    def _on_set_parameters(self, parameters):
        try:
            rig = params.live_rig_update(self._rig, parameters)
            self._session.set_rig(rig)
        except (ConfigError, TrajectoryError) as exc:
            return params.refuse(str(exc))
        self._rig = rig
        return params.accept()

    def destroy_node(self) -> None:
        """Stop the loop thread before the publishers go."""
        if self._loop is not None:
            self._loop.stop()
            self._worker.join(timeout=2.0)
        super().destroy_node()

    def _statuses(self):
        stats, level, message, reference = self._session.reference_report()
        level = _LEVELS[level]
        if self._loop is not None and self._loop.error:
            level, message = diagnostics.ERROR, f'reference loop died: {self._loop.error}'
        values = diagnostics.loop_values(stats, self._rig.control.rate_hz)
        values.update(reference)
        yield 'reference', level, message, values
        level, message, counts = self._session.goals_report()
        yield 'goals', _LEVELS[level], message, {
            **counts, **diagnostics.publisher_counts(self._command_subs)}
        yield from self.sources.statuses()


def main(args: list[str] | None = None) -> int:
    """Console script ``trajectory_generator``."""
    return run(NAME, TrajectoryGeneratorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
