# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Compiled (numba) per-step kernels of teleoperation: fences, rope margins, the brake, the shield.

The formulas are documented where they are used (:mod:`.fences`, :mod:`.tension`,
:mod:`.teleop`); here they run on plain floats, because a 500 Hz reference step in numpy costs
milliseconds (dozens of tiny-array calls) and these cost microseconds. Every function takes one
carrier; the ``*_batch`` ones loop over many with ``prange``.

Packed inputs: ``fence`` = ``[low(3), high(3), radius]``, ``anchors`` (4, 3), ``boxes``
(K, 2, 3) (the planner's fences); ``guard`` (:class:`~.tension.HoldGuard`). The rope statics
are the kernels of :mod:`ccpr_ros.core.model.statics`.
"""

from __future__ import annotations

import math

from numba import njit, prange
import numpy as np

from ccpr_ros.core.model.statics import (centred, disturbance_margin_one, rope_units,
                                         tension_interval)

_OPTS = dict(cache=True, error_model='numpy')
_TINY = 1e-12
_SURFACE = 1e-9
_PASSES = 3


@njit(**_OPTS)
def fence_distances(p, fence, anchors, boxes, d, n):
    """Distances (F,) and unit normals toward the fences (F, 3) of one position (fences.py)."""
    k = 0
    for axis in range(3):
        d[k] = p[axis] - fence[axis]
        n[k, :] = 0.0
        n[k, axis] = -1.0
        d[k + 1] = fence[3 + axis] - p[axis]
        n[k + 1, :] = 0.0
        n[k + 1, axis] = 1.0
        k += 2
    for i in range(anchors.shape[0]):
        length = 0.0
        for j in range(3):
            n[k, j] = anchors[i, j] - p[j]
            length += n[k, j] * n[k, j]
        length = math.sqrt(length)
        d[k] = length - fence[6]
        for j in range(3):
            n[k, j] /= max(length, _TINY)
        k += 1
    for b in range(boxes.shape[0]):
        length = 0.0
        best, face, inside = math.inf, 0, True
        for j in range(3):
            lo, hi = boxes[b, 0, j], boxes[b, 1, j]
            q = min(max(p[j], lo), hi)
            n[k, j] = q - p[j]
            length += n[k, j] * n[k, j]
            for g, sign in ((p[j] - lo, 1.0), (hi - p[j], -1.0)):
                if abs(g) < best:
                    best, face = abs(g), j if sign > 0 else 3 + j
                if g < 0.0:
                    inside = False
        length = math.sqrt(length)
        if length > _SURFACE:
            d[k] = length
            for j in range(3):
                n[k, j] /= length
        else:
            d[k] = -best if inside and length == 0.0 else 0.0
            n[k, :] = 0.0
            n[k, face % 3] = 1.0 if face < 3 else -1.0
        k += 1


@njit(**_OPTS)
def braking_speed(d, deceleration, jerk, dt):
    """Highest approach speed that stops within ``d`` (fences.Fences.braking_speed)."""
    d = max(d, 0.0)
    if jerk > 0.0 or dt == 0.0:
        c = deceleration * deceleration / (2.0 * jerk) if jerk > 0.0 else 0.0
        speed = math.sqrt(c * c + 2.0 * deceleration * d) - c
        return min(speed, d / dt) if dt > 0.0 else speed
    h = deceleration * dt * dt
    m = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * d / h) - 1.0))
    r = min(max(d / (h * (m + 1.0)) - 0.5 * m, 0.0), 1.0)
    return (m + r) * deceleration * dt


@njit(**_OPTS)
def fence_limit(p, v, deceleration, dt, jerk, fence, anchors, boxes, out):
    """``out`` = ``v`` with its speed toward every fence at most the braking speed."""
    count = 6 + anchors.shape[0] + boxes.shape[0]
    d = np.empty(count)
    n = np.empty((count, 3))
    fence_distances(p, fence, anchors, boxes, d, n)
    allowed = np.empty(count)
    for k in range(count):
        allowed[k] = braking_speed(d[k], deceleration, jerk, dt)
    out[:] = v
    for _ in range(_PASSES):
        for k in range(count):
            toward = out[0] * n[k, 0] + out[1] * n[k, 1] + out[2] * n[k, 2]
            if toward > allowed[k]:
                excess = toward - allowed[k]
                for j in range(3):
                    out[j] -= excess * n[k, j]
    ratio = 1.0
    for k in range(count):
        toward = out[0] * n[k, 0] + out[1] * n[k, 1] + out[2] * n[k, 2]
        if toward > allowed[k]:
            ratio = min(ratio, max(allowed[k], 0.0) / toward)
    for j in range(3):
        out[j] *= ratio


@njit(**_OPTS)
def holds(p, a, anchors, guard):
    """The tension margins of TensionCheck at one pose and acceleration (tension.HoldGuard).

    ``guard`` = ``[mass, gravity, t_min, t_max, disturbance, wind_x, wind_y, wind_z, ...,
    floor]`` (``floor``: ``t_min`` plus the planning margin, at index 13).
    """
    m, g, hi, dist, floor = guard[0], guard[1], guard[3], guard[4], guard[13]
    t0 = np.empty(4)
    n = np.empty(4)
    windless = guard[5] == 0.0 and guard[6] == 0.0 and guard[7] == 0.0
    for sign in (1.0, -1.0):
        if sign < 0.0 and windless:
            break  # the same force twice
        fx = m * a[0] + sign * guard[5]
        fy = m * a[1] + sign * guard[6]
        fz = m * a[2] + sign * guard[7] + m * g
        lo, up, _, _ = tension_interval(p[0], p[1], p[2], fx, fy, fz, anchors, floor, hi, t0, n)
        if not lo <= up:
            return False
        if disturbance_margin_one(p[0], p[1], p[2], fx, fy, fz, anchors, 0.0, hi) < dist:
            return False
    return True


_HOLD_SCAN = 0.005  # [m] steps of the look-ahead for where the ropes stop holding the carrier
_HOLD_RESOLUTION = 1e-6  # [m] that edge found to this (coarser: its steps jerk the braking)


@njit(**_OPTS)
def hold_distance(p, u, reach, anchors, guard, zero):
    """How far from ``p`` along the unit vector ``u`` the ropes still hold the carrier with the
    acceleration ``zero`` (at rest: zeros) (:func:`holds`) [m]: the first edge of that region
    within ``reach`` (scanned every :data:`_HOLD_SCAN`, then bisected), or ``reach`` if none."""
    q = np.empty(3)
    below = 0.0
    s = 0.0
    while below < reach:
        s = min(below + _HOLD_SCAN, reach)
        for j in range(3):
            q[j] = p[j] + s * u[j]
        if not holds(q, zero, anchors, guard):
            break
        below = s
    else:
        return reach
    above = s
    while above - below > _HOLD_RESOLUTION:
        mid = 0.5 * (below + above)
        for j in range(3):
            q[j] = p[j] + mid * u[j]
        if holds(q, zero, anchors, guard):
            below = mid
        else:
            above = mid
    return below


@njit(**_OPTS)
def rope_speed_ratio(p, v, anchors, guard):
    """The factor (<= 1) that keeps every rope speed within what its motor drives.

    ``guard[8:]`` = ``[voltage budget, inertial volts, load volts per N, extra N, volts per
    m/s of rope speed]`` (tension.HoldGuard).
    """
    rest = np.empty(4)
    centred(p[0], p[1], p[2], 0.0, 0.0, guard[0] * guard[1], anchors, guard[2], guard[3], rest)
    w = np.empty((3, 4))
    rope_units(p[0], p[1], p[2], anchors, w)
    ratio = 1.0
    for i in range(4):
        room = guard[8] - guard[9] - guard[10] * (rest[i] + guard[11])
        limit = max(room, 0.0) / guard[12]
        speed = abs(w[0, i] * v[0] + w[1, i] * v[1] + w[2, i] * v[2])
        if speed > limit:
            ratio = min(ratio, limit / speed)
    return ratio


@njit(**_OPTS)
def _clip(x, limit):
    size = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    if size > limit:
        for j in range(3):
            x[j] *= limit / size


@njit(**_OPTS)
def _norm(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


@njit(**_OPTS)
def _toward(p, v, a, target, dt, limits, share, fence, anchors, boxes, out):
    """Step 3 of teleop.py: ``out`` = the next velocity toward ``target`` within the limits
    (the nominal step; :func:`_shielded` decides whether it is taken)."""
    a_max, j_max = limits[1], limits[2]
    if j_max == 0.0:
        budget = a_max * dt
        first = np.empty(3)
        fence_limit(p, v, share * a_max, dt, 0.0, fence, anchors, boxes, first)
        for j in range(3):
            first[j] -= v[j]
        _clip(first, budget)
        rest = budget - _norm(first)
        step = target - v - first
        _clip(step, max(rest, 0.0))
        for j in range(3):
            out[j] = v[j] + first[j] + step[j]
        return
    jerk_step = j_max * dt
    error = target - v
    size = _norm(error)
    arrive = error / dt  # the acceleration that reaches the target in this step
    if _norm(arrive) <= jerk_step and _norm(arrive - a) <= jerk_step:
        out[:] = target  # within one jerk step of it, and of zero acceleration after: arrive
        return
    want = np.zeros(3)
    if size > 0.0:
        # the acceleration that, lowered by j dt a step, adds exactly the error on the way
        # to zero: sum a dt = a^2 / (2 j) + a dt / 2 = |e| (the continuous sqrt(2 j |e|)
        # overshoots by a dt / 2, 1.7 mm/s at 1.7 m/s^2 and 500 Hz)
        half = 0.5 * jerk_step
        reach = math.sqrt(half * half + 2.0 * j_max * size) - half
        want = error * (min(a_max, reach) / size)
    change = want - a
    _clip(change, jerk_step)
    a_new = a + change
    _clip(a_new, a_max)
    for j in range(3):
        out[j] = v[j] + a_new[j] * dt


@njit(**_OPTS)
def brake_velocity(v, a, dt, limits, out):
    """The brake (teleop.py): ``out`` = the next velocity of a stop against ``v`` within the
    acceleration and jerk limits, exactly zero on arrival (then the acceleration goes).
    Scalar arithmetic: :func:`brake_is_safe` runs it hundreds of times a step."""
    a_max, j_max = limits[1], limits[2]
    vx, vy, vz = v[0], v[1], v[2]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if j_max == 0.0:
        if speed <= a_max * dt:
            out[0] = out[1] = out[2] = 0.0
        else:
            f = 1.0 - a_max * dt / speed
            out[0], out[1], out[2] = vx * f, vy * f, vz * f
        return
    jerk_step = j_max * dt
    # the acceleration that stops in this step: taken when it is within one jerk step of the
    # current one and of zero (which the next step then reaches)
    sx, sy, sz = -vx / dt, -vy / dt, -vz / dt
    ex, ey, ez = sx - a[0], sy - a[1], sz - a[2]
    if sx * sx + sy * sy + sz * sz <= jerk_step * jerk_step and \
            ex * ex + ey * ey + ez * ez <= jerk_step * jerk_step:
        out[0] = out[1] = out[2] = 0.0
        return
    wx = wy = wz = 0.0
    if speed > 0.0:
        half = 0.5 * jerk_step
        reach = math.sqrt(half * half + 2.0 * j_max * speed) - half
        f = -min(a_max, reach) / speed
        wx, wy, wz = vx * f, vy * f, vz * f
    cx, cy, cz = wx - a[0], wy - a[1], wz - a[2]
    size = math.sqrt(cx * cx + cy * cy + cz * cz)
    if size > jerk_step:
        f = jerk_step / size
        cx, cy, cz = cx * f, cy * f, cz * f
    nx, ny, nz = a[0] + cx, a[1] + cy, a[2] + cz
    size = math.sqrt(nx * nx + ny * ny + nz * nz)
    if size > a_max:
        f = a_max / size
        nx, ny, nz = nx * f, ny * f, nz * f
    out[0], out[1], out[2] = vx + nx * dt, vy + ny * dt, vz + nz * dt


_SPEED_ROUNDING = 1e-12  # relative: a speed clipped to v_max lands on it to the last bits


@njit(**_OPTS)
def _clear(p, fence, anchors, boxes, floor, d, n):
    """How far ``p`` is from the nearest fence [m], each fence counted from its ``floor``
    (negative: deeper than that)."""
    fence_distances(p, fence, anchors, boxes, d, n)
    least = math.inf
    for k in range(d.shape[0]):
        least = min(least, d[k] - floor[k])
    return least


@njit(**_OPTS)
def brake_is_safe(p, v, a, dt, limits, fence, anchors, boxes, floor, guard, most_steps):
    """Whether the state ``(p, v, a)`` and the brake from it (:func:`brake_velocity`, to rest
    within ``most_steps``) keep the speed limit and the fences, and, with a guard, whether the
    ropes hold the carrier at the state, at every step of the brake (with its acceleration)
    and where it comes to rest: every step, so that the brake's own step, taken unchecked when
    nothing better passes, is safe by the same simulation (checked at sparser samples, a
    brake's acceleration peak can fall between two of them: doc/motion.md, "The stick").

    :param floor: (F,) the least distance each fence may come to [m]: 0 (never beyond it), or,
        for a reference that is already beyond one (teleop started at a carrier that lags its
        reference), how far beyond it it is: it may leave or slide along, never go deeper.
    """
    v_max = limits[0] * (1.0 + _SPEED_ROUNDING)
    count = 6 + anchors.shape[0] + boxes.shape[0]
    d = np.empty(count)
    n = np.empty((count, 3))
    guarded = guard.shape[0] > 0
    zero = np.zeros(3)
    if _norm(v) > v_max:
        return False
    room = _clear(p, fence, anchors, boxes, floor, d, n)
    if room < 0.0:
        return False
    if guarded and not holds(p, a, anchors, guard):
        return False
    q, w, b = p.copy(), v.copy(), a.copy()
    w_new = np.empty(3)
    travelled = 0.0
    for k in range(1, most_steps + 1):
        if w[0] == 0.0 and w[1] == 0.0 and w[2] == 0.0 and \
                b[0] == 0.0 and b[1] == 0.0 and b[2] == 0.0:
            return not guarded or holds(q, zero, anchors, guard)  # at rest
        brake_velocity(w, b, dt, limits, w_new)
        for j in range(3):
            b[j] = (w_new[j] - w[j]) / dt
            w[j] = w_new[j]
            q[j] += w[j] * dt
        speed = _norm(w)
        if speed > v_max:
            return False
        # the distance to a fence changes no faster than the position: check it only once
        # the brake has gone as far as the room it started with
        travelled += speed * dt
        if travelled >= room:
            if _clear(q, fence, anchors, boxes, floor, d, n) < 0.0:
                return False
        if guarded and not holds(q, b, anchors, guard):
            return False
    return False  # not at rest in time


_GENTLER = 4  # nominal steps tried: all of its velocity change, 1/2, 1/4, 1/8 (beyond the brake)


@njit(**_OPTS)
def _shielded(p, v, a, nominal, dt, limits, fence, anchors, boxes, guard, out):
    """Steps 4-5 of teleop.py: the nominal next velocity, or the nearest one toward it from
    the brake's after which braking is safe (:func:`brake_is_safe`), else the brake's.
    ``out`` = [p, v, a] (3, 3)."""
    a_max, j_max = limits[1], limits[2]
    brake = np.empty(3)
    brake_velocity(v, a, dt, limits, brake)
    chosen = brake.copy()
    if not (nominal[0] == brake[0] and nominal[1] == brake[1] and nominal[2] == brake[2]):
        count = 6 + anchors.shape[0] + boxes.shape[0]
        floor = np.empty(count)
        fence_distances(p, fence, anchors, boxes, floor, np.empty((count, 3)))
        for k in range(count):
            floor[k] = min(floor[k], 0.0)
        slowest = limits[0] / a_max + (2.0 * a_max / j_max if j_max > 0.0 else 0.0)
        most_steps = int(1.5 * slowest / dt) + 20
        candidate = np.empty(3)
        a_c = np.empty(3)
        p_c = np.empty(3)
        fraction = 1.0
        for _ in range(_GENTLER):
            for j in range(3):
                candidate[j] = brake[j] + fraction * (nominal[j] - brake[j])
                a_c[j] = (candidate[j] - v[j]) / dt
                p_c[j] = p[j] + candidate[j] * dt
            if brake_is_safe(p_c, candidate, a_c, dt, limits, fence, anchors, boxes, floor,
                             guard, most_steps):
                chosen[:] = candidate
                break
            fraction *= 0.5
    for j in range(3):
        out[1, j] = chosen[j]
        out[2, j] = (chosen[j] - v[j]) / dt
        out[0, j] = p[j] + chosen[j] * dt


@njit(**_OPTS)
def teleop_step(p, v, a, command, dt, limits, share, fence, anchors, boxes, guard, out):
    """One teleop step (teleop.teleop_step) for one carrier; ``limits`` = [v, a, j];
    ``guard`` empty = no guard. ``out`` (3, 3) = new [p, v, a]."""
    target = command.copy()
    _clip(target, limits[0])
    limited = np.empty(3)
    fence_limit(p, target, share * limits[1], dt, share * limits[2], fence, anchors, boxes,
                limited)
    if guard.shape[0] > 0:
        limited *= rope_speed_ratio(p, limited, anchors, guard)
        # where the ropes stop holding the carrier is a fence too: along the velocity the
        # fences leave of the command (pushed at a fence, it slides along it), the speed from
        # which it stops before that edge (without it the shield brakes hard there, and the
        # ropes ring). Held both at rest, where the stop ends, and while braking toward it
        # at the full limit, as the shield's brake may: the accelerations that hold the
        # carrier at a pose are a convex set, so those two hold every braking in between.
        speed = _norm(limited)
        if speed > 0.0:
            decel = share * limits[1]
            reach = limits[0] * limits[0] / (2.0 * decel) + 2.0 * limits[0] * dt + _HOLD_SCAN
            u = limited / speed
            edge = min(hold_distance(p, u, reach, anchors, guard, np.zeros(3)),
                       hold_distance(p, u, reach, anchors, guard, u * -limits[1]))
            allowed = braking_speed(edge - limits[0] * dt, decel, share * limits[2], dt)
            if speed > allowed:
                limited *= allowed / speed
    nominal = np.empty(3)
    _toward(p, v, a, limited, dt, limits, share, fence, anchors, boxes, nominal)
    _shielded(p, v, a, nominal, dt, limits, fence, anchors, boxes, guard, out)


@njit(**_OPTS)
def teleop_step_batch(p, v, a, command, dt, limits, share, fence, anchors, boxes, guard):
    """:func:`teleop_step` for many carriers in place: p, v, a, command (N, 3)."""
    for k in prange(p.shape[0]):
        out = np.empty((3, 3))
        teleop_step(p[k], v[k], a[k], command[k], dt, limits, share, fence, anchors, boxes,
                    guard, out)
        p[k], v[k], a[k] = out[0], out[1], out[2]


def compile_all() -> None:
    """Compile (or load from the disk cache) every kernel here once; ``make venv`` calls it."""
    anchors = np.array([[3.0, 0.0, 0.0], [3.0, 1.2, 0.0], [0.0, 1.2, 0.0], [0.0, 0.0, 0.0]])
    fence = np.array([0.1, 0.1, -1.1, 2.9, 1.1, -0.1, 0.2])
    boxes = np.array([[[1.0, 0.4, -0.8], [1.4, 0.8, -0.5]]])
    p = np.array([[1.5, 0.6, -0.6]])
    v, a, command = np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0.1, 0.0, 0.0]])
    guard = np.array([5.0, 9.81, 5.0, 360.0, 1.0, 0.0, 0.0, 0.0, 18.0, 1.0, 0.01, 5.0, 60.0,
                      15.0])
    for packed in (guard, np.empty(0)):
        for jerk in (0.0, 10.0):
            teleop_step_batch(p.copy(), v.copy(), a.copy(), command, 0.002,
                              np.array([0.4, 1.6, jerk]), 0.55, fence, anchors, boxes, packed)
    braking_speed(0.1, 1.0, 0.0, 0.002)
