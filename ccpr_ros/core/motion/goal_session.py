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

Its jobs live beside it: the value types in :mod:`.session_outputs`; goals and paths from
arrival to plan (which stamped goals of a stream are planned: :mod:`.goal_stream`) in
:mod:`.goal_commands`; planning on forks off the loop in :mod:`.planning_job`; the state,
arrival and refusals in :mod:`.goal_book`; stalls, resumes and a reference left behind in
:mod:`.following`.

Thread safety: :attr:`GoalSession.lock` (re-entrant) guards the planner; every public method
takes it where it needs it. The control loop calls :meth:`GoalSession.tick`, the executor the
command methods, the planning thread :meth:`PlanJob.run` and :meth:`GoalSession.plan_leg_ahead`.
"""

from __future__ import annotations

import heapq
import threading
import time
from typing import Any, Callable

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.motion import OnlinePlanner
from ccpr_ros.core.motion._kernels import compile_all
from ccpr_ros.core.motion.commands import effect_time
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.following import (  # noqa: F401 (LeftBehindCheck: tests)
    FRESH, LeftBehindCheck, RigFollowing)
from ccpr_ros.core.motion.goal_book import GoalBook
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.motion.goal_commands import PlannedCommands
from ccpr_ros.core.motion.planning_job import OffLoopPlanning
from ccpr_ros.core.motion.session_outputs import (  # noqa: F401 (the session's vocabulary)
    CarrierLocated, GoalCommand, GoalState, Level, Log, Output, PlanJob, PlannedPath, Reference,
    rounded as _rounded, SessionCounts, SessionSettings, Status)
from ccpr_ros.core.motion.teleop import TeleopSettings
from ccpr_ros.core.motion.tension import TensionCheck
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.loop_monitor import LoopMonitor, LoopStats
from ccpr_ros.core.rig.memory import release_library_pages

FK_TOLERANCE = 1e-3  # [m] RMS rope mismatch above which joint_states do not locate the carrier
MAX_CATCH_UP = 50  # control periods a late tick may make up for; beyond that the reference lags
LATE_TICK = 25  # periods: a tick later than this is a stall of this node (no catching up)
PREFER_POSITION = 0.3  # [s] joint_states locate the carrier only if no carrier_position came
# [ns] sim time: a command stamped at most this far ahead of the clock is held to its stamp
# (a replay sends ahead so that it is not late); one further ahead counts from its arrival
STAMP_LEAD = 1_000_000_000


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
        self._monotonic = monotonic
        self.planner: OnlinePlanner | None = None
        self.check: TensionCheck | None = None
        self.book = GoalBook()  # the state, the goal under way, arrival, refusals, counts
        self.pending: GoalCommand | None = None  # a goal waiting for the carrier or the plant
        self.plant_state: str | None = None  # the plant supervisor's state; None: not known
        self.plant_message = ''
        self.monitor = LoopMonitor(rig.control.period)
        self.last_tick: int | None = None  # [ns] at the last tick
        self.following = RigFollowing(self)  # stalls, resumes, a reference left behind
        self._first_joint_states: float | None = None  # [s] monotonic
        self._teleop_held = False  # after an abort: cmd_vel waits for a zero or a new stick
        self._last_cmd_vel: int | None = None  # [ns] at the last cmd_vel
        self._scheduled = CommandSchedule()  # sim time: commands waiting for their tick
        self.commands = PlannedCommands(self)  # goals (a stamped stream) and paths
        # The loop ticks the planner; commands and parameters change it from other threads
        # (re-entrant: a pending goal is taken while starting).
        self.lock = threading.RLock()
        self.planning = OffLoopPlanning(self.lock, rig.control.period, realtime, perf_counter,
                                        self.book.counts)

    @property
    def state(self) -> GoalState:
        """The session's state (``goal_status``)."""
        return self.book.state

    @state.setter
    def state(self, state: GoalState) -> None:
        self.book.state = state

    @property
    def stalled_since(self) -> int | None:
        """[ns] when the stall under way began (None: none)."""
        return self.following.stalled_since

    @property
    def counts(self) -> SessionCounts:
        """What the goals diagnostics count."""
        return self.book.counts

    @property
    def last_rejection(self) -> str:
        """Why the last command was refused ('' if none was)."""
        return self.book.last_rejection

    def carrier(self) -> np.ndarray | None:
        """The newest measured carrier position [m], or None (none, or not usable)."""
        return self._measured()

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
                       self.book.goal_command)]

    @property
    def located(self) -> bool:
        """Whether the carrier was located (the planner holds or flies from there)."""
        return self.planner is not None

    def position_arrived(self) -> list[Output]:
        """A carrier_position came (read by ``measured``): the first one locates the carrier."""
        self.following.measured_time = self._clock()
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
                self.book.status(Level.OK, f'holding at {_rounded(p)}')]
            if self.pending is not None:
                pending, self.pending = self.pending, None
                out += self.goal(pending)  # refused if the plant does not follow
            return out

    # -- the plant ----------------------------------------------------------------------------

    def safety_state(self, state: str | None, name: str, message: str) -> list[Output]:
        """The plant supervisor's ``safety_state`` (``state`` value, status name, message)."""
        if state == self.plant_state:
            return []
        self.plant_state, self.plant_message = state, message
        out: list[Output] = []
        if state not in ('following', 'waiting') and self.pending is not None:
            pending, self.pending = self.pending, None
            out += self.book.reject(pending, f'the plant does not follow commands ({state}: '
                                             f'{message})')
        if state != 'following':
            with self.lock:
                out += self._abort(f'{name.split(":")[0]} does not follow commands: {message}')
        else:
            out.append(Log('info', 'the plant follows commands: the reference starts at the '
                                   'carrier'))
            with self.lock:
                if self.pending is not None and self.planner is not None:
                    pending, self.pending = self.pending, None
                    out += self.goal(pending)
        return out

    def plant_follows(self) -> bool:
        return self.plant_state in (None, 'following')

    def not_following(self) -> str:
        return f'the plant does not follow commands ({self.plant_state}: {self.plant_message})'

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
        goal, self.book.goal = self.book.goal, None
        self.state = GoalState.ABORTED
        return [Log('error', f'goal {_rounded(goal) if goal is not None else ""} aborted: '
                             f'{reason}'),
                self.book.status(Level.ERROR, f'aborted: {reason}')]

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
        follows, or a :class:`PlanJob` (:meth:`PlannedCommands.goal`)."""
        return self.commands.goal(command)

    def path(self, points: np.ndarray, frames: list[str], frame: str, stamp: int
             ) -> list[Output]:
        """A carrier_path (:meth:`PlannedCommands.path`): refused, or a :class:`PlanJob`."""
        return self.commands.path(points, frames, frame, stamp)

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
            return self.book.refuse_cmd_vel(f"frame_id {frame!r} (cmd_vel is taken in '{world}' "
                                            f"only)")
        if not np.isfinite(v).all():
            return self.book.refuse_cmd_vel(f'linear velocity {v.tolist()} is not finite')
        with self.lock:
            if self.planner is None or not self.plant_follows() \
                    or self.plant_state == 'waiting':
                return self.book.refuse_cmd_vel('the carrier position is unknown'
                                                if self.planner is None else self.not_following())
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
                self.book.status(Level.OK, f'teleop: cmd_vel drives the carrier ({what})')]

    def _supersede_queued(self) -> None:
        """A command taken at once (cmd_vel, stop; hold the lock): a goal or path received
        before it, still being planned, is superseded."""
        self.planning.supersede()
        self.book.goal = None

    def stop(self) -> tuple[bool, str, list[Output]]:
        """Brake within the limits and hold: (success, the answer, outputs)."""
        with self.lock:
            if self.planner is None:
                return False, 'carrier position unknown: nothing to stop', []
            duration = self.planner.stop()
            self._supersede_queued()
            self.state = GoalState.STOPPING if duration > 0.0 else GoalState.STOPPED
            path = self.planned_path()
        message = f'stopping within the limits in {duration:.3f} s, then holding'
        return True, message, [Log('info', message),
                               self.book.status(Level.OK, message, duration=duration),
                               PlannedPath(path)]

    # -- planning off the loop ----------------------------------------------------------------

    def plan_off_loop(self, command, commit, seq: int) -> tuple[Any, OnlinePlanner]:
        """``command(planner, now)`` planned on a fork, off the loop's lock
        (:meth:`OffLoopPlanning.plan`); refused while the plant does not follow."""
        def refusal() -> str | None:
            following = self.plant_follows() and self.plant_state != 'waiting'
            return None if following else self.not_following()
        return self.planning.plan(self.planner, lambda: self.last_tick, refusal, command, commit,
                                  seq)

    def plan_leg_ahead(self) -> list[Output]:
        """Plan a path's next leg ahead, off the loop (the planning thread, between commands:
        :meth:`OffLoopPlanning.leg_ahead`)."""
        self.planning.leg_ahead(self.planner)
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
                    self.following.stall_began(self.last_tick)
                    periods = 1
            self.last_tick = now
            if not self.plant_follows():
                # The plant holds the carrier itself: hold the reference where it is (and end
                # a goal that came meanwhile).
                out += self._abort(self.not_following())
                periods = 0
            elif self.realtime and self.following.state_late(now):
                periods = 0  # the plan's time follows the plant's state, not the wall clock
            elif self.following.stalled_since is not None:
                out += self.following.resume(now)
            else:
                out += self.following.restart_if_left_behind(now)
            ref = self.planner.state
            for _ in range(min(periods, MAX_CATCH_UP)):
                ref = self.planner.update()
            out.append(Reference(now, ref.position, ref.velocity, ref.acceleration))
            self.monitor.tick(now * 1e-9)
            error = self.planner.path_error
            if error is not None and error != self.book.path_error \
                    and self.state in (GoalState.ACCEPTED, GoalState.PATH):
                # a leg the ropes cannot hold, from rest either: the path ends where it stands
                self.book.path_error, self.book.goal, self.state = error, None, GoalState.FAILED
                out += [Log('error', f'carrier_path failed: {error}'),
                        self.book.status(Level.ERROR, f'failed: carrier_path stopped at its last '
                                                      f'safe waypoint: {error}')]
            if not ref.done or periods == 0:
                return out
            if self.state is GoalState.ACCEPTED:
                out += self._check_arrival(now)
            elif self.state is GoalState.STOPPING:
                self.state = GoalState.STOPPED
                out.append(self.book.status(Level.OK, f'stopped at {_rounded(ref.position)}'))
            elif self.state is GoalState.TELEOP and not self.planner.teleoperated:
                self.state = GoalState.STOPPED
                out.append(self.book.status(Level.OK, f'teleop ended (no cmd_vel for '
                                                      f'{self.settings.cmd_vel_timeout:g} s): '
                                                      f'stopped at {_rounded(ref.position)}'))
            return out

    def _check_arrival(self, now: int) -> list[Output]:
        """The plan has ended: 'reached' or 'failed' (:meth:`GoalBook.arrival`; hold the
        lock)."""
        measured_time = self.following.measured_time
        fresh = measured_time is not None and (now - measured_time) * 1e-9 <= FRESH
        return self.book.arrival(now, self._measured(), fresh, self.rig.trajectory.goal_tolerance,
                                 self.settings.arrival_timeout)

    def planned_path(self, planner: OnlinePlanner | None = None) -> np.ndarray:
        """Positions along the rest of the plan, every ``path_step`` (hold the lock, or pass a
        fork of the planner that nothing else steps)."""
        planner = planner or self.planner
        step = self.settings.path_step
        steps = int(np.ceil(planner.time_to_go / step))
        times = np.append(np.arange(steps) * step, planner.time_to_go)
        positions, _, _ = planner.preview(times)
        return positions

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
        return self.book.report(self.plant_state)
