# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Carrier reference trajectories: the paper's straight-line trapezoid and online re-planning.

The paper (section III) moves the carrier on a straight line from p_start = [1.8, 0.3, -0.3] m
to p_end = [1.2, 0.9, -0.9] m with a trapezoidal speed profile of at most 0.417 m/s; it gives
neither the acceleration nor the total time (doc/model.md, "Assumptions"). Here 0.417 m/s is
read as the *path* speed, and the acceleration comes from ``trajectory.max_acceleration``; with
the shipped 1.668 m/s^2 the move accelerates for 0.25 s and lasts 1.0392/0.417 + 0.25 = 2.742 s.

:class:`TrapezoidalMove` is that move in closed form. :class:`OnlinePlanner` follows a stream of
goals (a moving object): every goal is planned from the current reference state, so position
and velocity stay continuous. From rest it uses the paper's straight trapezoid exactly; from a
moving state it asks ``ruckig`` for a time-optimal trajectory.

How path limits become ruckig's per-axis limits: ruckig bounds each axis separately (a box),
while the rig's limits bound the Euclidean norms |v| <= v_max, |a| <= a_max, |j| <= j_max. A box
with half-widths ``v_max * w_i`` and ``sum(w_i^2) = 1`` lies inside the ball, so a trajectory
inside the box keeps |v| <= v_max (the same for a and j). Norms do not depend on the frame, so
the plan is made in a frame turned to the motion: axis 1 points at the goal, axis 2 along the
part of the current velocity across that line (axis 3 along the rest of the current
acceleration when jerk is limited). Each axis first gets the share it needs to contain its
current state, so ruckig starts inside its limits and needs no braking phase; the rest of the
budget is split between the along-track and the cross-track axes, a few splits are planned and
the fastest is kept. When the velocity already points at the goal the cross-track axes have
nothing to do, axis 1 gets the whole budget and the plan is the exact straight trapezoid, with
limits reached. Otherwise the plan curves onto the goal within the limits, a little slower than
a true norm-limited optimum (the box is a subset of the ball).

At high speed the current velocity takes most of the budget and leaves the along-track axis
little room for a goal to the side. The planner then also tries slowing down along the velocity
first (to half, a quarter or zero of v_max: with unlimited jerk a straight brake at a_max, with
a jerk limit a jerk-limited speed change by ruckig) and planning the turn from there, and keeps
the fastest candidate. Slowing down only lowers the speed, so every candidate holds the limits.
With unlimited jerk, stopping and going straight is always a candidate, so a re-plan is never
slower than that. This is also how a speed limit lowered below the current speed is met.

With a jerk limit (``max_jerk > 0``; the paper's setting is 0) the boxes are sized for the
velocity that the current acceleration still adds before jerk removes it (``a^2 / 2j``). If no
candidate box can contain the state, the goal waits (:attr:`OnlinePlanner.waiting`): the
current plan, which holds the limits, goes on and the goal is tried again every few steps, at
the latest from rest. Over 1000 random re-plans with j = 1, 5 and 50 m/s^3 no goal had to wait
and the sampled path speed, acceleration and jerk never exceeded their limits.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import numpy as np
from ruckig import (ControlInterface, InputParameter, Result, Ruckig, RuckigError,
                    Synchronization, Trajectory)

from ccpr_ros.core.config import TrajectoryLimits
from ccpr_ros.core.errors import CcprError

_DOF = 3
_TINY = 1e-12  # [m, m/s, m/s^2] a state component below this counts as zero (rounding noise)
# Shares of the remaining velocity and acceleration budget given to the along-track axis when
# the plan also has to turn the carrier; the fastest of the 2 x 2 combinations wins. Over 300
# random re-plans a 10 x 10 grid was 1.4 % faster on average (9 % at worst) at 12 x the cost.
_ALONG_SHARES = (0.85, 0.5)
# Relative slack before a state counts as beyond the limits (rounding of |v| at cruise).
_OVERLOAD_TOL = 1e-9
# A waiting goal (jerk limit only) is tried again every this many update() steps.
_RETRY_STEPS = 5
# With unlimited jerk and a speed above this fraction of v_max, also try braking straight to
# these fractions of v_max before turning (see _ruckig_plan); below it only to rest.
_BRAKE_FIRST_ABOVE = 0.6
_BRAKE_TO = (0.5, 0.25, 0.0)

_AXES = np.eye(_DOF)
_LOCAL = threading.local()


def _ruckig() -> Ruckig:
    """One ruckig calculator per thread (it keeps scratch memory; building one costs ~25 us)."""
    otg = getattr(_LOCAL, 'otg', None)
    if otg is None:
        otg = _LOCAL.otg = Ruckig(_DOF)
    return otg


class TrajectoryError(CcprError, ValueError):
    """A trajectory input (point, limit, time step) is invalid, or no plan could be made."""


def _vector3(name: str, value: Any) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f'{name} must be 3 numbers [x, y, z] in m, got {value!r}') from exc
    if array.shape != (_DOF,):
        raise TrajectoryError(
            f'{name} must be 3 numbers [x, y, z] in m, got shape {array.shape}: {value!r}')
    if not np.all(np.isfinite(array)):
        raise TrajectoryError(f'{name} must be finite, got {array.tolist()}')
    return array


def _number(name: str, value: Any, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TrajectoryError(f'{name} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise TrajectoryError(f'{name} must be finite, got {value}')
    if positive and value <= 0.0:
        raise TrajectoryError(f'{name} must be > 0, got {value}')
    if not positive and value < 0.0:
        raise TrajectoryError(f'{name} must be >= 0, got {value}')
    return value


def check_limits(limits: TrajectoryLimits) -> TrajectoryLimits:
    """Validate path limits: speed and acceleration > 0, jerk >= 0 (0 = unlimited).

    :raises TrajectoryError: naming the bad field and its value.
    """
    if not isinstance(limits, TrajectoryLimits):
        raise TrajectoryError(f'limits must be a TrajectoryLimits, got {limits!r}')
    _number('trajectory.max_speed', limits.max_speed)
    _number('trajectory.max_acceleration', limits.max_acceleration)
    _number('trajectory.max_jerk', limits.max_jerk, positive=False)
    _number('trajectory.goal_tolerance', limits.goal_tolerance)
    return limits


class TrapezoidalMove:
    """Straight line from ``start`` to ``end`` with a trapezoidal path-speed profile.

    The path coordinate s (distance from ``start``) accelerates at ``max_acceleration`` up to
    ``max_speed``, cruises, and brakes symmetrically (paper section III). If the line is shorter
    than ``max_speed**2 / max_acceleration`` the cruise vanishes and the profile is a triangle
    peaking at ``sqrt(length * max_acceleration)``. Durations:

    - trapezoid: ``T = L / v_max + v_max / a_max``, accelerating for ``t_a = v_max / a_max``;
    - triangle: ``T = 2 sqrt(L / a_max)``, ``t_a = T / 2``;
    - zero length: ``T = 0``.

    :param start: start point (3,) [m].
    :param end: end point (3,) [m].
    :param max_speed: path speed limit v_max [m/s], > 0.
    :param max_acceleration: path acceleration limit a_max [m/s^2], > 0.
    :raises TrajectoryError: for a non-finite point, a wrong shape or a limit <= 0.
    """

    def __init__(self, start: Any, end: Any, max_speed: float, max_acceleration: float):
        self._start = _vector3('start', start)
        self._end = _vector3('end', end)
        self._v_max = _number('max_speed', max_speed)
        self._a_max = _number('max_acceleration', max_acceleration)
        delta = self._end - self._start
        self._length = float(np.linalg.norm(delta))
        self._direction = delta / self._length if self._length > 0.0 else np.zeros(_DOF)
        if self._length >= self._v_max ** 2 / self._a_max:
            self._t_a = self._v_max / self._a_max
            self._peak = self._v_max
            self._duration = self._length / self._v_max + self._t_a
        else:
            self._t_a = math.sqrt(self._length / self._a_max)
            self._peak = self._a_max * self._t_a
            self._duration = 2.0 * self._t_a

    @property
    def start(self) -> np.ndarray:
        """Start point (3,) [m]."""
        return self._start.copy()

    @property
    def end(self) -> np.ndarray:
        """End point (3,) [m]."""
        return self._end.copy()

    @property
    def max_speed(self) -> float:
        """Path speed limit [m/s]."""
        return self._v_max

    @property
    def max_acceleration(self) -> float:
        """Path acceleration limit [m/s^2]."""
        return self._a_max

    @property
    def length(self) -> float:
        """Length of the line [m]."""
        return self._length

    @property
    def direction(self) -> np.ndarray:
        """Unit vector from start to end (3,); zeros for a zero-length move."""
        return self._direction.copy()

    @property
    def duration(self) -> float:
        """Total time T [s]."""
        return self._duration

    @property
    def accel_time(self) -> float:
        """Time t_a spent accelerating (and, symmetrically, braking) [s]."""
        return self._t_a

    @property
    def cruise_time(self) -> float:
        """Time at constant peak speed [s]; 0 for a triangular profile."""
        return self._duration - 2.0 * self._t_a

    @property
    def peak_speed(self) -> float:
        """Highest path speed reached [m/s]: v_max, or sqrt(L a_max) when triangular."""
        return self._peak

    def path(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path coordinate s(t) [m], its rate [m/s] and its acceleration [m/s^2], shape of t.

        Piecewise: ``a t^2 / 2`` while accelerating, ``a t_a^2 / 2 + v_p (t - t_a)`` while
        cruising, ``L - a (T - t)^2 / 2`` while braking; 0 before 0, L after T. The
        acceleration is taken from the phase that starts at a switching instant.
        """
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise TrajectoryError(f'sample times must be finite, got {t.tolist()}')
        a, t_a, T, v_p, L = self._a_max, self._t_a, self._duration, self._peak, self._length
        accel = (t >= 0.0) & (t < t_a)
        brake = (t >= T - t_a) & (t < T) & ~accel
        cruise = (t >= t_a) & (t < T - t_a)
        after = t >= T
        tb = T - t
        s = np.select([accel, cruise, brake, after],
                      [0.5 * a * t * t, 0.5 * a * t_a * t_a + v_p * (t - t_a),
                       L - 0.5 * a * tb * tb, np.full_like(t, L)], 0.0)
        ds = np.select([accel, cruise, brake], [a * t, np.full_like(t, v_p), a * tb], 0.0)
        dds = np.select([accel, brake], [np.full_like(t, a), np.full_like(t, -a)], 0.0)
        return s, ds, dds

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at time(s) t [s], each of shape ``t.shape + (3,)``.

        Before 0 the start is held and after the duration the end is held, both at rest.
        Every position lies on the segment: ``p = start + s(t) * direction``.
        """
        if np.ndim(t) == 0:
            return self._sample_scalar(float(t))
        s, ds, dds = self.path(t)
        d = self._direction
        p = self._start + s[..., None] * d
        p = np.where((np.asarray(t, dtype=float) >= self._duration)[..., None], self._end, p)
        return p, ds[..., None] * d, dds[..., None] * d

    def _sample_scalar(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Same formulas as path() without array machinery: ~10x faster per control step.
        if not math.isfinite(t):
            raise TrajectoryError(f'sample times must be finite, got {t}')
        a, t_a, T, v_p, L = self._a_max, self._t_a, self._duration, self._peak, self._length
        d = self._direction
        if t >= T:
            return self._end.copy(), np.zeros(_DOF), np.zeros(_DOF)
        if t < 0.0:
            return self._start.copy(), np.zeros(_DOF), np.zeros(_DOF)
        if t < t_a:
            s, ds, dds = 0.5 * a * t * t, a * t, a
        elif t < T - t_a:
            s, ds, dds = 0.5 * a * t_a * t_a + v_p * (t - t_a), v_p, 0.0
        else:
            tb = T - t
            s, ds, dds = L - 0.5 * a * tb * tb, a * tb, -a
        return self._start + s * d, ds * d, dds * d


@dataclasses.dataclass(frozen=True)
class ReferenceState:
    """Carrier reference at one instant, in ``world``.

    ``done`` is true while the planner holds still: the last goal is reached (or a stop is
    complete) and velocity and acceleration are zero.
    """

    position: np.ndarray  # (3,) [m]
    velocity: np.ndarray  # (3,) [m/s]
    acceleration: np.ndarray  # (3,) [m/s^2]
    done: bool


class _Hold:
    """Stand still at a point."""

    duration = 0.0

    def __init__(self, position: np.ndarray):
        self.end = position.copy()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.end.copy(), np.zeros(_DOF), np.zeros(_DOF)


class _Line:
    """The paper's straight trapezoid, used whenever a plan starts at rest and jerk is free."""

    def __init__(self, move: TrapezoidalMove):
        self.move = move
        self.duration = move.duration
        self.end = move.end

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.move.sample(t)


class _Turned:
    """A ruckig trajectory computed in a turned frame: ``world = origin + basis.T @ local``."""

    def __init__(self, trajectory: Trajectory, basis: np.ndarray, origin: np.ndarray,
                 target: np.ndarray | None):
        self.trajectory = trajectory
        self.basis = basis
        self.origin = origin
        self.duration = float(trajectory.duration)
        x, v, a = (np.asarray(q) for q in trajectory.at_time(self.duration))
        # A plan to a target ends on it exactly, at rest; a speed change ends where ruckig says.
        if target is not None:
            self.end, self._final = target.copy(), (np.zeros(_DOF), np.zeros(_DOF))
        else:
            self.end, self._final = origin + basis.T @ x, (basis.T @ v, basis.T @ a)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = self.basis.T
        if t >= self.duration:
            return self.end.copy(), self._final[0].copy(), self._final[1].copy()
        x, v, a = self.trajectory.at_time(max(float(t), 0.0))
        return self.origin + b @ np.asarray(x), b @ np.asarray(v), b @ np.asarray(a)


def _norm(vector: np.ndarray) -> float:
    # math on three floats: np.linalg.norm costs ~5 us a call, which adds up over 27 plans.
    x, y, z = vector
    return math.sqrt(x * x + y * y + z * z)


def _turned_basis(first: np.ndarray, others: list[np.ndarray]) -> np.ndarray:
    """Orthonormal rows: ``first`` normalised, then Gram-Schmidt of ``others``, then fill-up."""
    rows: list[tuple[float, float, float]] = []
    for vector in [first, *others, *_AXES]:
        x, y, z = (float(c) for c in vector)
        size = math.sqrt(x * x + y * y + z * z)
        for _ in range(2):  # twice: one classical pass loses orthogonality on near-parallels
            for a, b, c in rows:
                dot = x * a + y * b + z * c
                x, y, z = x - dot * a, y - dot * b, z - dot * c
        norm = math.sqrt(x * x + y * y + z * z)
        if norm > 1e-6 * max(size, _TINY):
            rows.append((x / norm, y / norm, z / norm))
            if len(rows) == _DOF:
                break
    return np.array(rows)


def _shares(base: np.ndarray, along: float, cross_active: np.ndarray) -> np.ndarray:
    """Half-widths (as fractions of the norm limit) of a box inside the unit ball.

    Every axis first gets ``base`` (what its current state needs); what remains of
    ``sum(w^2) = 1`` goes to axis 0 with the fraction ``along`` and to the active cross axes
    with the rest, evenly. A ``base`` beyond the ball is returned as it is (callers check).
    """
    # Plain floats: three axes, called ~30 times per plan, numpy overhead would dominate.
    squares = [float(x) * float(x) for x in base]
    rest = 1.0 - sum(squares)
    if rest <= 0.0:
        return np.sqrt(squares)
    active = [bool(x) for x in cross_active]
    n_cross = sum(active)
    if n_cross == 0:
        along = 1.0
    squares[0] += along * rest
    for i in range(1, _DOF):
        if active[i]:
            squares[i] += (1.0 - along) * rest / n_cross
    return np.sqrt(squares)


def _beyond_ball(w: np.ndarray) -> bool:
    return float(w @ w) > 1.0 + _OVERLOAD_TOL


def _jerk_limited_speed(v: np.ndarray, a: np.ndarray, jerk: np.ndarray) -> np.ndarray:
    """Largest |v| per axis while jerk ``j`` takes the current acceleration to zero.

    The velocity moves on by ``a^2 / (2 j)`` in the direction of ``a`` before the acceleration
    is gone: beyond |v| when ``a`` pushes |v| up, and past zero to the other side otherwise.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        carry = np.where(jerk > 0.0, a * a / (2.0 * jerk), 0.0)
    speed = np.abs(v)
    return np.where(v * a >= 0.0, speed + carry, np.maximum(speed, carry - speed))


_OVERLOADED = 'the current state needs more than the path limits allow'


def _box_plan(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
              target: np.ndarray | None, limits: TrajectoryLimits, final_speed: float = 0.0,
              over_limits: bool = False) -> _Turned | str:
    """Time-optimal plan to ``target`` at rest, or (``target=None``) to ``final_speed``.

    Made in a frame turned to the motion, with per-axis limits from :func:`_shares` so that the
    norms of velocity, acceleration and jerk stay within the path limits (module docstring).
    Without a target the plan changes speed along the current velocity (ruckig's velocity
    interface). A box that cannot contain the current state (its needs lie beyond the ball)
    is skipped, unless ``over_limits``: then the box grows to contain the state, so ruckig
    needs no braking phase and the path speed exceeds v_max only by what the state carries.

    :returns: the plan, or why there is none (:data:`_OVERLOADED` or ruckig's complaint).
    """
    v_max, a_max = limits.max_speed, limits.max_acceleration
    jerk_free = limits.max_jerk == 0.0
    if target is not None and _norm(target - position) > _TINY:
        first = target - position
    elif _norm(velocity) > _TINY:
        first = velocity
    else:
        first = acceleration if _norm(acceleration) > _TINY else _AXES[0]
    basis = _turned_basis(first, [velocity] if jerk_free else [velocity, acceleration])
    origin = target if target is not None else position
    x = basis @ (position - origin)
    v = basis @ velocity
    # With unlimited jerk the acceleration may jump, and ruckig ignores the current one.
    a = np.zeros(_DOF) if jerk_free else basis @ acceleration
    x[1:] = 0.0  # by construction; this removes rounding noise (below 1e-15 m)
    v[np.abs(v) < _TINY] = 0.0
    a[np.abs(a) < _TINY] = 0.0
    cross_active = np.array([False, *((v[1:] != 0.0) | (a[1:] != 0.0))])
    along_shares = _ALONG_SHARES if cross_active.any() else (1.0,)

    inp = InputParameter(_DOF)
    inp.current_position = x.tolist()
    inp.current_velocity = v.tolist()
    inp.current_acceleration = a.tolist()
    inp.target_position = [0.0] * _DOF
    inp.target_velocity = [final_speed if target is None else 0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0] * _DOF
    inp.synchronization = Synchronization.Time
    # Axes with nothing to do get no budget; ruckig refuses zero limits on the velocity
    # interface, so they are switched off instead (they keep their zero state).
    inp.enabled = [True, *cross_active[1:].tolist()]
    if target is None:
        inp.control_interface = ControlInterface.Velocity
    otg = _ruckig()
    best: Trajectory | None = None
    scratch = Trajectory(_DOF)
    failure = ''

    def fit(box: np.ndarray, need: np.ndarray) -> np.ndarray | None:
        if not _beyond_ball(need):
            return box
        return np.maximum(box, need) if over_limits else None

    for acc_share in along_shares:
        a_need = np.abs(a) / a_max
        c = fit(_shares(a_need, acc_share, cross_active), a_need)
        if c is None:
            failure = _OVERLOADED
            continue
        jerk = np.full(_DOF, math.inf) if jerk_free else limits.max_jerk * c
        v_need = (np.abs(v) if jerk_free else _jerk_limited_speed(v, a, jerk)) / v_max
        for vel_share in along_shares:
            w = fit(_shares(v_need, vel_share, cross_active), v_need)
            if w is None:
                failure = _OVERLOADED
                continue
            inp.max_velocity = (v_max * w).tolist()
            inp.max_acceleration = (a_max * c).tolist()
            inp.max_jerk = jerk.tolist()
            try:
                result = otg.calculate(inp, scratch)
            except (RuckigError, ValueError) as exc:  # ValueError: a code Result lacks
                failure = str(exc)
                continue
            if result not in (Result.Working, Result.Finished):
                failure = str(result)
                continue
            if best is None or scratch.duration < best.duration:
                best, scratch = scratch, Trajectory(_DOF)
    if best is None:
        return failure or 'no candidate'
    return _Turned(best, basis, origin, target)


class _Brake:
    """Straight deceleration at ``a_max`` against the velocity, from ``speed`` to ``final``."""

    def __init__(self, position: np.ndarray, velocity: np.ndarray, a_max: float, final: float):
        self.speed = _norm(velocity)
        self.unit = velocity / self.speed
        self.start = position.copy()
        self.a_max = a_max
        self.duration = (self.speed - final) / a_max
        self.end, self.end_velocity, _ = self._at(self.duration)
        self.end_acceleration = np.zeros(_DOF)

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.speed * t - 0.5 * self.a_max * t * t
        return (self.start + s * self.unit, (self.speed - self.a_max * t) * self.unit,
                -self.a_max * self.unit)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._at(min(max(float(t), 0.0), self.duration))


class _Chain:
    """One segment after another."""

    def __init__(self, first: Any, second: Any):
        self.first, self.second = first, second
        self.duration = first.duration + second.duration
        self.end = second.end

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if t < self.first.duration:
            return self.first.sample(t)
        return self.second.sample(t - self.first.duration)


class _Deferred(Exception):
    """No plan within the limits from this state yet (jerk-limited only); try again later."""


def _ruckig_plan(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                 target: np.ndarray | None, limits: TrajectoryLimits) -> Any:
    """Plan from a moving state: a turned-box ruckig plan, maybe after slowing down straight.

    At high speed the current velocity takes most of the ball, so a box that contains it leaves
    the along-track axis little room when the goal lies to the side, and the plan would crawl.
    The planner therefore also tries slowing down along the velocity first (to half, a quarter
    or zero of v_max; with unlimited jerk a straight brake at a_max, else a jerk-limited ruckig
    speed change) and planning the turn from there, and keeps the fastest candidate. Slowing
    down lowers the speed, so every candidate keeps the limits; this is also how a speed limit
    lowered below the current speed is met.

    A stop (``target=None``) is planned at once and may carry a jerk-limited state a little
    past the limits (see :func:`_box_plan`, ``over_limits``).

    :raises _Deferred: when jerk is limited and no candidate holds the limits from this state.
    :raises TrajectoryError: when ruckig fails otherwise.
    """
    v_max, a_max = limits.max_speed, limits.max_acceleration
    jerk_free = limits.max_jerk == 0.0
    if target is None:
        stop = _box_plan(position, velocity, acceleration, None, limits, over_limits=True)
        if isinstance(stop, str):
            raise TrajectoryError(f'ruckig found no stop from v={velocity.tolist()}, '
                                  f'a={acceleration.tolist()} with {limits}: {stop}')
        return stop
    speed = _norm(velocity)
    overloaded = speed > v_max * (1.0 + _OVERLOAD_TOL)
    candidates = []
    direct = _OVERLOADED
    if not (overloaded and jerk_free):
        direct = _box_plan(position, velocity, acceleration, target, limits)
        if not isinstance(direct, str):
            candidates.append(direct)
    fast = overloaded or speed > _BRAKE_FIRST_ABOVE * v_max or not candidates
    # Stopping first and going straight costs no ruckig call without a jerk limit: always tried.
    fractions = _BRAKE_TO if fast else ((0.0,) if jerk_free else ())
    for fraction in fractions:
        final = fraction * v_max
        if speed <= final:
            continue
        if jerk_free:
            first: Any = _Brake(position, velocity, a_max, final)
            end_velocity, end_acceleration = first.end_velocity, first.end_acceleration
        else:
            # Already too fast (a speed limit lowered live): slow down even if the state's
            # acceleration carries it a little further first; waiting would keep the old speed.
            first = _box_plan(position, velocity, acceleration, None, limits, final_speed=final,
                              over_limits=overloaded)
            if isinstance(first, str):
                continue
            _, end_velocity, end_acceleration = first.sample(first.duration)
        if fraction == 0.0 or not end_velocity.any():
            end_velocity = np.zeros(_DOF)
        if jerk_free and not end_velocity.any():
            rest: Any = _Line(TrapezoidalMove(first.end, target, v_max, a_max))
        else:
            rest = _box_plan(first.end, end_velocity, end_acceleration, target, limits)
        if not isinstance(rest, str):
            candidates.append(_Chain(first, rest))
    if candidates:
        return min(candidates, key=lambda plan: plan.duration)
    if direct == _OVERLOADED and not jerk_free:
        raise _Deferred(direct)
    raise TrajectoryError(
        f'ruckig found no trajectory from p={position.tolist()}, v={velocity.tolist()}, '
        f'a={acceleration.tolist()} to {target.tolist()} with {limits}: {direct}')


def _plan(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
          target: np.ndarray | None, limits: TrajectoryLimits):
    """Choose the plan: hold, the paper's straight trapezoid from rest, or ruckig."""
    at_rest = not velocity.any() and (limits.max_jerk == 0.0 or not acceleration.any())
    if target is None:
        if at_rest:
            return _Hold(position)
        return _ruckig_plan(position, velocity, acceleration, None, limits)
    if at_rest and np.array_equal(target, position):
        return _Hold(target)
    if at_rest and limits.max_jerk == 0.0:
        return _Line(TrapezoidalMove(position, target, limits.max_speed,
                                     limits.max_acceleration))
    return _ruckig_plan(position, velocity, acceleration, target, limits)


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
    :raises TrajectoryError: for a bad time step, limit or position.
    """

    def __init__(self, dt: float, limits: TrajectoryLimits, start_position: Any):
        self._dt = _number('dt', dt)
        self._limits = check_limits(limits)
        self._target: np.ndarray | None = None
        self._pending: np.ndarray | None = None
        self._since_retry = 0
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
        """Goal being followed or held (3,) [m]; ``None`` after :meth:`stop` or :meth:`reset`."""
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

    # -- commands ------------------------------------------------------------------------------

    def reset(self, position: Any) -> ReferenceState:
        """Hold still at ``position`` (3,) [m], dropping any plan and goal; returns the state."""
        p = _vector3('position', position)
        self._p, self._v, self._a = p, np.zeros(_DOF), np.zeros(_DOF)
        self._target = None
        self._pending = None
        self._stopping = False
        self._hold(p)
        return self.state

    def set_target(self, target: Any) -> float:
        """Plan from the current reference to ``target`` (3,) [m], arriving at rest.

        :returns: the planned duration [s]; for a goal that has to wait (:attr:`waiting`), an
            estimate: the time left on the current plan plus a straight move from its end.
        :raises TrajectoryError: for a non-finite target or one not of shape (3,).
        """
        goal = _vector3('target', target)
        planned = self._replan(goal)
        self._target = goal
        self._stopping = False
        if planned:
            return self._segment.duration
        return self.time_to_go + TrapezoidalMove(
            self._segment.end, goal, self._limits.max_speed, self._limits.max_acceleration
        ).duration

    def stop(self) -> float:
        """Brake within the limits to rest and hold where the reference comes to rest.

        With unlimited jerk this is a straight-line deceleration at ``max_acceleration``
        against the current velocity.

        :returns: the time to rest [s].
        """
        self._pending = None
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

    def update(self) -> ReferenceState:
        """Advance the reference by one ``dt`` and return it.

        The returned state is the plan at the new time; once the plan's duration has passed it
        is the plan's end point exactly, at rest, with ``done`` true (unless a waiting goal
        is planned from there).
        """
        self._t += self._dt
        p, v, a = self._segment.sample(self._t)
        if self._t >= self._segment.duration:
            self._hold(self._segment.end)
            p, v, a = self._segment.end.copy(), np.zeros(_DOF), np.zeros(_DOF)
        self._p, self._v, self._a = p, v, a
        if self._pending is not None:
            self._since_retry += 1
            if isinstance(self._segment, _Hold) or self._since_retry >= _RETRY_STEPS:
                self._replan(self._pending)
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


__all__: list[str] = ['OnlinePlanner', 'ReferenceState', 'TrajectoryError', 'TrapezoidalMove',
                      'check_limits']
