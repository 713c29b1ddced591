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
ordinary move.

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

import heapq
import queue
import re
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, TwistStamped
from nav_msgs.msg import Path
import numpy as np
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ccpr_ros.ros import conversions, diagnostics, params, qos, wire
from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.core.rig.memory import release_library_pages
from ccpr_ros.ros.node_settings import trajectory_settings
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion._kernels import compile_all
from ccpr_ros.core.motion.commands import effect_time
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.teleop import TeleopSettings
from ccpr_ros.core.motion.tension import TensionCheck
from ccpr_ros.nodes.common import LoopThread, run
from ccpr_ros.ros.supervision import ThrottledLog

NAME = 'trajectory_generator'
_FK_TOLERANCE = 1e-3  # [m] RMS rope mismatch above which joint_states do not locate the carrier
_MAX_CATCH_UP = 50  # control periods a late tick may make up for; beyond that the reference lags
_REPLAN_HOLDOFF = 0.2  # [s] between two restarts from the measured position
_FRESH = 0.1  # [s] a carrier_position older than this is not used to restart the plan
_SPEED_WINDOW = 0.05  # [s] over which the carrier's speed is measured (longer than a rope ring)
_STILL = 0.25  # a carrier slower than this fraction of max_speed has been left behind
_LATE_TICK = 25  # periods: a tick later than this is a stall of this node (no catching up)
_STATE_LEAD = 5  # periods: how far the plan's time may run ahead of the plant's newest state
_PREFER_POSITION = 0.3  # [s] joint_states locate the carrier only if no carrier_position came


_PLAN_TRIES = 3  # plans off the loop before one under the lock (_plan_off_loop)


class _Refused(Exception):
    """A command the node refuses before planning it (the reason is the message)."""


class _Superseded(Exception):
    """A goal or path that a later cmd_vel or stop superseded before it was planned."""


# [ns] sim time: a command stamped at most this far ahead of the clock is held to its stamp
# (a replay sends ahead so that it is not late); one further ahead counts from its arrival
_STAMP_LEAD = 1_000_000_000


class TrajectoryGeneratorNode(Node):
    """Plan carrier motions to streamed goals and publish the reference at the control rate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self, NAME)
        self._settings = trajectory_settings(params.declare_node_settings(self, NAME))
        self._planner: OnlinePlanner | None = None
        self._pending: PointStamped | None = None
        self._goal: np.ndarray | None = None
        self._goal_msg: PointStamped | None = None
        self._position_data: bytes | None = None  # the last carrier_position, serialized
        self._state = 'waiting'
        self._accepted = 0
        self._rejected = 0
        self._last_rejection = ''
        self._last_goal_rejected = False
        self._monitor = LoopMonitor(self._rig.control.period)
        self._last_tick: int | None = None  # [ns] node clock at the last tick
        self._measured_time: int | None = None  # [ns] node clock at the last carrier_position
        self._last_replan: int | None = None  # [ns]
        self._moving_check: tuple[int, np.ndarray] | None = None  # [ns], [m]: speed reference
        self._replans = 0
        self._log = ThrottledLog(self.get_logger())
        self._first_joint_states: float | None = None  # [s] monotonic
        self._plant_state: str | None = None  # the plant supervisor's state; None: not known
        self._plant_message = ''
        self._stalled_since: int | None = None  # [ns] node clock when the stall began
        self._plan_end: int | None = None  # [ns] when the current plan came to rest
        self._stalls = 0
        self._plan_seconds = 0.005  # [s] how long a plan took lately (the lead of the next)
        self._late_plans = 0  # plans the loop overtook (made again with a longer lead)
        self._legs_ahead = 0  # path legs planned ahead by the planning thread
        self._jobs: queue.Queue | None = None  # real time: the planning thread's commands
        self._seq = 0  # commands received (goals, paths, cmd_vel, stop), in order
        self._direct_seq = 0  # the last cmd_vel or stop taken (at once, on the executor)
        self._legs_tried = None  # the leg the planning thread last planned ahead (or tried)
        self._check: TensionCheck | None = None
        self._path_error: str | None = None  # the last path_error reported
        # The real-time loop thread ticks the planner; goals, stop and parameters change it
        # from the executor thread (re-entrant: a pending goal is taken while starting).
        self._lock = threading.RLock()

        # The 500 Hz topics travel as bytes (ccpr_ros.ros.wire): cheaper than rclpy's conversion.
        self._setpoint_writer = wire.MultiDOFJointTrajectoryWriter(conversions.CARRIER_JOINT,
                                                                   self._rig.world_frame)
        self._setpoint_pub = self.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint',
                                                   qos.COMMAND_PUB)
        self._path_pub = self.create_publisher(Path, 'planned_path', qos.STATE_PUB)
        self._status_pub = self.create_publisher(DiagnosticStatus, '~/goal_status', qos.LATCHED)
        # sim time: commands waiting for the tick they take effect at (_timed)
        self._scheduled: list[tuple[int, int, Any, Any]] = []  # (tick [ns], order, take, msg)
        self._scheduled_count = 0
        self._late_commands = 0  # sim time: commands that came after the tick they name
        # the command subscriptions, whose matched publishers the diagnostics report (a sender
        # waits for its own: diagnostics.ConsumerMatch)
        self._command_subs = (
            self.create_subscription(PointStamped, 'carrier_goal', self._timed(self._on_goal),
                                     qos.GOAL_SUB),
            self.create_subscription(TwistStamped, 'cmd_vel', self._timed(self._on_cmd_vel),
                                     qos.GOAL_SUB),
            self.create_subscription(Path, 'carrier_path', self._timed(self._on_path),
                                     qos.GOAL_SUB))
        self._teleop_held = False  # after an abort: cmd_vel waits for a zero or a new stick
        self._last_cmd_vel: int | None = None  # [ns] node clock at the last cmd_vel
        self._cmd_vels = 0  # cmd_vel messages received
        self.create_subscription(PointStamped, 'carrier_position', self._on_position,
                                 qos.LOOP_SUB, raw=True)
        self._joint_states_sub = self.create_subscription(JointState, 'joint_states',
                                                          self._on_joint_states, qos.LOOP_SUB)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.create_subscription(DiagnosticStatus, 'safety_state', self._on_safety_state,
                                 qos.LATCHED)
        if self.get_parameter('use_sim_time').value:
            # Under sim time every /clock sample is a tick: rclpy's sim-time timers fire late
            # and coarsely (measured: 50-360 Hz instead of 500 with real_time_factor 2).
            self._loop = None
            self.create_subscription(ClockMsg, '/clock', self._on_clock, qos.LOOP_SUB)
        else:
            self._loop = LoopThread(self, 'trajectory_generator loop', self._rig.control.period,
                                    self._on_tick)
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Load the compiled kernels (teleop, fences, rope statics) now, not in the first goal
        # or stick command, then give back the LLVM pages only the loading touched (~65 MB).
        compile_all()
        centre = np.array([self._rig.box[0] / 2, self._rig.box[1] / 2, -self._rig.box[2] / 2])
        goal_rejection(centre, self._rig.world_frame, self._rig)
        release_library_pages('libllvmlite')
        self._publish_status(diagnostics.WARN, 'waiting for carrier_position or joint_states')
        if self._loop is not None:
            self._loop.start()
            # goals and paths are planned in a thread of their own (_plan_worker), and a path's
            # next legs ahead of the loop's tick
            self._jobs = queue.Queue()
            self._worker = threading.Thread(target=self._plan_worker, daemon=True,
                                            name='trajectory_generator planning')
            self._worker.start()

    # -- where the carrier is -----------------------------------------------------------------

    def _on_position(self, data: bytes) -> None:
        # 500 Hz: keep the bytes; the tick decodes the newest when it compares.
        self._position_data = data
        self._measured_time = self.get_clock().now().nanoseconds
        if self._planner is None:
            p = self._measured()
            if p is not None:
                self._start_at(p, 'carrier_position')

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
        if self._planner is not None:
            return
        try:
            (theta,) = conversions.joint_state_values(msg, self._rig.joints, ('position',),
                                                      'joint_states')
        except conversions.MessageError:
            return
        # carrier_position is the plant's own estimate (with elastic ropes the rigid-rope FK of
        # the winch angles is millimetres off): wait a moment for it before falling back.
        first = self._first_joint_states = self._first_joint_states or time.monotonic()
        if time.monotonic() - first < _PREFER_POSITION:
            return
        fk = kinematics.forward_kinematics(theta, self._rig)
        if fk.converged and float(fk.residual) < _FK_TOLERANCE:
            self._start_at(fk.position, 'forward kinematics of joint_states')

    def _start_at(self, p: np.ndarray, source: str) -> None:
        with self._lock:
            if self._planner is not None:
                return
            # The rope and motor check of every plan (core/motion/tension.py), for the
            # configured plant model: with elastic ropes goal plans are also jerk-limited.
            self._check = TensionCheck(self._rig) if self._settings.rope_check else None
            self._planner = OnlinePlanner(
                self._rig.control.period, self._rig.trajectory, p, fences=Fences(self._rig),
                check=self._check, teleop=TeleopSettings(timeout=self._settings.cmd_vel_timeout))
            # joint_states only find the start; at 500 Hz they would cost CPU for nothing after
            self.destroy_subscription(self._joint_states_sub)
            self._state = 'holding'
            self.get_logger().info(f'carrier at {np.round(p, 4).tolist()} ({source}): holding')
            self._publish_status(diagnostics.OK, f'holding at {np.round(p, 4).tolist()}')
            if self._pending is not None:
                pending, self._pending = self._pending, None
                self._on_goal(pending)  # refused if the plant does not follow

    def _on_safety_state(self, msg: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        state = values.get('state')
        if state == self._plant_state:
            return
        self._plant_state, self._plant_message = state, msg.message
        if state not in ('following', 'waiting') and self._pending is not None:
            pending, self._pending = self._pending, None
            self._reject(pending, f'the plant does not follow commands ({state}: {msg.message})')
        if state != 'following':
            with self._lock:
                self._abort(f'{msg.name.split(":")[0]} does not follow commands: {msg.message}')
        else:
            self.get_logger().info('the plant follows commands: the reference starts at the '
                                   'carrier')
            with self._lock:
                if self._pending is not None and self._planner is not None:
                    pending, self._pending = self._pending, None
                    self._on_goal(pending)

    def _plant_follows(self) -> bool:
        return self._plant_state in (None, 'following')

    def _abort(self, reason: str) -> None:
        """End the goal under way (hold the lock): the rig stopped without us."""
        measured = self._measured()
        if self._planner is not None and measured is not None:
            self._planner.reset(measured)
        if self._state == 'teleop':
            self._teleop_held = True  # a stick still pushed does not start it again by itself
        if self._state not in ('accepted', 'stopping', 'teleop', 'path'):
            return
        goal, self._goal = self._goal, None
        self._state = 'aborted'
        self.get_logger().error(f'goal {np.round(goal, 4).tolist() if goal is not None else ""} '
                                f'aborted: {reason}')
        self._publish_status(diagnostics.ERROR, f'aborted: {reason}')

    # -- goals ----------------------------------------------------------------------------------

    def _timed(self, take):
        """``take`` for each message, at the tick the message names (sim time).

        Under sim time a command takes effect at the first tick at or after its stamp plus
        ``command_delay`` (its arrival plus that if it is unstamped or stamped more than
        ``_STAMP_LEAD`` ahead of the clock), not at the tick it happens to arrive: a lockstep
        graph's clock runs on while a message is in DDS, so the arrival tick depends on the
        host's load, and one tick at 0.3 m/s is 0.6 mm of path. So the same stamped commands
        give the same reference, and a replay (``ccpr_replay --use-sim-time``, which moves the
        stamps and sends each ahead of its stamp) repeats its recording. One that comes after
        its tick is taken at once and counted (diagnostics: 'commands late'). In real time, or
        with ``command_delay`` 0, every command is taken on arrival.
        """
        def on_message(msg) -> None:
            delay = int(round(self._settings.command_delay * 1e9))
            arrival = self._last_tick
            if self._loop is not None or delay == 0 or arrival is None:
                take(msg)
                return
            tick = effect_time(conversions.nanoseconds(msg.header.stamp), arrival, delay,
                               _STAMP_LEAD)
            if tick <= arrival:
                self._late_commands += 1
                take(msg)
                return
            heapq.heappush(self._scheduled, (tick, self._scheduled_count, take, msg))
            self._scheduled_count += 1
        return on_message

    def _on_goal(self, msg: PointStamped) -> None:
        p = conversions.vector(msg.point)
        reason = goal_rejection(p, msg.header.frame_id, self._rig)
        if reason is not None:
            self._reject(msg, reason)
            return
        with self._lock:
            if self._planner is None or self._plant_state == 'waiting':
                self._pending = msg
                what = 'the carrier position is known' if self._planner is None else \
                    f'the plant follows commands ({self._plant_message})'
                self.get_logger().info(f'goal {p.tolist()} waits until {what}')
                return
            self._seq += 1
            seq = self._seq
        self._submit(lambda: self._plan_goal(msg, p, seq))

    def _submit(self, job) -> None:
        """Plan a command: in the planning thread in real time (the executor goes on taking
        carrier_position, which the loop's clock follows); at once under sim time."""
        if self._jobs is None:
            job()
        else:
            self._jobs.put(job)

    def _plan_worker(self) -> None:
        """Real time: the commands the executor hands over, in order; between them, a path's
        next leg ahead of the loop (:meth:`_plan_leg_ahead`)."""
        while self._loop is not None and not self._loop.stopped:
            try:
                job = self._jobs.get(timeout=0.02)
            except queue.Empty:
                job = self._plan_leg_ahead
            try:
                job()
            except Exception as exc:  # noqa: BLE001 (a broken job must not end the thread)
                self._log('error', 'planning thread', f'planning failed: {type(exc).__name__}: '
                          f'{exc}')

    def _plan_goal(self, msg: PointStamped, p: np.ndarray, seq: int) -> None:
        # Stamped goals are a stream (OnlinePlanner.track): a subject that moves is tracked on
        # its predicted moving state; a single goal, a far jump, a repeated or unstamped (0)
        # stamp, or a subject that stands is an ordinary move. ``now``: the time of the
        # reference state the plan starts from, in the goals' clock (ROS time).
        stamp = conversions.nanoseconds(msg.header.stamp) * 1e-9
        superseded = ''

        def command(planner: OnlinePlanner, now: float | None) -> float:
            nonlocal superseded
            superseded = (' (path superseded)' if planner.path is not None else
                          ' (teleop superseded)' if self._state == 'teleop' else '')
            return planner.track(p, stamp, now=stamp if now is None else now)

        def commit(duration: float) -> None:
            self._goal, self._goal_msg = p, msg
            self._plan_end = None
            self._accepted += 1
            self._last_goal_rejected = False
            self._state = 'accepted'

        try:
            duration, plan = self._plan_off_loop(command, commit, seq)
        except _Superseded:
            self.get_logger().info(f'goal {np.round(p, 4).tolist()} superseded by a later '
                                   f'command before it was planned')
            return
        except _Refused as exc:
            self._reject(msg, str(exc))
            return
        except TrajectoryError as exc:
            self._reject(msg, f'no trajectory to {p.tolist()}: {exc}')
            return
        subject = plan.subject
        tracking = subject is not None and subject.moving
        path = self._path(plan)
        # messages built outside the lock: a stream of goals must not hold up the loop thread
        if tracking:  # up to 20 a second: no log line for each
            speed = np.round(subject.velocity, 3).tolist()
            self._publish_status(diagnostics.OK, f'tracking a subject at '
                                 f'{np.round(p, 4).tolist()} moving at {speed} m/s',
                                 duration=duration)
        else:
            slowed = (f' (slowed to {plan.scale:.2f} of the limits: the ropes and motors hold '
                      f'it)' if plan.scale < 1.0 else '')
            self.get_logger().info(f'goal {np.round(p, 4).tolist()} accepted: {duration:.3f} s'
                                   f'{slowed}')
            self._publish_status(diagnostics.OK,
                                 f'moving to {np.round(p, 4).tolist()}{superseded}{slowed}',
                                 duration=duration)
        self._publish_path(path)

    def _plan_leg_ahead(self) -> None:
        """Plan a path's next leg ahead, off the loop (the planning thread, every 20 ms).

        If a path is flown and no fork is scheduled, a fork steps on to where the reference
        enters the next waypoint's blend radius and plans the leg there
        (:meth:`~OnlinePlanner.plan_next_leg`); it is scheduled to take over at that step. If
        the loop gets there first (a leg shorter than its planning) it plans the leg itself, as
        under sim time, where this thread does not run.
        """
        with self._lock:
            planner = self._planner
            if planner is None or planner.path is None or planner.scheduled:
                return
            plan = planner.fork()
            key = (planner.generation, id(plan._segment), plan.path.index)
            if key == self._legs_tried:
                return  # this leg is done with (the last one, or the loop planned it)
        self._legs_tried = key
        at = plan.plan_next_leg()
        if at is None:
            return
        with self._lock:
            if planner.schedule(plan, at):
                self._legs_ahead += 1

    def _plan_off_loop(self, command, commit, seq: int) -> tuple[Any, OnlinePlanner]:
        """Plan ``command(planner, now)`` without holding the lock the control loop waits on.

        Under the lock: a :meth:`~OnlinePlanner.fork` of the planner. Without it: the fork is
        stepped to where the loop will be once the plan is made (``lead`` ticks, from the
        planning times seen so far; none under sim time, where ticks and goals take turns on
        the executor) and takes the command there (the rope check and its time-scaling are the
        2-7 ms of it). Under the lock again: the fork is scheduled to take over at that tick
        (:meth:`~OnlinePlanner.schedule`, exact: the same steps from the same state) and
        ``commit(result)`` records the goal. If the loop got there first, or the planner was
        reset meanwhile (an abort, a restart from the carrier), it is done again with a longer
        lead; the last try plans under the lock. ``now`` is the fork's tick in ROS time.

        :raises _Refused: the plant does not follow commands (nothing changed).
        :raises TrajectoryError: the command refused (nothing changed).
        """
        period = self._rig.control.period
        lead = 0 if self._loop is None else int(np.ceil(2.0 * self._plan_seconds / period)) + 2
        for attempt in range(_PLAN_TRIES):
            last = attempt == _PLAN_TRIES - 1
            if last:
                self._lock.acquire()
            try:
                with self._lock:
                    if self._direct_seq > seq:
                        raise _Superseded()
                    if not self._plant_follows() or self._plant_state == 'waiting':
                        raise _Refused(f'the plant does not follow commands '
                                       f'({self._plant_state}: {self._plant_message})')
                    plan = self._planner.fork()
                    tick = self._last_tick
                    ahead = plan.clock - self._planner.clock  # a fork of a scheduled one
                t0 = time.perf_counter()
                steps = 0 if last else lead
                for _ in range(steps):
                    plan.update()
                at = plan.clock
                now = None if tick is None else tick * 1e-9 + ahead + steps * period
                result = command(plan, now)
                took = time.perf_counter() - t0
                self._plan_seconds = max(0.9 * self._plan_seconds + 0.1 * took, took)
                with self._lock:
                    if self._direct_seq > seq:
                        raise _Superseded()
                    if self._planner.schedule(plan, at):
                        commit(result)
                        return result, plan
                    self._late_plans += 1
            finally:
                if last:
                    self._lock.release()
            lead = 2 * lead + int(np.ceil(took / period))
        raise TrajectoryError('the planner was reset while the goal was planned (an abort or a '
                              'restart from the carrier): send it again')

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        """Teleoperation (OnlinePlanner.set_velocity): the latest command wins over a goal or
        a stop and the next goal wins over it; no command for ``cmd_vel_timeout`` brakes to
        rest. After the plant stopped following (an abort) the stick must be released (a zero
        command, or none for ``cmd_vel_timeout``) before it moves the carrier again."""
        v = conversions.vector(msg.twist.linear)
        frame = msg.header.frame_id
        now = self.get_clock().now().nanoseconds
        gap = None if self._last_cmd_vel is None else (now - self._last_cmd_vel) * 1e-9
        self._last_cmd_vel = now
        self._cmd_vels += 1
        if frame != self._rig.world_frame:
            self._refuse_cmd_vel(f"frame_id {frame!r} (cmd_vel is taken in "
                                 f"'{self._rig.world_frame}' only)")
            return
        if not np.isfinite(v).all():
            self._refuse_cmd_vel(f'linear velocity {v.tolist()} is not finite')
            return
        with self._lock:
            if self._planner is None or not self._plant_follows() \
                    or self._plant_state == 'waiting':
                self._refuse_cmd_vel('the carrier position is unknown' if self._planner is None
                                     else f'the plant does not follow commands '
                                     f'({self._plant_state}: {self._plant_message})')
                return
            if self._teleop_held:
                if v.any() and (gap is None or gap <= self._settings.cmd_vel_timeout):
                    return  # still the stick of before the abort: release it first
                self._teleop_held = False
            was = self._state
            self._planner.set_velocity(v)
            self._seq += 1
            self._direct_seq = self._seq  # a goal or path received before it is superseded
            self._goal = None
            self._state = 'teleop'
        if was != 'teleop':
            what = {'accepted': 'the goal under way is superseded',
                    'path': 'the path under way is superseded',
                    'stopping': 'the stop is superseded'}.get(was, 'from rest')
            self.get_logger().info(f'teleoperation (cmd_vel): {what}')
            self._publish_status(diagnostics.OK, f'teleop: cmd_vel drives the carrier ({what})')

    def _on_path(self, msg: Path) -> None:
        """Fly through the waypoints (OnlinePlanner.follow_path) with ``path_mode`` and
        ``path_blend``; every waypoint must be a goal the node would accept, else the path is
        refused naming the first bad one and nothing changes. ``once`` ends like a goal
        (``reached`` at the last waypoint); ``loop`` and ``ping-pong`` fly until another
        command."""
        frame = msg.header.frame_id
        points = np.array([conversions.vector(pose.pose.position) for pose in msg.poses])
        reason = None
        if not len(points):
            reason = 'it has no waypoints'
        for k, (pose, p) in enumerate(zip(msg.poses, points)):
            pose_frame = pose.header.frame_id or frame
            why = goal_rejection(p, pose_frame if pose_frame == frame else
                                 f'{pose_frame} (the path is in {frame})', self._rig)
            if why is not None:
                reason = f'waypoint {k} {np.round(p, 4).tolist()}: {why}'
                break
        if reason is None and self._planner is None:
            reason = 'the carrier position is unknown'
        if reason is not None:
            self._refuse_path(reason)
            return
        with self._lock:
            self._seq += 1
            seq = self._seq
        self._submit(lambda: self._plan_path(msg, points, frame, seq))

    def _refuse_path(self, reason: str) -> None:
        self._rejected += 1
        self._last_rejection = f'carrier_path: {reason}'
        self._last_goal_rejected = True
        self._log('error', 'carrier_path ' + re.sub(r'[-+]?\d[\d.e+-]*', '#', reason),
                  f'carrier_path refused, keeping the current motion: {reason}')
        self._publish_status(diagnostics.ERROR, f'rejected carrier_path: {reason}',
                             state='rejected')

    def _plan_path(self, msg: Path, points: np.ndarray, frame: str, seq: int) -> None:
        was, duration, reason = self._state, 0.0, None
        settings = self._settings
        once = settings.path_mode == 'once'

        def commit(_: float) -> None:
            self._goal = points[-1] if once else None
            self._goal_msg = conversions.point_stamped(points[-1], frame, msg.header.stamp)
            self._plan_end = None
            self._accepted += 1
            self._last_goal_rejected = False
            self._state = 'accepted' if once else 'path'

        try:
            duration, _ = self._plan_off_loop(
                lambda planner, now: planner.follow_path(points, settings.path_mode,
                                                         settings.path_blend), commit, seq)
        except _Superseded:
            self.get_logger().info('carrier_path superseded by a later command before it '
                                   'was planned')
            return
        except (_Refused, TrajectoryError) as exc:
            reason = str(exc)
        if reason is not None:
            self._refuse_path(reason)
            return
        what = {'teleop': ' (teleop superseded)', 'path': ' (path superseded)',
                'accepted': ' (goal superseded)'}.get(was, '')
        text = (f'following a path of {len(points)} waypoints ({self._settings.path_mode}, '
                f'blend {self._settings.path_blend:g} m){what}')
        self.get_logger().info(text)
        self._publish_status(diagnostics.OK, text, duration=duration)

    def _refuse_cmd_vel(self, reason: str) -> None:
        self._rejected += 1
        self._last_rejection = f'cmd_vel: {reason}'
        self._log('error', 'cmd_vel ' + re.sub(r'[-+]?\d[\d.e+-]*', '#', reason),
                  f'cmd_vel refused, nothing changed: {reason}')

    def _reject(self, msg: PointStamped, reason: str) -> None:
        self._rejected += 1
        self._last_rejection = reason
        self._last_goal_rejected = True
        # at most a line a second per kind of reason (the numbers left out), however many come
        self._log('error', re.sub(r'[-+]?\d[\d.e+-]*', '#', reason),
                  f'goal rejected, keeping the current motion: {reason}')
        self._publish_status(diagnostics.ERROR, f'rejected: {reason}', goal=msg, state='rejected')

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self._planner is None:
                response.success = False
                response.message = 'carrier position unknown: nothing to stop'
                return response
            duration = self._planner.stop()
            self._seq += 1
            self._direct_seq = self._seq  # a goal or path received before it is superseded
            self._goal = None
            self._state = 'stopping' if duration > 0.0 else 'stopped'
            path = self._path()
        response.success = True
        response.message = f'stopping within the limits in {duration:.3f} s, then holding'
        self.get_logger().info(response.message)
        self._publish_status(diagnostics.OK, response.message, duration=duration)
        self._publish_path(path)
        return response

    # -- the reference ----------------------------------------------------------------------------

    def _on_clock(self, msg: ClockMsg) -> None:
        t = conversions.nanoseconds(msg.clock)
        # a re-sent /clock (lockstep kick) ticks only if that instant was missed
        if self._last_tick is None or t - self._last_tick >= self._rig.control.period * 0.5e9:
            while self._scheduled and self._scheduled[0][0] <= t:  # the commands due (_timed)
                _, _, take, msg = heapq.heappop(self._scheduled)
                take(msg)
            self._on_tick(Time(nanoseconds=t, clock_type=ClockType.ROS_TIME))

    def _on_tick(self, now: Time | None = None) -> None:
        with self._lock:
            if self._planner is None:
                return
            now = now if now is not None else self.get_clock().now()
            # A little late (a loaded host skips a deadline, /clock steps by a few periods under
            # use_sim_time): advance by the time elapsed. Much later: this node stalled; the
            # plan's time pauses rather than jumping ahead of the carrier.
            periods = 1
            if self._last_tick is not None:
                periods = max(round((now.nanoseconds - self._last_tick) * 1e-9
                                    / self._rig.control.period), 1)
                if self._loop is not None and periods > _LATE_TICK:
                    self._stall_began(self._last_tick)
                    periods = 1
            self._last_tick = now.nanoseconds
            if not self._plant_follows():
                # The plant holds the carrier itself: hold the reference where it is (and end
                # a goal that came meanwhile).
                self._abort(f'the plant does not follow commands ({self._plant_state}: '
                            f'{self._plant_message})')
                periods = 0
            elif self._loop is not None and self._state_late(now.nanoseconds):
                periods = 0  # the plan's time follows the plant's state, not the wall clock
            elif self._stalled_since is not None:
                self._resume(now.nanoseconds)
            else:
                self._restart_if_left_behind(now.nanoseconds)
            ref = self._planner.state
            for _ in range(min(periods, _MAX_CATCH_UP)):
                ref = self._planner.update()
            self._setpoint_pub.publish(self._setpoint_writer.write(
                wire.Time(*divmod(now.nanoseconds, 1_000_000_000)), ref.position, ref.velocity,
                ref.acceleration))
            self._monitor.tick(now.nanoseconds * 1e-9)
            error = self._planner.path_error
            if error is not None and error != self._path_error \
                    and self._state in ('accepted', 'path'):
                # a leg the ropes cannot hold, from rest either: the path ends where it stands
                self._path_error, self._goal, self._state = error, None, 'failed'
                self.get_logger().error(f'carrier_path failed: {error}')
                self._publish_status(diagnostics.ERROR, f'failed: carrier_path stopped at its '
                                     f'last safe waypoint: {error}')
            if not ref.done or periods == 0:
                return
            if self._state == 'accepted':
                self._check_arrival(now.nanoseconds)
            elif self._state == 'stopping':
                self._state = 'stopped'
                self._publish_status(diagnostics.OK,
                                     f'stopped at {np.round(ref.position, 4).tolist()}')
            elif self._state == 'teleop' and not self._planner.teleoperated:
                self._state = 'stopped'
                self._publish_status(diagnostics.OK, f'teleop ended (no cmd_vel for '
                                     f'{self._settings.cmd_vel_timeout:g} s): stopped at '
                                     f'{np.round(ref.position, 4).tolist()}')

    def _check_arrival(self, now: int) -> None:
        """The plan has ended: 'reached' once the measured carrier is at the goal (hold the
        lock); 'failed' if it is not there ``arrival_timeout`` later."""
        goal = self._goal
        measured = self._measured()
        fresh = self._measured_time is not None and (now - self._measured_time) * 1e-9 <= _FRESH
        if self._plan_end is None:
            self._plan_end = now
        distance = float(np.linalg.norm(measured - goal)) if measured is not None else 0.0
        if measured is None or not fresh or distance <= self._rig.trajectory.goal_tolerance:
            self._state = 'reached'
            self.get_logger().info(f'goal {np.round(goal, 4).tolist()} reached')
            self._publish_status(diagnostics.OK, f'reached {np.round(goal, 4).tolist()}')
        elif (now - self._plan_end) * 1e-9 > self._settings.arrival_timeout:
            self._state = 'failed'
            text = (f'failed: the plan ended {self._settings.arrival_timeout:g} s ago but the '
                    f'carrier is {distance * 1e3:.1f} mm from the goal (trajectory.goal_tolerance '
                    f'{self._rig.trajectory.goal_tolerance * 1e3:g} mm)')
            self.get_logger().error(f'goal {np.round(goal, 4).tolist()} {text}')
            self._publish_status(diagnostics.ERROR, text)

    def _state_late(self, now: int) -> bool:
        """Whether the plant's newest state is more than a few periods old (real time): then
        the plan waits for it, so the reference never runs more than that ahead of the rig;
        older than ``state_timeout`` it is a stall (counted, and the resume checks the gap)."""
        if self._measured_time is None:
            return False
        age = (now - self._measured_time) * 1e-9
        if age > self._settings.state_timeout:
            self._stall_began(self._measured_time)
        return age > _STATE_LEAD * self._rig.control.period

    def _stall_began(self, since: int) -> None:
        if self._stalled_since is None:
            self._stalled_since = since
            self._stalls += 1

    def _resume(self, now: int) -> None:
        """The state is back after a stall: go on, from the carrier if they came apart."""
        stalled = (now - self._stalled_since) * 1e-9
        self._stalled_since = None
        self._moving_check = None
        measured = self._measured()
        if measured is None:
            return
        gap = float(np.linalg.norm(self._planner.state.position - measured))
        if gap <= max(self._settings.replan_error, self._rig.trajectory.goal_tolerance):
            self.get_logger().info(f'stalled {stalled:.3f} s: the plan resumes '
                                   f'({gap * 1e3:.1f} mm from the carrier)')
            return
        goal = self._goal if self._state == 'accepted' else None
        self._planner.reset(measured)
        if goal is not None and not self._retarget(goal):
            return
        self.get_logger().warning(
            f'stalled {stalled:.3f} s with the reference {gap:.3f} m from the carrier: '
            f'the plan restarts from {np.round(measured, 4).tolist()}'
            + (f' to {np.round(goal, 4).tolist()}' if goal is not None else ', holding'))

    def _retarget(self, goal: np.ndarray) -> bool:
        """Plan the goal again from a restarted reference (hold the lock; the loop thread, so
        under the lock: rare); one the rope check refuses from there ends as 'aborted'."""
        try:
            self._planner.set_target(goal)
        except TrajectoryError as exc:
            self._goal, self._state = None, 'aborted'
            self.get_logger().error(f'goal {np.round(goal, 4).tolist()} aborted: {exc}')
            self._publish_status(diagnostics.ERROR, f'aborted: restarted from the carrier, '
                                 f'the goal cannot be planned from there: {exc}')
            return False
        return True

    def _restart_if_left_behind(self, now: int) -> None:
        """Restart the plan from the measured carrier when the loop has let it fall far behind.

        While a controller is dead the reference would run on to the goal; the restarted
        controller would then chase it, saturated, faster than the trajectory limits allow.
        Restarting the reference where the carrier is, towards the same goal, keeps every
        resumed motion within the limits.
        """
        limit = self._settings.replan_error
        if limit == 0.0 or self._measured_time is None \
                or (now - self._measured_time) * 1e-9 > _FRESH:
            return
        if self._last_replan is not None and (now - self._last_replan) * 1e-9 < _REPLAN_HOLDOFF:
            return
        measured = self._measured()
        if measured is None:
            return
        # A carrier that moves is driven: a controller catching up (after a restart, or a gust)
        # closes the gap itself, and a plan restarted at rest under a moving carrier would only
        # be overtaken. Only a carrier that has nearly stopped was left behind.
        before = self._moving_check
        age = (now - before[0]) * 1e-9 if before is not None else np.inf
        if age > 2 * _SPEED_WINDOW:
            self._moving_check = (now, measured)
        if not _SPEED_WINDOW <= age <= 2 * _SPEED_WINDOW:
            return  # no speed over a window long enough yet
        if np.linalg.norm(measured - before[1]) / age > _STILL * self._rig.trajectory.max_speed:
            return
        error = float(np.linalg.norm(self._planner.state.position - measured))
        if error <= limit:
            return
        self._last_replan = now
        self._replans += 1
        self._planner.reset(measured)
        goal = self._goal if self._state in ('accepted', 'reached') else None
        if goal is not None and self._retarget(goal):
            self._state = 'accepted'  # 'reached' is announced again on arrival
        self.get_logger().warning(
            f'reference {error:.3f} m from the carrier (replan_error {limit} m): restarting the '
            f'plan from {np.round(measured, 4).tolist()}'
            + (f' to {np.round(goal, 4).tolist()}' if goal is not None else ', holding'),
            throttle_duration_sec=1.0)

    def _path(self, planner: OnlinePlanner | None = None) -> np.ndarray:
        """Positions along the rest of the plan, every ``path_step`` (hold the lock, or pass a
        fork of the planner that nothing else steps)."""
        planner = planner or self._planner
        steps = int(np.ceil(planner.time_to_go / self._settings.path_step))
        times = np.append(np.arange(steps) * self._settings.path_step, planner.time_to_go)
        positions, _, _ = planner.preview(times)
        return positions

    def _publish_path(self, positions: np.ndarray) -> None:
        self._path_pub.publish(conversions.path_msg(positions, self._rig.world_frame,
                                                    self.get_clock().now().to_msg()))

    def _publish_status(self, level: bytes, message: str, goal: PointStamped | None = None,
                        state: str | None = None, duration: float = 0.0) -> None:
        goal = goal if goal is not None else self._goal_msg
        values: dict[str, Any] = {'state': state or self._state, 'duration': duration}
        if goal is not None:
            values.update({'x': goal.point.x, 'y': goal.point.y, 'z': goal.point.z,
                           'frame_id': goal.header.frame_id,
                           'stamp': f'{goal.header.stamp.sec}.{goal.header.stamp.nanosec:09d}'})
        self._status_pub.publish(diagnostics.status(NAME, 'goal', level, message, values))

    # -- parameters and diagnostics ---------------------------------------------------------------

    def _on_set_parameters(self, parameters):
        try:
            rig = params.live_rig_update(self._rig, parameters)
            with self._lock:
                if self._planner is not None and rig.trajectory != self._rig.trajectory:
                    self._planner.set_limits(rig.trajectory)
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
        with self._lock:  # a consistent picture of what the loop thread steps
            stats = self._monitor.take()
            ref = self._planner.state if self._planner is not None else None
            time_to_go = self._planner.time_to_go if self._planner is not None else 0.0
        if self._loop is not None and self._loop.error:
            level, message = diagnostics.ERROR, f'reference loop died: {self._loop.error}'
        elif ref is None:
            level, message = diagnostics.WARN, 'waiting for carrier_position or joint_states'
        else:
            level, message = diagnostics.OK, self._state
        values = diagnostics.loop_values(stats, self._rig.control.rate_hz)
        if ref is not None:
            values.update({'reference [m]': ref.position, 'speed [m/s]':
                           float(np.linalg.norm(ref.velocity)), 'time to go [s]': time_to_go})
            measured = self._measured()
            if measured is not None:
                values['tracking error [m]'] = float(np.linalg.norm(ref.position - measured))
        yield 'reference', level, message, values
        goal_level = diagnostics.WARN if self._last_goal_rejected else diagnostics.OK
        yield ('goals', goal_level,
               f'last rejection: {self._last_rejection}' if self._rejected else 'no rejections',
               {'accepted': self._accepted, 'rejected': self._rejected,
                'restarts from the carrier': self._replans, 'stalls': self._stalls,
                'plans overtaken by the loop': self._late_plans,
                'path legs planned ahead': self._legs_ahead,
                'commands late (sim time)': self._late_commands,
                'plant': self._plant_state or 'unknown',
                **diagnostics.publisher_counts(self._command_subs)})


def main(args: list[str] | None = None) -> int:
    """Console script ``trajectory_generator``."""
    return run(NAME, TrajectoryGeneratorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
