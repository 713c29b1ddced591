# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Following a moving subject: its velocity from stamped goals, and a plan to its moving state.

A stream of stamped goals (``carrier_goal`` at, say, 20 Hz) is a subject that moves. Planning
each goal as a target at rest makes the carrier trail it and surge between goals; here the
planner estimates where the subject is and how fast it goes, and plans onto that moving state.

**The filter** (:class:`SubjectFilter`): a least-squares polynomial fit over the goals of the
last ``window`` seconds (at most :data:`_WINDOW_GOALS`), evaluated at the newest stamp: a line
through two goals, a parabola through three or more. A parabola has no lag on a constant
acceleration, and on a circle of radius r at speed v (jerk v^3 / r^2) its bias over a 0.2 s
window is below 0.1 mm. The window is short (0.2 s, five goals at 20 Hz) so that a subject
that starts braking is seen within a few goals: a longer window overshoots a braking subject's
stop more (doc/motion.md, "Where the planner's constants come from"). Everything here is by
the stamps, not by when the goals arrive: goals that come in bursts (or with goals lost between)
stretch the window to :data:`_SPAN_GAPS` times their longest recent stamp gap, which is also the
goals' ``period`` the prediction coasts for. Three rules keep it from inventing motion:

* *a single goal or a new start*: a stamp that is not later than the previous one (0, say, from
  ``ros2 topic pub``), or a gap longer than ``max_gap``, starts over: one goal, at rest;
* *a jump*: a goal farther than ``jump`` from where the fit predicts it starts over too, so a
  far new goal is an ordinary move;
* *a stop*: two goals within ``still`` of each other mean the subject stands: at rest there.

**The plan** (:func:`plan_to_subject`): the subject's predicted path keeps its estimated
acceleration for one and a half goal periods (never past the instant its speed would stop
falling: a subject that brakes is not predicted to turn back), then coasts at constant velocity
(for ``coast`` seconds: two and a half goal periods, the time the next goals have to arrive in),
then stops straight. If no goal comes, the carrier thus comes to rest on that path instead of
running on. The reference is that path plus a correction ``e(t)``: ruckig takes the error
between the current reference and the subject (position and velocity) to zero, within what the
subject leaves of the limits. The subject's estimate is clipped to ``_SUBJECT_SPEED_SHARE`` of the
speed limit and ``_SUBJECT_ACCEL_SHARE`` of the acceleration limit; its path decelerates at
``a_s = max(|a|, _STOP_SHARE a_max)``; the correction gets ``v_max - |v|`` and ``a_max - a_s``
(and the jerk share), so by the triangle inequality the sum keeps ``|v| <= v_max`` and
``|a| <= a_max``. Once the correction is done the reference moves with the subject's estimate;
each new goal refreshes both. A subject faster than its share is followed at that speed (it
pulls away). With a jerk limit the predicted path has no acceleration piece and its stop is a
jerk-limited ruckig stop (an acceleration step would break the jerk limit); the correction then
does all the turning, with more lag.

**The fences** (``fences``, :class:`~ccpr_ros.core.motion.fences.Fences`): a subject that runs
toward the edge of the workspace is predicted to coast on and stop beyond it, and the plan
onto it would take the reference out of the envelope. So every plan that could reach a fence
within its duration at the speed limit is sampled (every :data:`_FENCE_SAMPLE` seconds and at
its end) before it is used: one that crosses a fence is
replaced by the ordinary move to the subject's latest position held inside the fences (the
goal itself passed the workspace check), and if that one crosses too (the reference already
heads at the fence), by the stop within the limits, whichever of the three goes least beyond.
"""

from __future__ import annotations

from collections import deque
import dataclasses
from typing import Any

import numpy as np

from ccpr_ros.core.rig.config import TrajectoryLimits
from ccpr_ros.core.motion._common import _DOF, _norm, _number, _vector3, TrajectoryError
from ccpr_ros.core.motion.ruckig_planner import _Deferred, _plan
from ccpr_ros.core.motion.segments import _Brake, _Chain

_WINDOW_GOALS = 8  # most goals in one fit (the window usually bounds it first)
_SUBJECT_SPEED_SHARE = 0.9  # of v_max the subject may take; the rest corrects errors
_SUBJECT_ACCEL_SHARE = 0.7  # of a_max (and j_max) for the subject's path; the rest corrects
_STOP_SHARE = 0.25  # of a_max at least for the subject's predicted stop
_ACCEL_PERIODS = 1.5  # goal periods the subject keeps its estimated acceleration
_COAST_PERIODS = 2.5  # goal periods the subject is predicted to coast before it stops
_COAST_RANGE = (0.05, 0.5)  # [s] bounds of that coast
_SPAN_GAPS = 1.5  # the fit's window spans at least this many of the longest recent stamp gaps
#: [s] how densely a tracking plan is checked against the fences: at most v_max x 20 ms
#: (10 mm at 0.5 m/s) between two samples, half of it missed at worst, well inside the band
#: between the fences and the envelope (fences.planning_clearance)
_FENCE_SAMPLE = 0.02


@dataclasses.dataclass(frozen=True)
class TrackingSettings:
    """How goals become a subject estimate (module docstring).

    :ivar window: goals of the last this many seconds are fitted [s].
    :ivar max_gap: a longer gap between two stamps starts over [s].
    :ivar jump: a goal this far from the prediction starts over [m].
    :ivar still: two goals this close mean the subject stands [m].
    """

    window: float = 0.2
    max_gap: float = 0.5
    jump: float = 0.1
    still: float = 5e-4


@dataclasses.dataclass(frozen=True)
class SubjectEstimate:
    """The subject at ``stamp``: position [m], velocity [m/s], acceleration [m/s^2].

    ``moving`` is false for a single goal, a jump, a stop: then velocity and acceleration are
    zero and a plan to it is an ordinary move. ``period`` is the longest time between the stamps
    of the stream's last goals [s] (0 with one goal): the goals' spacing by their stamps.
    """

    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    moving: bool
    period: float

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity predicted at time ``t`` (constant velocity from ``stamp``)."""
        return self.position + self.velocity * (t - self.stamp), self.velocity.copy()


class SubjectFilter:
    """Velocity and acceleration of a subject from its stamped goals (module docstring)."""

    def __init__(self, settings: TrackingSettings | None = None) -> None:
        self.settings = settings or TrackingSettings()
        self._goals: deque[tuple[float, np.ndarray]] = deque(maxlen=_WINDOW_GOALS)
        self._gaps: deque[float] = deque(maxlen=_WINDOW_GOALS)  # [s] between stamps
        self.estimate: SubjectEstimate | None = None

    def reset(self) -> None:
        """Forget every goal."""
        self._goals.clear()
        self._gaps.clear()
        self.estimate = None

    def add(self, position: Any, stamp: float) -> SubjectEstimate:
        """Take one goal at ``stamp`` [s] and return the new estimate."""
        p = _vector3('goal', position)
        stamp = _number('stamp', stamp, positive=False)
        s = self.settings
        last = self.estimate
        if last is None or stamp <= last.stamp or stamp - last.stamp > s.max_gap \
                or _norm(p - last.at(stamp)[0]) > s.jump:
            self._goals.clear()
            self._gaps.clear()
        elif _norm(p - self._goals[-1][1]) <= s.still:
            self._goals.clear()
            self._gaps.clear()
            self._goals.append((stamp, p))
            self.estimate = self._at_rest(p, stamp)
            return self.estimate
        else:
            self._gaps.append(stamp - last.stamp)
        self._goals.append((stamp, p))
        # goals that come in bursts (stamps 0.05 s apart every 0.3 s): the window spans the
        # last gap between bursts too, so the fit sees more than one burst's chord
        window = max(s.window, _SPAN_GAPS * self.spacing)
        while len(self._goals) > 2 and stamp - self._goals[0][0] > window:
            self._goals.popleft()
        self.estimate = self._fit(stamp) if len(self._goals) >= 2 else self._at_rest(p, stamp)
        return self.estimate

    @staticmethod
    def _at_rest(p: np.ndarray, stamp: float) -> SubjectEstimate:
        return SubjectEstimate(stamp, p.copy(), np.zeros(_DOF), np.zeros(_DOF), False, 0.0)

    def _fit(self, stamp: float) -> SubjectEstimate:
        t = np.array([g[0] for g in self._goals]) - stamp
        p = np.array([g[1] for g in self._goals])
        order = 2 if len(t) >= 3 else 1
        # Least squares in powers of (t - stamp): the constant, linear and quadratic terms are
        # the position, velocity and half the acceleration at the newest stamp.
        basis = np.vander(t, order + 1, increasing=True)
        coeffs, *_ = np.linalg.lstsq(basis, p, rcond=None)
        acceleration = 2.0 * coeffs[2] if order == 2 else np.zeros(_DOF)
        return SubjectEstimate(stamp, coeffs[0], coeffs[1], acceleration, True, self.spacing)

    @property
    def spacing(self) -> float:
        """The longest gap between the stamps of the stream's last goals [s] (0: one goal):
        the time the next goal may take, by the stamps, however the goals arrived."""
        return max(self._gaps, default=0.0)


class _Coast:
    """Constant velocity from a point for ``duration`` seconds."""

    def __init__(self, position: np.ndarray, velocity: np.ndarray, duration: float):
        self.start, self.velocity, self.duration = position, velocity, duration
        self.end = position + velocity * duration
        self.end_velocity = velocity

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = min(max(float(t), 0.0), self.duration)
        return self.start + self.velocity * t, self.velocity.copy(), np.zeros(_DOF)


class _Accelerate:
    """Constant acceleration from a state for ``duration`` seconds."""

    def __init__(self, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                 duration: float):
        self.start, self.velocity, self.acceleration = position, velocity, acceleration
        self.duration = duration
        self.end, self.end_velocity, _ = self.sample(duration)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = min(max(float(t), 0.0), self.duration)
        a = self.acceleration if t < self.duration else np.zeros(_DOF)
        return (self.start + self.velocity * t + 0.5 * self.acceleration * t * t,
                self.velocity + self.acceleration * t, a.copy())


class _Tracking:
    """The subject's predicted path plus a correction that takes the error to zero."""

    def __init__(self, subject: Any, correction: Any):
        self.subject, self.correction = subject, correction
        self.duration = max(subject.duration, correction.duration)
        self.end = subject.end + correction.end

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a = self.subject.sample(t)
        e, de, dde = self.correction.sample(t)
        return p + e, v + de, a + dde


def subject_path(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                 accelerate: float, coast: float, share: TrajectoryLimits) -> Any:
    """The subject's predicted path (module docstring): keep ``acceleration`` for
    ``accelerate`` seconds, coast for ``coast`` seconds, stop within ``share`` (the subject's
    part of the limits, which velocity and acceleration must already lie within)."""
    first: Any = _Accelerate(position, velocity, acceleration, accelerate)
    first = _Chain(first, _Coast(first.end, first.end_velocity, coast))
    end_velocity = first.second.end_velocity
    if share.max_jerk == 0.0:
        if not end_velocity.any():
            return first
        stop: Any = _Brake(first.end, end_velocity, share.max_acceleration, 0.0)
    else:
        stop = _plan(first.end, end_velocity, np.zeros(_DOF), None, share)
    return _Chain(first, stop)


def coast_time(estimate: SubjectEstimate) -> float:
    """How long the subject is predicted to coast before its predicted stop [s]."""
    lo, hi = _COAST_RANGE
    return min(max(_COAST_PERIODS * estimate.period, lo), hi)


def beyond_fences(plan: Any, fences: Any, step: float = _FENCE_SAMPLE,
                  max_speed: float | None = None) -> float:
    """How far a plan goes beyond the fences at most [m] (0: never), sampled every ``step``
    seconds and at its end. With ``max_speed`` (the plan's speed limit) the samples far from
    every fence are further apart: from a point ``d`` from the nearest fence the plan cannot
    reach one within ``d / max_speed`` seconds."""
    worst, t = 0.0, 0.0
    while True:
        d = float(fences.distances(plan.sample(t)[0])[0].min())
        worst = max(worst, -d)
        if t >= plan.duration:
            return worst
        ahead = step if max_speed is None else max(step, d / max_speed)
        t = min(plan.duration, t + ahead)


def _inside(fences: Any, p: np.ndarray) -> np.ndarray:
    """``p`` held inside the fences' box (the goal check keeps goals off anchors and out of
    keep-out boxes)."""
    return np.clip(p, fences.low, fences.high)


def plan_to_subject(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                    estimate: SubjectEstimate, now: float, limits: TrajectoryLimits,
                    fences: Any = None) -> Any:
    """The reference from the current state onto the subject's moving state (module docstring).

    :param now: the time of the current reference state, in the goals' clock [s].
    :param fences: the planner's fences (:class:`~ccpr_ros.core.motion.fences.Fences`); with
        them no plan crosses a fence if any plan can avoid it (module docstring).
    :returns: a plan segment (``duration``, ``end``, ``sample``); for a subject at rest, the
        ordinary plan to it.
    :raises TrajectoryError: when ruckig finds no correction (see :func:`_plan`).
    """
    plan = _plan_to_subject(position, velocity, acceleration, estimate, now, limits)
    if fences is None:
        return plan
    best, worst = plan, beyond_fences(plan, fences, max_speed=limits.max_speed)
    if worst == 0.0:
        return plan
    for fallback in (lambda: _plan(position, velocity, acceleration,
                                   _inside(fences, estimate.position), limits),
                     lambda: _plan(position, velocity, acceleration, None, limits)):
        try:
            candidate = fallback()
        except (_Deferred, TrajectoryError):  # no such plan now: the next candidate
            continue
        beyond = beyond_fences(candidate, fences, max_speed=limits.max_speed)
        if beyond < worst:
            best, worst = candidate, beyond
        if beyond == 0.0:
            break
    return best


def _plan_to_subject(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                     estimate: SubjectEstimate, now: float, limits: TrajectoryLimits) -> Any:
    if not estimate.moving:
        return _plan(position, velocity, acceleration, estimate.position, limits)
    v_max, a_max = limits.max_speed, limits.max_acceleration
    p_s, v_s = estimate.at(now)
    speed = _norm(v_s)
    if speed > _SUBJECT_SPEED_SHARE * v_max:
        v_s = v_s * (_SUBJECT_SPEED_SHARE * v_max / speed)
        speed = _SUBJECT_SPEED_SHARE * v_max
    a_s = estimate.acceleration if limits.max_jerk == 0.0 else np.zeros(_DOF)
    a_norm = _norm(a_s)
    if a_norm > _SUBJECT_ACCEL_SHARE * a_max:
        a_s = a_s * (_SUBJECT_ACCEL_SHARE * a_max / a_norm)
        a_norm = _SUBJECT_ACCEL_SHARE * a_max
    accelerate = 0.0
    if a_norm > 0.0:
        accelerate = _ACCEL_PERIODS * estimate.period
        along = float(v_s @ a_s)
        if along < 0.0:  # braking: until the speed stops falling, not beyond
            accelerate = min(accelerate, -along / (a_norm * a_norm))
        else:  # speeding up: not beyond the subject's share of v_max
            room = (_SUBJECT_SPEED_SHARE * v_max) ** 2 - speed * speed
            reach = along / a_norm
            accelerate = min(accelerate, (-reach + (reach * reach + room) ** 0.5) / a_norm)
    a_sub = max(a_norm, _STOP_SHARE * a_max)
    share = dataclasses.replace(limits, max_acceleration=a_sub,
                                max_jerk=_SUBJECT_ACCEL_SHARE * limits.max_jerk)
    subject = subject_path(p_s, v_s, a_s, accelerate, coast_time(estimate), share)
    # the subject's fastest on its predicted path: at the end of its acceleration (a turn or a
    # speed-up raises |v|), else now; the correction gets what that leaves of v_max
    peak = max(speed, _norm(v_s + a_s * accelerate))
    relative = dataclasses.replace(limits, max_speed=v_max - peak, max_acceleration=a_max - a_sub,
                                   max_jerk=(1.0 - _SUBJECT_ACCEL_SHARE) * limits.max_jerk)
    _, _, a_path = subject.sample(0.0)
    correction = _plan(position - p_s, velocity - v_s, acceleration - a_path, np.zeros(_DOF),
                       relative)
    return _Tracking(subject, correction)


__all__ = ['beyond_fences', 'plan_to_subject', 'SubjectEstimate', 'SubjectFilter', 'subject_path',
           'TrackingSettings', 'TrajectoryError', 'coast_time']
