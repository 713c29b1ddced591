# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Plans from a moving state with ruckig in a frame turned to the motion (package docstring)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from ruckig import (ControlInterface, InputParameter, Result, RuckigError, Synchronization,
                    Trajectory)

from ccpr_ros.core.rig.config import TrajectoryLimits
from ccpr_ros.core.motion._common import (_ALONG_SHARES, _AXES, _BRAKE_FIRST_ABOVE, _BRAKE_TO,
                                          _DOF, _norm, _OVERLOAD_TOL, _ruckig, _TINY,
                                          TrajectoryError)
from ccpr_ros.core.motion.segments import _Brake, _Chain, _Hold, _Line, _Turned
from ccpr_ros.core.motion.trapezoid import TrapezoidalMove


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


def _scaled(limits: TrajectoryLimits, scale: float) -> TrajectoryLimits:
    """The limits of the same plans ``1 / scale`` times slower: ``v s``, ``a s^2``, ``j s^3``."""
    return dataclasses.replace(limits, max_speed=limits.max_speed * scale,
                               max_acceleration=limits.max_acceleration * scale ** 2,
                               max_jerk=limits.max_jerk * scale ** 3)


def _plan_scaled(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                 target: np.ndarray, limits: TrajectoryLimits, scale: float) -> Any:
    """The plan to ``target`` ``1 / scale`` times slower than :func:`_plan`'s, from a moving
    state too (:mod:`.tension`, "Time-scaling").

    A plan ``x(t)`` within ``limits`` from ``(p, v, a)`` slowed down, ``x(s t)``, is a plan
    within the scaled limits from ``(p, s v, s^2 a)``: the same path. So the current motion is
    first *absorbed at the full limits*: its velocity changed along itself to ``s v`` and its
    acceleration taken to zero (unlimited jerk: a straight brake at ``a_max``; with a jerk
    limit: ruckig's velocity interface), and only then the move flies the scaled limits, from
    that state. Planning the scaled limits from the moving state itself would brake it at
    ``a_max s^2`` (ruckig's braking phase), a braking distance ``1 / s^2`` times longer.
    """
    if scale >= 1.0:
        return _plan(position, velocity, acceleration, target, limits)
    slow = _scaled(limits, scale)
    jerk_free = limits.max_jerk == 0.0
    if not velocity.any() and (jerk_free or not acceleration.any()):
        return _plan(position, velocity, acceleration, target, slow)
    speed = _norm(velocity)
    if jerk_free:
        first: Any = _Brake(position, velocity, limits.max_acceleration,
                            scale * min(speed, limits.max_speed))
        end_velocity = first.end_velocity
        end_acceleration = np.zeros(_DOF)
    else:
        first = _box_plan(position, velocity, acceleration, None, limits,
                          final_speed=scale * min(speed, limits.max_speed),
                          over_limits=True)
        if isinstance(first, str):
            raise TrajectoryError(f'ruckig found no speed change from v={velocity.tolist()}, '
                                  f'a={acceleration.tolist()} with {limits}: {first}')
        _, end_velocity, end_acceleration = first.sample(first.duration)
        end_acceleration = np.zeros(_DOF)  # ruckig's target acceleration; rounding removed
    rest = _plan(first.end, end_velocity, end_acceleration, target, slow)
    return _Chain(first, rest)
