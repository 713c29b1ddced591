# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The online re-planner that the trajectory generator ticks at the control rate."""

from __future__ import annotations

import copy
import functools
from typing import Any

import numpy as np

from ccpr_ros.core.rig.config import TrajectoryLimits
from ccpr_ros.core.motion._common import (_DOF, _number, _RETRY_STEPS, _vector3, check_limits,
                                          TrajectoryError)
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.paths import BLEND, PathFollower
from ccpr_ros.core.motion.ruckig_planner import _Deferred, _plan, _plan_scaled
from ccpr_ros.core.motion.segments import _Hold, _Teleop, ReferenceState
from ccpr_ros.core.motion.teleop import at_rest, Teleop, teleop_step, TeleopSettings
from ccpr_ros.core.motion.tension import (checked_limits, CheckResult, HoldGuard, TensionCheck,
                                          time_scaled)
from ccpr_ros.core.motion.tracking import plan_to_subject, SubjectEstimate, SubjectFilter
from ccpr_ros.core.motion.trapezoid import TrapezoidalMove


def _command(method):
    """A command: once it has succeeded, forks made before it are stale and scheduled swaps
    are dropped (:meth:`OnlinePlanner.schedule`); a refused one changes nothing."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        result = method(self, *args, **kwargs)
        self.path_error = None
        self._generation += 1
        self._scheduled = []
        return result
    return wrapper


class OnlinePlanner:
    """Online re-planning of the carrier reference for streamed goals.

    Each :meth:`update` advances the reference by ``dt`` along the current plan. A new goal
    (:meth:`set_target`) is planned from the current reference position, velocity and
    acceleration, so the reference stays continuous in position and velocity (and in
    acceleration when jerk is limited) however often goals arrive. From rest with unlimited jerk
    the plan is the paper's straight trapezoid (:class:`TrapezoidalMove`); otherwise it is a
    ruckig trajectory whose path speed, acceleration and jerk stay within ``limits`` (module
    docstring). Every plan ends at rest; the reference then holds still until the next goal.

    With a jerk limit, a goal that arrives while the current state cannot turn within the
    limits (its acceleration still carries it too fast) waits: the current plan goes on and
    the goal is planned again every few steps, at the latest when the current plan has come
    to rest. With unlimited jerk a goal is always planned at once.

    :param dt: time step of :meth:`update` [s] (the control period), > 0.
    :param limits: path limits; ``max_jerk == 0`` means unlimited jerk (trapezoidal profiles).
    :param start_position: where the reference starts, at rest (3,) [m]; use the measured
        carrier position so that the first command does not jump.
    :param fences: the planner's fences (:class:`~.fences.Fences`); needed for teleoperation.
    :param check: the rope and motor check (:class:`~.tension.TensionCheck`): goals are then
        time-scaled until their plan passes, or refused (:mod:`.tension`); teleoperation is
        guarded by it.
    :param teleop: the dead-man timeout of :meth:`set_velocity`.
    :raises TrajectoryError: for a bad time step, limit or position.
    """

    def __init__(self, dt: float, limits: TrajectoryLimits, start_position: Any,
                 fences: Fences | None = None, check: TensionCheck | None = None,
                 teleop: TeleopSettings | None = None):
        self._dt = _number('dt', dt)
        self._limits = check_limits(limits)
        self._target: np.ndarray | None = None
        self._pending: np.ndarray | None = None
        self._since_retry = 0
        self._subject = SubjectFilter()
        self._fences = fences
        self._check = check
        self._guard = HoldGuard(check, limits.max_acceleration) if check is not None else None
        self._teleop = Teleop(teleop)
        self._clock = 0.0  # [s] planner time: dt per update()
        self._path: PathFollower | None = None
        self.last_check: CheckResult | None = None
        self.scale = 1.0  # time-scaling of the last goal's plan (1 = at the limits)
        self.path_error: str | None = None  # why the last path was dropped (a leg refused)
        self._path_retry: np.ndarray | None = None  # a refused leg, tried again from rest
        self._generation = 0  # commands taken (fork/schedule: a fork of an older one is stale)
        self._forked_from: int | None = None  # a fork: the generation of what it was made of
        self._scheduled: list[tuple[float, OnlinePlanner]] = []  # (planner time, fork) swaps
        self.reset(start_position)

    # -- state ---------------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Time step of :meth:`update` [s]."""
        return self._dt

    @property
    def limits(self) -> TrajectoryLimits:
        """Path limits in use."""
        return self._limits

    @property
    def state(self) -> ReferenceState:
        """Current reference (the last value :meth:`update` returned, or the held start)."""
        return ReferenceState(self._p.copy(), self._v.copy(), self._a.copy(), self.done)

    @property
    def target(self) -> np.ndarray | None:
        """Goal being followed or held (3,) [m]; ``None`` after :meth:`stop` or :meth:`reset`.
        (A fork scheduled to take over counts already: its goal.)"""
        if self._scheduled:
            return self._scheduled[-1][1].target
        return None if self._target is None else self._target.copy()

    @property
    def done(self) -> bool:
        """True while holding still (goal reached, stop complete, or nothing to do)."""
        return isinstance(self._segment, _Hold) and self._pending is None

    @property
    def waiting(self) -> bool:
        """True while a goal waits for a state it can be planned from (jerk limit only)."""
        return self._pending is not None

    @property
    def stopping(self) -> bool:
        """True while a :meth:`stop` is braking."""
        return self._stopping and not self.done

    @property
    def time_to_go(self) -> float:
        """Time until the current plan comes to rest [s]; 0 while holding.

        While a goal is :attr:`waiting` this is the time left on the plan still followed.
        """
        return max(self._segment.duration - self._t, 0.0)

    @property
    def distance_to_go(self) -> float:
        """Straight distance from the reference to where the current plan ends [m]."""
        return float(np.linalg.norm(self._segment.end - self._p))

    @property
    def plan_duration(self) -> float:
        """Duration of the current plan from its start [s]; 0 while holding."""
        return self._segment.duration

    # -- planning off the control loop --------------------------------------------------------

    def fork(self) -> OnlinePlanner:
        """A copy of this planner (of the last fork it has scheduled, if any) that
        advances and takes commands exactly as this one would, without touching it.

        For planning outside the lock a control loop waits on: fork under the lock, then
        (without it) :meth:`update` the fork ``n`` times to where this planner will be when the
        plan is ready, give it the command, and :meth:`schedule` it at that time under the lock
        again. The steps are the same arithmetic on the same state, so the fork's state at that
        time *is* this planner's: the swap does not jump.
        """
        source = self._scheduled[-1][1] if self._scheduled else self
        twin = copy.copy(source)
        twin._p, twin._v, twin._a = source._p.copy(), source._v.copy(), source._a.copy()
        if isinstance(source._segment, _Teleop):
            twin._segment = _Teleop(source._segment.end)
        twin._path = copy.deepcopy(source._path)
        twin._subject = copy.deepcopy(source._subject)
        twin._teleop = copy.deepcopy(source._teleop)
        twin._scheduled = []
        twin._forked_from = self._generation
        return twin

    def schedule(self, twin: OnlinePlanner, at: float) -> bool:
        """Become ``twin`` (a :meth:`fork` updated to planner time ``at``, then commanded) at
        the end of the :meth:`update` that reaches ``at`` (now, if this planner is there).

        :returns: False, and nothing changes, if this planner is already past ``at`` or took a
            command after the fork (plan again from a new fork).
        """
        if twin._forked_from != self._generation or self._clock > at + 0.5 * self._dt:
            return False
        self._scheduled.append((at, twin))
        self._swap_due()
        return True

    def _swap_due(self) -> None:
        while self._scheduled and self._clock >= self._scheduled[0][0] - 0.5 * self._dt:
            _, twin = self._scheduled.pop(0)
            # the live limits are this planner's (set_limits may have come after the fork)
            keep = {name: self.__dict__[name] for name in ('_scheduled', '_generation',
                                                           '_limits', '_guard')}
            self.__dict__.update(twin.__dict__)
            self.__dict__.update(keep)
            self._forked_from = None

    @property
    def generation(self) -> int:
        """How many commands this planner has taken (a fork of an older one is stale)."""
        return self._generation

    @property
    def scheduled(self) -> int:
        """How many forks are scheduled to take over (:meth:`schedule`)."""
        return len(self._scheduled)

    def plan_next_leg(self, horizon: float = 30.0) -> float | None:
        """On a :meth:`fork`: step on to where the path's next leg is planned (the step at
        which the reference enters the blend radius), so that the loop need not plan it.

        :returns: the planner time of that step (to :meth:`schedule` the fork at), or None
            when no leg comes within ``horizon`` seconds (no path, the last leg, a stop).
        """
        if self._path is None or self._path.last or self._path_retry is not None:
            return None
        index = self._path.index
        for _ in range(int(horizon / self._dt)):
            self._step()
            if self._path is None or self._path.index != index:
                return self._clock
            if self.done:
                return None
        return None

    # -- commands ------------------------------------------------------------------------------

    @_command
    def reset(self, position: Any) -> ReferenceState:
        """Hold still at ``position`` (3,) [m], dropping any plan and goal; returns the state."""
        p = _vector3('position', position)
        self._p, self._v, self._a = p, np.zeros(_DOF), np.zeros(_DOF)
        self._target = None
        self._pending = None
        self._stopping = False
        self._path, self._path_retry = None, None
        self._subject.reset()
        self._hold(p)
        return self.state

    @_command
    def set_target(self, target: Any) -> float:
        """Plan from the current reference to ``target`` (3,) [m], arriving at rest.

        :returns: the planned duration [s]; for a goal that has to wait (:attr:`waiting`), an
            estimate: the time left on the current plan plus a straight move from its end.
        :raises TrajectoryError: for a non-finite target or one not of shape (3,).
        """
        duration = self._goto(_vector3('target', target))
        self._path, self._path_retry = None, None
        return duration

    def _goto(self, goal: np.ndarray) -> float:
        if self._check is not None:
            duration = self._set_checked_target(goal)
            self._subject.reset()
            return duration
        self._subject.reset()
        planned = self._replan(goal)
        self._target = goal
        self._stopping = False
        if planned:
            return self._segment.duration
        return self.time_to_go + TrapezoidalMove(
            self._segment.end, goal, self._limits.max_speed, self._limits.max_acceleration
        ).duration

    def _set_checked_target(self, goal: np.ndarray) -> float:
        """:meth:`set_target` with the rope and motor check: the fastest time-scaling that
        passes, or a refusal that keeps the current motion."""
        rest = self._check.hold_rejection(goal)
        if rest is not None:
            raise TrajectoryError(f'the ropes cannot hold the carrier at {goal.tolist()}: {rest}')
        p, v, a = self._p.copy(), self._v.copy(), self._a.copy()
        try:
            limits = checked_limits(self._limits, self._check)
            plan, scale, result = time_scaled(
                lambda scale: _plan_scaled(p, v, a, goal, limits, scale), self._check)
        except _Deferred:
            raise TrajectoryError(f'no plan to {goal.tolist()} from this state yet (its '
                                  f'acceleration still carries it beyond the jerk limit); '
                                  f'send the goal again') from None
        self.last_check = result
        if plan is None:
            raise TrajectoryError(f'no plan to {goal.tolist()} the ropes and motors can hold, '
                                  f'even {1 / scale:.0f} times slower: {result.reason}')
        self._segment, self._t, self._pending = plan, 0.0, None
        self._target, self._stopping, self.scale = goal, False, scale
        return plan.duration

    @_command
    def follow_path(self, waypoints: Any, mode: str = 'once', blend: float = BLEND) -> float:
        """Fly through ``waypoints`` (N, 3) [m] without stopping at each (:mod:`.paths`):
        ``once`` (to rest at the last), ``loop`` or ``ping-pong`` (until another command).

        :returns: the duration of the plan to the first waypoint [s].
        :raises TrajectoryError: for a bad path, or (with a check) a first waypoint the ropes
            cannot reach safely; the current motion then goes on.
        """
        path = PathFollower(waypoints, mode, blend)
        duration = self._goto(path.target)
        self._path, self._path_retry = path, None
        return duration

    @property
    def path(self) -> PathFollower | None:
        """The path being flown (or by a fork scheduled to take over), or None."""
        if self._scheduled:
            return self._scheduled[-1][1].path
        return self._path

    @_command
    def set_velocity(self, velocity: Any, now: float | None = None) -> None:
        """Teleoperation: follow the velocity command [m/s] in ``world`` (:mod:`.teleop`).

        It cancels a goal, a track or a stop; the next goal cancels it. With no new command
        for the dead-man timeout the reference brakes to rest within the limits and holds.

        :param now: when the command came, in planner time (default: now).
        :raises TrajectoryError: for a bad velocity, or a planner without fences.
        """
        if self._fences is None:
            raise TrajectoryError('teleoperation needs the planner\'s fences (fences=...)')
        self._teleop.set_command(velocity, self._clock if now is None else now)
        self._path, self._path_retry = None, None
        if not isinstance(self._segment, _Teleop):
            self._subject.reset()
            self._segment, self._t, self._pending = _Teleop(self._p), 0.0, None
            self._target, self._stopping = None, False

    @property
    def teleoperated(self) -> bool:
        """Whether velocity commands drive the reference (until it has stopped after the
        dead man let go)."""
        return isinstance(self._segment, _Teleop)

    @property
    def clock(self) -> float:
        """Planner time [s]: ``dt`` per :meth:`update`."""
        return self._clock

    @_command
    def track(self, position: Any, stamp: float, now: float | None = None) -> float:
        """Follow a moving subject: one stamped goal of a stream (:mod:`.tracking`).

        The goal goes into the subject filter; the reference is planned from its current state
        onto the subject's predicted moving state. A single goal, a far jump or a subject that
        stands is an ordinary move (as :meth:`set_target`).

        :param stamp: the goal's stamp [s].
        :param now: the time of the current reference state in the stamps' clock [s]
            (default: ``stamp``, a goal that arrived at once).
        :returns: the duration of the plan [s] (for a moving subject: until its predicted stop,
            should no further goal come). With a rope check, a chase that fails it becomes an
            ordinary checked move to the subject's latest position.
        :raises TrajectoryError: for a bad goal or stamp, or when no plan can be made.
        """
        estimate = self._subject.add(position, stamp)
        self._path, self._path_retry = None, None
        now = estimate.stamp if now is None else _number('now', now, positive=False)
        self._target = estimate.position.copy()
        self._stopping = False
        self._pending = None
        if self._check is not None and not estimate.moving:
            return self._set_checked_target(estimate.position)
        try:
            plan = plan_to_subject(self._p, self._v, self._a, estimate, now, self._limits,
                                   self._fences)
        except _Deferred:
            return self.time_to_go  # jerk limit: the current plan goes on; the next goal retries
        if self._check is not None:
            self.last_check = self._check.check_plan(plan)
            if not self.last_check.ok:  # not safe to chase: an ordinary (checked) move to it
                self._subject.reset()
                return self._set_checked_target(estimate.position)
        self._segment, self._t = plan, 0.0
        return plan.duration

    @property
    def subject(self) -> SubjectEstimate | None:
        """The subject estimate of the last :meth:`track` goal (``None`` without one)."""
        return self._subject.estimate

    @_command
    def stop(self) -> float:
        """Brake within the limits to rest and hold where the reference comes to rest.

        With unlimited jerk this is a straight-line deceleration at ``max_acceleration``
        against the current velocity.

        :returns: the time to rest [s].
        """
        self._pending = None
        self._path, self._path_retry = None, None
        self._subject.reset()
        self._replan(None)
        self._target = None
        self._stopping = True
        return self._segment.duration

    def set_limits(self, limits: TrajectoryLimits) -> None:
        """Change the limits live; they apply from the next goal (or stop) on.

        A plan under way keeps the limits it was made with: a motion does not change its
        character halfway. A goal planned from a state faster than a lowered speed limit first
        brakes straight to the new limit at the new acceleration limit (with a jerk limit:
        ruckig's braking phase, or the goal waits).
        """
        self._limits = check_limits(limits)
        if self._check is not None:
            self._guard = HoldGuard(self._check, self._limits.max_acceleration)

    def update(self) -> ReferenceState:
        """Advance the reference by one ``dt`` and return it.

        The returned state is the plan at the new time; once the plan's duration has passed it
        is the plan's end point exactly, at rest, with ``done`` true (unless a waiting goal
        is planned from there).
        """
        state = self._step()
        if self._scheduled:
            self._swap_due()
            return self.state
        return state

    def _step(self) -> ReferenceState:
        self._clock += self._dt
        if isinstance(self._segment, _Teleop):
            return self._teleop_update()
        self._t += self._dt
        p, v, a = self._segment.sample(self._t)
        if self._t >= self._segment.duration:
            self._hold(self._segment.end)
            p, v, a = self._segment.end.copy(), np.zeros(_DOF), np.zeros(_DOF)
        self._p, self._v, self._a = p, v, a
        if self._scheduled and self._clock >= self._scheduled[0][0] - 0.5 * self._dt:
            return self.state  # a fork takes over at this step: what follows, it has done
        if self._path is not None:
            self._path_update()
        if self._pending is not None:
            self._since_retry += 1
            if isinstance(self._segment, _Hold) or self._since_retry >= _RETRY_STEPS:
                self._replan(self._pending)
        return self.state

    def _path_update(self) -> None:
        path = self._path
        if self._path_retry is not None:  # a leg refused on the way: again from rest
            if not isinstance(self._segment, _Hold):
                return
            following, self._path_retry = self._path_retry, None
        else:
            following = path.advance(self._p)
            if following is None:
                return
        try:
            self._goto(following)
        except TrajectoryError as exc:
            if isinstance(self._segment, _Hold):  # refused from rest too: the path ends here
                self._path, self.path_error = None, (f'waypoint {path.index} '
                                                     f'{np.round(following, 4).tolist()}: {exc}')
            else:  # (a check refused the leg from the moving state) end the current leg at
                self._path_retry = following  # rest on its waypoint, then try from there
            return
        self._path = path

    def _teleop_update(self) -> ReferenceState:
        command = self._teleop.active(self._clock)
        self._p, self._v, self._a = teleop_step(self._p, self._v, self._a, command, self._dt,
                                                self._limits, self._fences, self._guard)
        self._segment.end = self._p
        if self._teleop.expired(self._clock) and at_rest(self._v, self._a):
            self._v, self._a = np.zeros(_DOF), np.zeros(_DOF)
            self._hold(self._p)
        return self.state

    def preview(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample the current plan ``t`` seconds ahead of now (scalar or array, t >= 0).

        ``preview(0)`` is the current state; useful for drawing the planned path.

        :returns: positions, velocities, accelerations, each of shape ``t.shape + (3,)``.
        """
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)) or np.any(t < 0.0):
            raise TrajectoryError(f'preview times must be finite and >= 0, got {t.tolist()}')
        samples = [(self._p, self._v, self._a) if ti == 0.0 or self.done
                   else self._segment.sample(self._t + ti) for ti in t.reshape(-1)]
        out = [np.array([s[k] for s in samples]).reshape(t.shape + (_DOF,)) for k in range(3)]
        return out[0], out[1], out[2]

    # -- internals -----------------------------------------------------------------------------

    def _hold(self, position: np.ndarray) -> None:
        self._segment = _Hold(position)
        self._t = 0.0

    def _replan(self, target: np.ndarray | None) -> bool:
        """Plan from the current state; a goal that cannot be planned yet becomes pending."""
        try:
            self._segment = _plan(self._p, self._v, self._a, target, self._limits)
        except _Deferred:
            self._pending, self._since_retry = target, 0
            return False
        self._pending = None
        self._t = 0.0
        return True
