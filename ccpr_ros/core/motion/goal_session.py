# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The goal session of the trajectory generator: what happens to each command, ROS-free.

:class:`GoalSession` owns the :class:`~ccpr_ros.core.motion.OnlinePlanner` and the state
published in ``~/goal_status`` (:class:`GoalState`). It is fed plain values (positions as numpy
arrays, times as integer nanoseconds of the node's clock, the plant's safety state as strings)
and answers with a list of :data:`Output`: the :class:`Reference` to publish, a
:class:`Status` change, :class:`Log` lines, the :class:`PlannedPath`, a :class:`PlanJob` to run
off the control loop, :class:`CarrierLocated`. The node (``ccpr_ros/nodes/trajectory_generator``)
converts messages, calls the session and publishes what it returns, in order.

What the session decides:

* the start: it holds where the carrier is first measured (``carrier_position``, or forward
  kinematics of ``joint_states`` if no position comes within :data:`PREFER_POSITION`);
* goals (a stream of stamped goals is tracked: :meth:`~OnlinePlanner.track`), paths,
  ``cmd_vel`` and stops, with the latest command winning; bad ones are refused and the motion
  kept (:func:`~ccpr_ros.core.motion.goal_check.goal_rejection`);
* arrival: ``reached`` once the plan has ended and the measured carrier is within
  ``trajectory.goal_tolerance``; ``failed`` if it is not there ``arrival_timeout`` later;
* never ahead of the rig: a plant that does not follow aborts the goal and holds at the
  carrier; the plan's time waits for the plant's newest state (real time), a long gap is a
  stall, and the plan resumes (from the carrier if the two came apart); a reference left far
  behind by a stopped carrier restarts at the carrier towards the same goal;
* off-loop planning: a command is planned on a fork of the planner without the lock the control
  loop waits on, and the fork is scheduled to take over at the tick it was planned for;
* sim time: a command takes effect at the tick its stamp plus ``command_delay`` names.

Thread safety: :attr:`GoalSession.lock` (re-entrant) guards the planner; every public method
takes it where it needs it. The control loop calls :meth:`GoalSession.tick`, the executor the
command methods, the planning thread :meth:`PlanJob.run` and :meth:`GoalSession.plan_leg_ahead`.
"""

from __future__ import annotations

import dataclasses
import enum
import heapq
import re
import threading
import time
from typing import Any, Callable, Protocol, Union

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion._kernels import compile_all
from ccpr_ros.core.motion.commands import effect_time
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.motion.goal_stream import STALE_GOAL, StreamIntake
from ccpr_ros.core.motion.teleop import TeleopSettings
from ccpr_ros.core.motion.tension import TensionCheck
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.loop_monitor import LoopMonitor, LoopStats
from ccpr_ros.core.rig.memory import release_library_pages

FK_TOLERANCE = 1e-3  # [m] RMS rope mismatch above which joint_states do not locate the carrier
MAX_CATCH_UP = 50  # control periods a late tick may make up for; beyond that the reference lags
REPLAN_HOLDOFF = 0.2  # [s] between two restarts from the measured position
FRESH = 0.1  # [s] a carrier_position older than this is not used to restart the plan
SPEED_WINDOW = 0.05  # [s] over which the carrier's speed is measured (longer than a rope ring)
STILL = 0.25  # a carrier slower than this fraction of max_speed has been left behind
LATE_TICK = 25  # periods: a tick later than this is a stall of this node (no catching up)
STATE_LEAD = 5  # periods: how far the plan's time may run ahead of the plant's newest state
PREFER_POSITION = 0.3  # [s] joint_states locate the carrier only if no carrier_position came
CHECK_CHUNK = 20  # path waypoints checked between two yields of the GIL (real time)
PLAN_TRIES = 3  # plans off the loop before one under the lock (GoalSession._plan_off_loop)
# [ns] sim time: a command stamped at most this far ahead of the clock is held to its stamp
# (a replay sends ahead so that it is not late); one further ahead counts from its arrival
STAMP_LEAD = 1_000_000_000
_NUMBER = re.compile(r'[-+]?\d[\d.e+-]*')  # left out of a throttled log line's cause


class GoalState(enum.Enum):
    """The session's state: ``values['state']`` of ``~/goal_status`` (the value is the wire
    string). ``rejected`` is only ever reported (a refused command keeps the state it found)."""

    WAITING = 'waiting'  # the carrier position is not known yet
    HOLDING = 'holding'  # located, no command yet
    ACCEPTED = 'accepted'  # a goal (or a path flown once) is under way
    REACHED = 'reached'
    FAILED = 'failed'
    REJECTED = 'rejected'
    ABORTED = 'aborted'  # the plant stopped following, or a restart could not plan the goal
    STOPPING = 'stopping'
    STOPPED = 'stopped'
    TELEOP = 'teleop'  # cmd_vel drives the carrier
    PATH = 'path'  # a path flown in a loop or ping-pong


class Level(enum.Enum):
    """A status's severity (the node maps it to DiagnosticStatus levels)."""

    OK = 0
    WARN = 1
    ERROR = 2


class SessionSettings(Protocol):
    """The node settings the session reads (``ros.node_settings.TrajectoryNodeSettings``)."""

    path_step: float
    replan_error: float
    state_timeout: float
    arrival_timeout: float
    cmd_vel_timeout: float
    path_mode: str
    path_blend: float
    rope_check: bool
    command_delay: float


@dataclasses.dataclass(frozen=True)
class GoalCommand:
    """A goal (a ``carrier_goal`` message): its position [m], frame and stamp [ns]."""

    position: np.ndarray
    frame_id: str
    stamp: int


@dataclasses.dataclass(frozen=True)
class Status:
    """A ``~/goal_status`` to publish: ``goal`` is the command it names (None: none yet)."""

    level: Level
    message: str
    state: GoalState
    goal: GoalCommand | None = None
    duration: float = 0.0

    def values(self) -> dict[str, Any]:
        """The status's key/values: ``state``, ``duration``, and the goal's ``x``, ``y``,
        ``z``, ``frame_id`` and ``stamp`` (``sec.nanosec``)."""
        values: dict[str, Any] = {'state': self.state.value, 'duration': self.duration}
        if self.goal is not None:
            x, y, z = (float(c) for c in self.goal.position)
            sec, nanosec = divmod(int(self.goal.stamp), 1_000_000_000)
            values.update({'x': x, 'y': y, 'z': z, 'frame_id': self.goal.frame_id,
                           'stamp': f'{sec}.{nanosec:09d}'})
        return values


@dataclasses.dataclass(frozen=True)
class Log:
    """A log line. ``cause``: throttled to a line a second per cause (counting the rest);
    ``throttle``: a warning, at most one such line per that many seconds."""

    level: str  # 'info' | 'warning' | 'error'
    text: str
    cause: str | None = None
    throttle: float | None = None


@dataclasses.dataclass(frozen=True)
class Reference:
    """The reference to publish at the tick ``stamp`` [ns]."""

    stamp: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclasses.dataclass(frozen=True)
class PlannedPath:
    """Positions along the rest of the plan, every ``path_step`` [m]."""

    positions: np.ndarray


@dataclasses.dataclass(frozen=True)
class CarrierLocated:
    """The carrier was located: what only finds the start (joint_states) is not needed."""

    position: np.ndarray
    source: str


@dataclasses.dataclass(frozen=True)
class PlanJob:
    """A command to plan: ``run()`` off the control loop in real time (a planning thread), at
    once under sim time; it returns the outputs of the plan."""

    run: Callable[[], list]


Output = Union[Status, Log, Reference, PlannedPath, CarrierLocated, PlanJob]


class _Refused(Exception):
    """A command refused before it is planned (the reason is the message)."""


class _Superseded(Exception):
    """A goal or path that a later cmd_vel or stop superseded before it was planned."""


@dataclasses.dataclass
class SessionCounts:
    """What the goals diagnostics count."""

    accepted: int = 0
    rejected: int = 0
    replans: int = 0  # restarts from the carrier
    stalls: int = 0
    late_plans: int = 0  # plans the loop overtook (made again with a longer lead)
    legs_ahead: int = 0  # path legs planned ahead by the planning thread
    late_commands: int = 0  # sim time: commands that came after the tick they name
    cmd_vels: int = 0  # cmd_vel messages received
    stale_goals: int = 0  # goals of a stream dropped as stale (goal_stream.py)


def _rounded(p: np.ndarray) -> list:
    return np.round(p, 4).tolist()


class CommandSchedule:
    """Sim time: commands held until the tick they take effect at, in the order they came."""

    def __init__(self) -> None:
        self._held: list[tuple[int, int, Any]] = []  # a heap of (tick [ns], order, item)
        self._count = 0

    def __len__(self) -> int:
        return len(self._held)

    def hold(self, tick: int, item: Any) -> None:
        heapq.heappush(self._held, (tick, self._count, item))
        self._count += 1

    def due(self, t: int) -> list[Any]:
        """The items due at the tick ``t`` [ns], taken out."""
        due = []
        while self._held and self._held[0][0] <= t:
            due.append(heapq.heappop(self._held)[2])
        return due


class LeftBehindCheck:
    """Whether a carrier that has (nearly) stopped was left behind by the reference.

    A carrier that moves is driven: a controller catching up (after a restart, or a gust)
    closes the gap itself, and a plan restarted at rest under a moving carrier would only be
    overtaken. So the carrier's speed is measured over a window of :data:`SPEED_WINDOW` to
    twice that, and only one slower than :data:`STILL` of ``max_speed`` with the reference more
    than the limit away counts; at most once per :data:`REPLAN_HOLDOFF`.
    """

    def __init__(self) -> None:
        self._last_restart: int | None = None  # [ns]
        self._speed_from: tuple[int, np.ndarray] | None = None  # [ns], [m]

    def holding_off(self, now: int) -> bool:
        """Whether a restart came less than :data:`REPLAN_HOLDOFF` before ``now`` [ns]."""
        return self._last_restart is not None \
            and (now - self._last_restart) * 1e-9 < REPLAN_HOLDOFF

    def forget_speed(self) -> None:
        """Measure the speed afresh (the positions before a gap say nothing of it)."""
        self._speed_from = None

    def check(self, now: int, measured: np.ndarray, reference: np.ndarray, limit: float,
              max_speed: float) -> float | None:
        """The reference's distance from the carrier [m] if the plan must restart from it
        (then counted as a restart at ``now`` [ns]), else None."""
        before = self._speed_from
        age = (now - before[0]) * 1e-9 if before is not None else np.inf
        if age > 2 * SPEED_WINDOW:
            self._speed_from = (now, measured)
        if not SPEED_WINDOW <= age <= 2 * SPEED_WINDOW:
            return None  # no speed over a window long enough yet
        if np.linalg.norm(measured - before[1]) / age > STILL * max_speed:
            return None
        error = float(np.linalg.norm(reference - measured))
        if error <= limit:
            return None
        self._last_restart = now
        return error


class GoalSession:
    """The goal session: commands in, the reference and what to report out.

    :param rig: the rig (limits, workspace, control period).
    :param settings: the node settings (:class:`SessionSettings`).
    :param realtime: ticked by a loop thread on the wall clock (else by sim-time ``/clock``:
        commands are timed by their stamps, ticks never count as late, no lead for planning).
    :param measured: the newest measured carrier position [m], or None (none, or not usable).
    :param clock: the node's clock [ns].
    :param monotonic: a monotonic clock [s] (how long joint_states came without a position).
    :param perf_counter: the clock that times a plan [s].
    """

    def __init__(self, rig: Rig, settings: SessionSettings, *, realtime: bool,
                 measured: Callable[[], np.ndarray | None], clock: Callable[[], int],
                 monotonic: Callable[[], float] = time.monotonic,
                 perf_counter: Callable[[], float] = time.perf_counter) -> None:
        self.rig, self.settings, self.realtime = rig, settings, realtime
        self._measured, self._clock = measured, clock
        self._monotonic, self._perf_counter = monotonic, perf_counter
        self.planner: OnlinePlanner | None = None
        self.check: TensionCheck | None = None
        self.state = GoalState.WAITING
        self.counts = SessionCounts()
        self.last_rejection = ''
        self._last_goal_rejected = False
        self._pending: GoalCommand | None = None  # a goal waiting for the carrier or the plant
        self._goal: np.ndarray | None = None  # the goal under way [m]
        self._goal_command: GoalCommand | None = None  # what the statuses name
        self.plant_state: str | None = None  # the plant supervisor's state; None: not known
        self._plant_message = ''
        self.monitor = LoopMonitor(rig.control.period)
        self.last_tick: int | None = None  # [ns] at the last tick
        self._measured_time: int | None = None  # [ns] at the last carrier_position
        self._left_behind = LeftBehindCheck()
        self._first_joint_states: float | None = None  # [s] monotonic
        self.stalled_since: int | None = None  # [ns] when the stall began
        self._plan_end: int | None = None  # [ns] when the current plan came to rest
        self._plan_seconds = 0.005  # [s] how long a plan took lately (the lead of the next)
        self._seq = 0  # commands received (goals, paths, cmd_vel, stop), in order
        self._direct_seq = 0  # the last cmd_vel or stop taken (at once, on the executor)
        self._legs_tried = None  # the leg the planning thread last planned ahead (or tried)
        self._path_error: str | None = None  # the last path_error reported
        self._teleop_held = False  # after an abort: cmd_vel waits for a zero or a new stick
        self._last_cmd_vel: int | None = None  # [ns] at the last cmd_vel
        self._scheduled = CommandSchedule()  # sim time: commands waiting for their tick
        self._stream = StreamIntake()  # which stamped goals of a stream are planned
        # The loop ticks the planner; commands and parameters change it from other threads
        # (re-entrant: a pending goal is taken while starting).
        self.lock = threading.RLock()

    def warm_up(self) -> None:
        """Load the compiled kernels (teleop, fences, rope statics) now, not in the first goal
        or stick command, then give back the LLVM pages only the loading touched."""
        compile_all()
        box = self.rig.box
        goal_rejection(np.array([box[0] / 2, box[1] / 2, -box[2] / 2]), self.rig.world_frame,
                       self.rig)
        release_library_pages('libllvmlite')

    # -- where the carrier is -----------------------------------------------------------------

    def waiting(self) -> list[Output]:
        """The status before the carrier is located."""
        return [Status(Level.WARN, 'waiting for carrier_position or joint_states', self.state,
                       self._goal_command)]

    @property
    def located(self) -> bool:
        """Whether the carrier was located (the planner holds or flies from there)."""
        return self.planner is not None

    def position_arrived(self) -> list[Output]:
        """A carrier_position came (read by ``measured``): the first one locates the carrier."""
        self._measured_time = self._clock()
        if self.planner is None:
            p = self._measured()
            if p is not None:
                return self.start_at(p, 'carrier_position')
        return []

    def joint_states(self, theta: np.ndarray) -> list[Output]:
        """Winch angles [rad]: they locate the carrier (forward kinematics) if no
        carrier_position came for :data:`PREFER_POSITION`."""
        if self.planner is not None:
            return []
        # carrier_position is the plant's own estimate (with elastic ropes the rigid-rope FK of
        # the winch angles is off): wait a moment for it before falling back.
        first = self._first_joint_states = self._first_joint_states or self._monotonic()
        if self._monotonic() - first < PREFER_POSITION:
            return []
        fk = kinematics.forward_kinematics(theta, self.rig)
        if fk.converged and float(fk.residual) < FK_TOLERANCE:
            return self.start_at(fk.position, 'forward kinematics of joint_states')
        return []

    def start_at(self, p: np.ndarray, source: str) -> list[Output]:
        """Hold at ``p`` (once): the planner starts there; a goal that waited is taken."""
        with self.lock:
            if self.planner is not None:
                return []
            # The rope and motor check of every plan (core/motion/tension.py), for the
            # configured plant model: with elastic ropes goal plans are also jerk-limited.
            self.check = TensionCheck(self.rig) if self.settings.rope_check else None
            self.planner = OnlinePlanner(
                self.rig.control.period, self.rig.trajectory, p, fences=Fences(self.rig),
                check=self.check, teleop=TeleopSettings(timeout=self.settings.cmd_vel_timeout))
            self.state = GoalState.HOLDING
            out: list[Output] = [
                CarrierLocated(p, source),
                Log('info', f'carrier at {_rounded(p)} ({source}): holding'),
                self._status(Level.OK, f'holding at {_rounded(p)}')]
            if self._pending is not None:
                pending, self._pending = self._pending, None
                out += self.goal(pending)  # refused if the plant does not follow
            return out

    # -- the plant ----------------------------------------------------------------------------

    def safety_state(self, state: str | None, name: str, message: str) -> list[Output]:
        """The plant supervisor's ``safety_state`` (``state`` value, status name, message)."""
        if state == self.plant_state:
            return []
        self.plant_state, self._plant_message = state, message
        out: list[Output] = []
        if state not in ('following', 'waiting') and self._pending is not None:
            pending, self._pending = self._pending, None
            out += self._reject(pending, f'the plant does not follow commands ({state}: '
                                         f'{message})')
        if state != 'following':
            with self.lock:
                out += self._abort(f'{name.split(":")[0]} does not follow commands: {message}')
        else:
            out.append(Log('info', 'the plant follows commands: the reference starts at the '
                                   'carrier'))
            with self.lock:
                if self._pending is not None and self.planner is not None:
                    pending, self._pending = self._pending, None
                    out += self.goal(pending)
        return out

    def _plant_follows(self) -> bool:
        return self.plant_state in (None, 'following')

    def _not_following(self) -> str:
        return f'the plant does not follow commands ({self.plant_state}: {self._plant_message})'

    def _abort(self, reason: str) -> list[Output]:
        """End the goal under way (hold the lock): the rig stopped without us."""
        measured = self._measured()
        if self.planner is not None and measured is not None:
            self.planner.reset(measured)
        if self.state is GoalState.TELEOP:
            self._teleop_held = True  # a stick still pushed does not start it again by itself
        if self.state not in (GoalState.ACCEPTED, GoalState.STOPPING, GoalState.TELEOP,
                              GoalState.PATH):
            return []
        goal, self._goal = self._goal, None
        self.state = GoalState.ABORTED
        return [Log('error', f'goal {_rounded(goal) if goal is not None else ""} aborted: '
                             f'{reason}'),
                self._status(Level.ERROR, f'aborted: {reason}')]

    # -- commands -----------------------------------------------------------------------------

    def schedule(self, stamp: int, item: Any) -> bool:
        """Sim time: hold ``item`` (a command stamped ``stamp`` [ns], 0: unstamped) until the
        first tick at or after its stamp plus ``command_delay`` (its arrival plus that if it is
        unstamped or stamped more than :data:`STAMP_LEAD` ahead of the clock), so the same
        stamped commands give the same reference whatever DDS's delivery. In real time, with
        ``command_delay`` 0, before the first tick or for one that comes after its tick
        (counted late): False, take it now."""
        delay = int(round(self.settings.command_delay * 1e9))
        arrival = self.last_tick
        if self.realtime or delay == 0 or arrival is None:
            return False
        tick = effect_time(stamp, arrival, delay, STAMP_LEAD)
        if tick <= arrival:
            self.counts.late_commands += 1
            return False
        self._scheduled.hold(tick, item)
        return True

    @property
    def scheduled(self) -> int:
        """Commands waiting for their tick (sim time)."""
        return len(self._scheduled)

    def clock_sample(self, t: int) -> list[Any] | None:
        """Sim time: a ``/clock`` sample [ns]. None if it is no tick (a re-sent sample of an
        instant already ticked); else the commands due at it, to take before :meth:`tick`."""
        if self.last_tick is not None and t - self.last_tick < self.rig.control.period * 0.5e9:
            return None
        return self._scheduled.due(t)

    def goal(self, command: GoalCommand) -> list[Output]:
        """A goal: refused (the motion kept), kept until the carrier is located or the plant
        follows, or a :class:`PlanJob`."""
        p = command.position
        reason = goal_rejection(p, command.frame_id, self.rig)
        if reason is not None:
            return self._reject(command, reason)
        with self.lock:
            if self.planner is None or self.plant_state == 'waiting':
                self._pending = command
                what = 'the carrier position is known' if self.planner is None else \
                    f'the plant follows commands ({self._plant_message})'
                return [Log('info', f'goal {p.tolist()} waits until {what}')]
            self._seq += 1
            seq = self._seq
        return [PlanJob(lambda: self._plan_goal(command, seq))]

    def _plan_goal(self, command: GoalCommand, seq: int) -> list[Output]:
        # Stamped goals are a stream (OnlinePlanner.track): a subject that moves is tracked on
        # its predicted moving state; a single goal, a far jump, a repeated or unstamped (0)
        # stamp, or a subject that stands is an ordinary move. ``now``: the time of the
        # reference state the plan starts from, in the goals' clock (ROS time).
        p = command.position
        if not self._stream.take(command.stamp, self.last_tick):
            self.counts.stale_goals = self._stream.dropped
            return [Log('warning', f'goals of a stream stamped more than {STALE_GOAL:g} s '
                                   f'before the tick they came at are dropped (a backlog): '
                                   f'{self.counts.stale_goals} so far', throttle=1.0)]
        stamp = command.stamp * 1e-9
        superseded = ''

        def plan(planner: OnlinePlanner, now: float | None) -> float:
            nonlocal superseded
            superseded = (' (path superseded)' if planner.path is not None else
                          ' (teleop superseded)' if self.state is GoalState.TELEOP else '')
            return planner.track(p, stamp, now=stamp if now is None else now)

        def commit(duration: float) -> None:
            self._goal, self._goal_command = p, command
            self._accept(GoalState.ACCEPTED)

        try:
            duration, planned = self._plan_off_loop(plan, commit, seq)
        except _Superseded:
            return [Log('info', f'goal {_rounded(p)} superseded by a later command before it '
                                f'was planned')]
        except _Refused as exc:
            return self._reject(command, str(exc))
        except TrajectoryError as exc:
            return self._reject(command, f'no trajectory to {p.tolist()}: {exc}')
        subject = planned.subject
        out: list[Output] = []
        if subject is not None and subject.moving:  # up to 20 a second: no log line for each
            speed = np.round(subject.velocity, 3).tolist()
            out.append(self._status(Level.OK, f'tracking a subject at {_rounded(p)} moving at '
                                              f'{speed} m/s', duration=duration))
        else:
            slowed = (f' (slowed to {planned.scale:.2f} of the limits: the ropes and motors '
                      f'hold it)' if planned.scale < 1.0 else '')
            out += [Log('info', f'goal {_rounded(p)} accepted: {duration:.3f} s{slowed}'),
                    self._status(Level.OK, f'moving to {_rounded(p)}{superseded}{slowed}',
                                 duration=duration)]
        return out + [PlannedPath(self._path(planned))]

    def _accept(self, state: GoalState) -> None:
        self._plan_end = None
        self.counts.accepted += 1
        self._last_goal_rejected = False
        self.state = state

    def path(self, points: np.ndarray, frames: list[str], frame: str, stamp: int
             ) -> list[Output]:
        """A path (``points`` (N, 3) [m], each pose's frame, '' for the path's ``frame``): one
        with no waypoints or more than ``trajectory.max_path_waypoints`` is refused at once;
        else a :class:`PlanJob` that checks every waypoint as a goal (off the loop: the
        planning thread in real time) and refuses the path naming the first bad one, nothing
        changed, or plans it."""
        reason = None
        limit = self.rig.trajectory.max_path_waypoints
        if not len(points):
            reason = 'it has no waypoints'
        elif len(points) > limit:
            reason = (f'it has {len(points)} waypoints, more than trajectory.max_path_waypoints '
                      f'({limit})')
        elif self.planner is None:  # nothing to plan: a bad waypoint is named first, as ever
            reason = self._waypoint_rejection(points, frames, frame) \
                or 'the carrier position is unknown'
        if reason is not None:
            return self._refuse_path(reason)
        with self.lock:
            self._seq += 1
            seq = self._seq
        return [PlanJob(lambda: self._plan_path(points, frames, frame, stamp, seq))]

    def _waypoint_rejection(self, points: np.ndarray, frames: list[str], frame: str
                            ) -> str | None:
        """Why the first bad waypoint would be refused as a goal, or None. In real time the
        GIL is given up every :data:`CHECK_CHUNK` waypoints, so the loop thread ticks on."""
        for k, (pose_frame, p) in enumerate(zip(frames, points)):
            if self.realtime and k % CHECK_CHUNK == CHECK_CHUNK - 1:
                time.sleep(0)
            pose_frame = pose_frame or frame
            why = goal_rejection(p, pose_frame if pose_frame == frame else
                                 f'{pose_frame} (the path is in {frame})', self.rig)
            if why is not None:
                return f'waypoint {k} {_rounded(p)}: {why}'
        return None

    def _plan_path(self, points: np.ndarray, frames: list[str], frame: str, stamp: int,
                   seq: int) -> list[Output]:
        reason = self._waypoint_rejection(points, frames, frame)
        if reason is not None:
            return self._refuse_path(reason)
        was, settings = self.state, self.settings
        once = settings.path_mode == 'once'

        def commit(_: float) -> None:
            self._goal = points[-1] if once else None
            self._goal_command = GoalCommand(points[-1], frame, stamp)
            self._accept(GoalState.ACCEPTED if once else GoalState.PATH)

        try:
            duration, _ = self._plan_off_loop(
                lambda planner, now: planner.follow_path(points, settings.path_mode,
                                                         settings.path_blend), commit, seq)
        except _Superseded:
            return [Log('info', 'carrier_path superseded by a later command before it was '
                                'planned')]
        except (_Refused, TrajectoryError) as exc:
            return self._refuse_path(str(exc))
        what = {GoalState.TELEOP: ' (teleop superseded)', GoalState.PATH: ' (path superseded)',
                GoalState.ACCEPTED: ' (goal superseded)'}.get(was, '')
        text = (f'following a path of {len(points)} waypoints ({settings.path_mode}, '
                f'blend {settings.path_blend:g} m){what}')
        return [Log('info', text), self._status(Level.OK, text, duration=duration)]

    def cmd_vel(self, v: np.ndarray, frame: str) -> list[Output]:
        """Teleoperation (:meth:`~OnlinePlanner.set_velocity`): the latest command wins over a
        goal or a stop and the next goal wins over it; no command for ``cmd_vel_timeout``
        brakes to rest. After the plant stopped following (an abort) the stick must be
        released (a zero command, or none for ``cmd_vel_timeout``) before it moves again."""
        now = self._clock()
        gap = None if self._last_cmd_vel is None else (now - self._last_cmd_vel) * 1e-9
        self._last_cmd_vel = now
        self.counts.cmd_vels += 1
        world = self.rig.world_frame
        if frame != world:
            return self._refuse_cmd_vel(f"frame_id {frame!r} (cmd_vel is taken in '{world}' "
                                        f"only)")
        if not np.isfinite(v).all():
            return self._refuse_cmd_vel(f'linear velocity {v.tolist()} is not finite')
        with self.lock:
            if self.planner is None or not self._plant_follows() \
                    or self.plant_state == 'waiting':
                return self._refuse_cmd_vel('the carrier position is unknown'
                                            if self.planner is None else self._not_following())
            if self._teleop_held:
                if v.any() and (gap is None or gap <= self.settings.cmd_vel_timeout):
                    return []  # still the stick of before the abort: release it first
                self._teleop_held = False
            was = self.state
            self.planner.set_velocity(v)
            self._supersede_queued()
            self.state = GoalState.TELEOP
        if was is GoalState.TELEOP:
            return []
        what = {GoalState.ACCEPTED: 'the goal under way is superseded',
                GoalState.PATH: 'the path under way is superseded',
                GoalState.STOPPING: 'the stop is superseded'}.get(was, 'from rest')
        return [Log('info', f'teleoperation (cmd_vel): {what}'),
                self._status(Level.OK, f'teleop: cmd_vel drives the carrier ({what})')]

    def _supersede_queued(self) -> None:
        """A command taken at once (cmd_vel, stop; hold the lock): a goal or path received
        before it, still being planned, is superseded."""
        self._seq += 1
        self._direct_seq = self._seq
        self._goal = None

    def stop(self) -> tuple[bool, str, list[Output]]:
        """Brake within the limits and hold: (success, the answer, outputs)."""
        with self.lock:
            if self.planner is None:
                return False, 'carrier position unknown: nothing to stop', []
            duration = self.planner.stop()
            self._supersede_queued()
            self.state = GoalState.STOPPING if duration > 0.0 else GoalState.STOPPED
            path = self._path()
        message = f'stopping within the limits in {duration:.3f} s, then holding'
        return True, message, [Log('info', message),
                               self._status(Level.OK, message, duration=duration),
                               PlannedPath(path)]

    def _refuse_path(self, reason: str) -> list[Output]:
        self.counts.rejected += 1
        self.last_rejection = f'carrier_path: {reason}'
        self._last_goal_rejected = True
        return [Log('error', f'carrier_path refused, keeping the current motion: {reason}',
                    cause='carrier_path ' + _NUMBER.sub('#', reason)),
                self._status(Level.ERROR, f'rejected carrier_path: {reason}',
                             state=GoalState.REJECTED)]

    def _refuse_cmd_vel(self, reason: str) -> list[Output]:
        self.counts.rejected += 1
        self.last_rejection = f'cmd_vel: {reason}'
        return [Log('error', f'cmd_vel refused, nothing changed: {reason}',
                    cause='cmd_vel ' + _NUMBER.sub('#', reason))]

    def _reject(self, command: GoalCommand, reason: str) -> list[Output]:
        self.counts.rejected += 1
        self.last_rejection = reason
        self._last_goal_rejected = True
        # at most a line a second per kind of reason (the numbers left out), however many come
        return [Log('error', f'goal rejected, keeping the current motion: {reason}',
                    cause=_NUMBER.sub('#', reason)),
                Status(Level.ERROR, f'rejected: {reason}', GoalState.REJECTED, command)]

    # -- planning off the loop ----------------------------------------------------------------

    def _plan_off_loop(self, command, commit, seq: int) -> tuple[Any, OnlinePlanner]:
        """Plan ``command(planner, now)`` without holding the lock the control loop waits on.

        Under the lock: a :meth:`~OnlinePlanner.fork` of the planner. Without it: the fork is
        stepped to where the loop will be once the plan is made (``lead`` ticks, from the
        planning times seen so far; none under sim time, where ticks and goals take turns on
        the executor) and takes the command there (the rope check and its time-scaling are most
        of it). Under the lock again: the fork is scheduled to take over at that tick
        (:meth:`~OnlinePlanner.schedule`, exact: the same steps from the same state) and
        ``commit(result)`` records the goal. If the loop got there first, or the planner was
        reset meanwhile (an abort, a restart from the carrier), it is done again with a longer
        lead; the last try plans under the lock. ``now`` is the fork's tick in ROS time.

        :raises _Refused: the plant does not follow commands (nothing changed).
        :raises _Superseded: a later cmd_vel or stop was taken (nothing changed).
        :raises TrajectoryError: the command refused (nothing changed).
        """
        period = self.rig.control.period
        lead = int(np.ceil(2.0 * self._plan_seconds / period)) + 2 if self.realtime else 0
        for attempt in range(PLAN_TRIES):
            last = attempt == PLAN_TRIES - 1
            if last:
                self.lock.acquire()
            try:
                with self.lock:
                    if self._direct_seq > seq:
                        raise _Superseded()
                    if not self._plant_follows() or self.plant_state == 'waiting':
                        raise _Refused(self._not_following())
                    plan = self.planner.fork()
                    tick = self.last_tick
                    ahead = plan.clock - self.planner.clock  # a fork of a scheduled one
                t0 = self._perf_counter()
                steps = 0 if last else lead
                for _ in range(steps):
                    plan.update()
                at = plan.clock
                now = None if tick is None else tick * 1e-9 + ahead + steps * period
                result = command(plan, now)
                took = self._perf_counter() - t0
                self._plan_seconds = max(0.9 * self._plan_seconds + 0.1 * took, took)
                with self.lock:
                    if self._direct_seq > seq:
                        raise _Superseded()
                    if self.planner.schedule(plan, at):
                        commit(result)
                        return result, plan
                    self.counts.late_plans += 1
            finally:
                if last:
                    self.lock.release()
            lead = 2 * lead + int(np.ceil(took / period))
        raise TrajectoryError('the planner was reset while the goal was planned (an abort or a '
                              'restart from the carrier): send it again')

    def plan_leg_ahead(self) -> list[Output]:
        """Plan a path's next leg ahead, off the loop (the planning thread, between commands).

        If a path is flown and no fork is scheduled, a fork steps on to where the reference
        enters the next waypoint's blend radius and plans the leg there
        (:meth:`~OnlinePlanner.plan_next_leg`); it is scheduled to take over at that step. If
        the loop gets there first (a leg shorter than its planning) it plans the leg itself, as
        under sim time, where no planning thread runs.
        """
        with self.lock:
            planner = self.planner
            if planner is None or planner.path is None or planner.scheduled:
                return []
            plan = planner.fork()
            key = (planner.generation, id(plan._segment), plan.path.index)
            if key == self._legs_tried:
                return []  # this leg is done with (the last one, or the loop planned it)
        self._legs_tried = key
        at = plan.plan_next_leg()
        if at is None:
            return []
        with self.lock:
            if planner.schedule(plan, at):
                self.counts.legs_ahead += 1
        return []

    # -- the reference ------------------------------------------------------------------------

    def tick(self, now: int | None = None) -> list[Output]:
        """A control period: step the plan and return the :class:`Reference` (with what changed
        on the way). ``now`` [ns]: the tick's time (None: the clock's, read under the lock)."""
        with self.lock:
            if self.planner is None:
                return []
            now = self._clock() if now is None else now
            out: list[Output] = []
            # A little late (a loaded host skips a deadline, /clock steps by a few periods under
            # use_sim_time): advance by the time elapsed. Much later: this node stalled; the
            # plan's time pauses rather than jumping ahead of the carrier.
            periods = 1
            if self.last_tick is not None:
                periods = max(round((now - self.last_tick) * 1e-9 / self.rig.control.period), 1)
                if self.realtime and periods > LATE_TICK:
                    self._stall_began(self.last_tick)
                    periods = 1
            self.last_tick = now
            if not self._plant_follows():
                # The plant holds the carrier itself: hold the reference where it is (and end
                # a goal that came meanwhile).
                out += self._abort(self._not_following())
                periods = 0
            elif self.realtime and self._state_late(now):
                periods = 0  # the plan's time follows the plant's state, not the wall clock
            elif self.stalled_since is not None:
                out += self._resume(now)
            else:
                out += self._restart_if_left_behind(now)
            ref = self.planner.state
            for _ in range(min(periods, MAX_CATCH_UP)):
                ref = self.planner.update()
            out.append(Reference(now, ref.position, ref.velocity, ref.acceleration))
            self.monitor.tick(now * 1e-9)
            error = self.planner.path_error
            if error is not None and error != self._path_error \
                    and self.state in (GoalState.ACCEPTED, GoalState.PATH):
                # a leg the ropes cannot hold, from rest either: the path ends where it stands
                self._path_error, self._goal, self.state = error, None, GoalState.FAILED
                out += [Log('error', f'carrier_path failed: {error}'),
                        self._status(Level.ERROR, f'failed: carrier_path stopped at its last '
                                                  f'safe waypoint: {error}')]
            if not ref.done or periods == 0:
                return out
            if self.state is GoalState.ACCEPTED:
                out += self._check_arrival(now)
            elif self.state is GoalState.STOPPING:
                self.state = GoalState.STOPPED
                out.append(self._status(Level.OK, f'stopped at {_rounded(ref.position)}'))
            elif self.state is GoalState.TELEOP and not self.planner.teleoperated:
                self.state = GoalState.STOPPED
                out.append(self._status(Level.OK, f'teleop ended (no cmd_vel for '
                                                  f'{self.settings.cmd_vel_timeout:g} s): '
                                                  f'stopped at {_rounded(ref.position)}'))
            return out

    def _check_arrival(self, now: int) -> list[Output]:
        """The plan has ended: 'reached' once the measured carrier is at the goal (hold the
        lock); 'failed' if it is not there ``arrival_timeout`` later."""
        goal = self._goal
        measured = self._measured()
        fresh = self._measured_time is not None and (now - self._measured_time) * 1e-9 <= FRESH
        if self._plan_end is None:
            self._plan_end = now
        distance = float(np.linalg.norm(measured - goal)) if measured is not None else 0.0
        tolerance = self.rig.trajectory.goal_tolerance
        if measured is None or not fresh or distance <= tolerance:
            self.state = GoalState.REACHED
            return [Log('info', f'goal {_rounded(goal)} reached'),
                    self._status(Level.OK, f'reached {_rounded(goal)}')]
        timeout = self.settings.arrival_timeout
        if (now - self._plan_end) * 1e-9 > timeout:
            self.state = GoalState.FAILED
            text = (f'failed: the plan ended {timeout:g} s ago but the carrier is '
                    f'{distance * 1e3:.1f} mm from the goal (trajectory.goal_tolerance '
                    f'{tolerance * 1e3:g} mm)')
            return [Log('error', f'goal {_rounded(goal)} {text}'),
                    self._status(Level.ERROR, text)]
        return []

    def _state_late(self, now: int) -> bool:
        """Whether the plant's newest state is more than a few periods old (real time): then
        the plan waits for it, so the reference never runs more than that ahead of the rig;
        older than ``state_timeout`` it is a stall (counted, and the resume checks the gap)."""
        if self._measured_time is None:
            return False
        age = (now - self._measured_time) * 1e-9
        if age > self.settings.state_timeout:
            self._stall_began(self._measured_time)
        return age > STATE_LEAD * self.rig.control.period

    def _stall_began(self, since: int) -> None:
        if self.stalled_since is None:
            self.stalled_since = since
            self.counts.stalls += 1

    def _resume(self, now: int) -> list[Output]:
        """The state is back after a stall: go on, from the carrier if they came apart."""
        stalled = (now - self.stalled_since) * 1e-9
        self.stalled_since = None
        self._left_behind.forget_speed()
        measured = self._measured()
        if measured is None:
            return []
        gap = float(np.linalg.norm(self.planner.state.position - measured))
        if gap <= max(self.settings.replan_error, self.rig.trajectory.goal_tolerance):
            return [Log('info', f'stalled {stalled:.3f} s: the plan resumes '
                                f'({gap * 1e3:.1f} mm from the carrier)')]
        goal = self._goal if self.state is GoalState.ACCEPTED else None
        self.planner.reset(measured)
        out = self._retarget(goal) if goal is not None else []
        if out:
            return out
        return [Log('warning', f'stalled {stalled:.3f} s with the reference {gap:.3f} m from '
                               f'the carrier: the plan restarts from {_rounded(measured)}'
                               + (f' to {_rounded(goal)}' if goal is not None else ', holding'))]

    def _retarget(self, goal: np.ndarray) -> list[Output]:
        """Plan the goal again from a restarted reference (hold the lock; the loop thread, so
        under the lock: rare); one the rope check refuses from there ends as 'aborted' (the
        outputs saying so; none if it is planned)."""
        try:
            self.planner.set_target(goal)
        except TrajectoryError as exc:
            self._goal, self.state = None, GoalState.ABORTED
            return [Log('error', f'goal {_rounded(goal)} aborted: {exc}'),
                    self._status(Level.ERROR, f'aborted: restarted from the carrier, the goal '
                                              f'cannot be planned from there: {exc}')]
        return []

    def _restart_if_left_behind(self, now: int) -> list[Output]:
        """Restart the plan from the measured carrier when the loop has let it fall far behind.

        While a controller is dead the reference would run on to the goal; the restarted
        controller would then chase it, saturated, faster than the trajectory limits allow.
        Restarting the reference where the carrier is, towards the same goal, keeps every
        resumed motion within the limits.
        """
        limit = self.settings.replan_error
        if limit == 0.0 or self._measured_time is None \
                or (now - self._measured_time) * 1e-9 > FRESH:
            return []
        if self._left_behind.holding_off(now):
            return []
        measured = self._measured()
        if measured is None:
            return []
        error = self._left_behind.check(now, measured, self.planner.state.position, limit,
                                        self.rig.trajectory.max_speed)
        if error is None:
            return []
        self.counts.replans += 1
        self.planner.reset(measured)
        goal = self._goal if self.state in (GoalState.ACCEPTED, GoalState.REACHED) else None
        out: list[Output] = []
        if goal is not None:
            out = self._retarget(goal)
            if not out:
                self.state = GoalState.ACCEPTED  # 'reached' is announced again on arrival
        return out + [Log('warning', f'reference {error:.3f} m from the carrier (replan_error '
                                     f'{limit} m): restarting the plan from {_rounded(measured)}'
                                     + (f' to {_rounded(goal)}' if goal is not None
                                        else ', holding'), throttle=1.0)]

    def _path(self, planner: OnlinePlanner | None = None) -> np.ndarray:
        """Positions along the rest of the plan, every ``path_step`` (hold the lock, or pass a
        fork of the planner that nothing else steps)."""
        planner = planner or self.planner
        step = self.settings.path_step
        steps = int(np.ceil(planner.time_to_go / step))
        times = np.append(np.arange(steps) * step, planner.time_to_go)
        positions, _, _ = planner.preview(times)
        return positions

    def _status(self, level: Level, message: str, state: GoalState | None = None,
                duration: float = 0.0) -> Status:
        return Status(level, message, state or self.state, self._goal_command, duration)

    # -- parameters and diagnostics -------------------------------------------------------------

    def set_rig(self, rig: Rig) -> None:
        """Live limits: the planner takes them from the next goal.

        :raises TrajectoryError: limits the planner refuses (nothing changed)."""
        with self.lock:
            if self.planner is not None and rig.trajectory != self.rig.trajectory:
                self.planner.set_limits(rig.trajectory)
        self.rig = rig

    def reference_report(self) -> tuple[LoopStats, Level, str, dict[str, Any]]:
        """The loop's statistics since the last report, and the reference's level, message and
        values (position, speed, time to go, the distance to the measured carrier)."""
        with self.lock:  # a consistent picture of what the loop thread steps
            stats = self.monitor.take()
            ref = self.planner.state if self.planner is not None else None
            time_to_go = self.planner.time_to_go if self.planner is not None else 0.0
        if ref is None:
            return stats, Level.WARN, 'waiting for carrier_position or joint_states', {}
        values = {'reference [m]': ref.position, 'speed [m/s]': float(np.linalg.norm(
            ref.velocity)), 'time to go [s]': time_to_go}
        measured = self._measured()
        if measured is not None:
            values['tracking error [m]'] = float(np.linalg.norm(ref.position - measured))
        return stats, Level.OK, self.state.value, values

    def goals_report(self) -> tuple[Level, str, dict[str, Any]]:
        """The goals' level (WARN after a rejected goal or path), message and counts."""
        level = Level.WARN if self._last_goal_rejected else Level.OK
        counts = self.counts
        message = (f'last rejection: {self.last_rejection}' if counts.rejected
                   else 'no rejections')
        return level, message, {
            'accepted': counts.accepted, 'rejected': counts.rejected,
            'restarts from the carrier': counts.replans, 'stalls': counts.stalls,
            'plans overtaken by the loop': counts.late_plans,
            'path legs planned ahead': counts.legs_ahead,
            'commands late (sim time)': counts.late_commands,
            'stale goals dropped': counts.stale_goals,
            'plant': self.plant_state or 'unknown'}
