# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Compiled (numba) per-step kernels of teleoperation: fences, rope margins, the guard.

The formulas are documented where they are used (:mod:`.fences`, :mod:`.tension`,
:mod:`.teleop`); here they run on plain floats, because a 500 Hz reference step in numpy costs
milliseconds (dozens of tiny-array calls) and these cost microseconds. Every function takes one
carrier; the ``*_batch`` ones loop over many with ``prange``.

Packed inputs: ``fence`` = ``[low(3), high(3), radius]``, ``anchors`` (4, 3), ``boxes``
(K, 2, 3) (the planner's fences); ``guard`` (:class:`~.tension.HoldGuard`). The rope statics
are the kernels of :mod:`ccpr_ros.core.statics`.
"""

from __future__ import annotations

import math

from numba import njit, prange
import numpy as np

from ccpr_ros.core.statics import centred, disturbance_margin_one, rope_units, tension_interval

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
def hold_distance(p, u, reach, anchors, guard):
    """How far from ``p`` along the unit vector ``u`` the ropes still hold the carrier at rest
    (:func:`holds`) [m]: the first edge of that region within ``reach`` (scanned every
    :data:`_HOLD_SCAN`, then bisected), or ``reach`` if none."""
    zero = np.zeros(3)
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
def _follow(p, v, a, target, dt, limits, share, fence, anchors, boxes, out):
    """Steps 3-5 of teleop.py: toward ``target`` within the limits; out = [p, v, a] (3, 3)."""
    a_max, j_max = limits[1], limits[2]
    v_new = np.empty(3)
    if j_max == 0.0:
        budget = a_max * dt
        first = np.empty(3)
        fence_limit(p, v, share * a_max, dt, 0.0, fence, anchors, boxes, first)
        for j in range(3):
            first[j] -= v[j]
        _clip(first, budget)
        rest = budget - math.sqrt((first * first).sum())
        step = target - v - first
        _clip(step, max(rest, 0.0))
        for j in range(3):
            v_new[j] = v[j] + first[j] + step[j]
    else:
        error = target - v
        size = math.sqrt((error * error).sum())
        want = np.zeros(3)
        if size > 0.0:
            # the acceleration that, lowered by j dt a step, adds exactly the error on the way
            # to zero: sum a dt = a^2 / (2 j) + a dt / 2 = |e| (the continuous sqrt(2 j |e|)
            # overshoots by a dt / 2, 1.7 mm/s at 1.7 m/s^2 and 500 Hz)
            half = 0.5 * j_max * dt
            reach = math.sqrt(half * half + 2.0 * j_max * size) - half
            want = error * (min(a_max, reach) / size)
        change = want - a
        _clip(change, j_max * dt)
        a_new = a + change
        _clip(a_new, a_max)
        a_size = math.sqrt((a * a).sum())
        if size <= j_max * dt * dt and a_size <= j_max * dt:
            v_new[:] = target  # within one jerk step of the target: arrive (no chatter)
        else:
            for j in range(3):
                v_new[j] = v[j] + a_new[j] * dt
    limited = np.empty(3)
    fence_limit(p, v_new, a_max, dt, j_max, fence, anchors, boxes, limited)
    for j in range(3):
        out[0, j] = p[j] + limited[j] * dt
        out[1, j] = limited[j]
        out[2, j] = (limited[j] - v[j]) / dt


@njit(**_OPTS)
def teleop_step(p, v, a, command, dt, limits, share, fence, anchors, boxes, guard, out):
    """One teleop step (teleop.teleop_step) for one carrier; ``limits`` = [v, a, j];
    ``guard`` empty = no guard. ``out`` (3, 3) = new [p, v, a]."""
    target = command.copy()
    _clip(target, limits[0])
    guarded = guard.shape[0] > 0
    if guarded:
        target *= rope_speed_ratio(p, target, anchors, guard)
        # where the ropes stop holding the carrier is a fence too: along the command, the
        # speed from which it stops before that edge (without it the stop check below brakes
        # and releases in turn there, a bang-bang acceleration that sets the ropes ringing)
        speed = math.sqrt((target * target).sum())
        if speed > 0.0:
            decel = share * limits[1]
            reach = limits[0] * limits[0] / (2.0 * decel) + 2.0 * limits[0] * dt + _HOLD_SCAN
            # (short of the edge by a step at v_max: the stop check below estimates the stop
            # continuously, half a step farther than these braking steps go)
            edge = hold_distance(p, target / speed, reach, anchors, guard) - limits[0] * dt
            allowed = braking_speed(edge, decel, share * limits[2], dt)
            if speed > allowed:
                target *= allowed / speed
    limited = np.empty(3)
    fence_limit(p, target, share * limits[1], dt, share * limits[2], fence, anchors, boxes,
                limited)
    if not guarded:
        _follow(p, v, a, limited, dt, limits, share, fence, anchors, boxes, out)
        return
    # The guard: the first of ever gentler velocity changes (all, 1/2, 1/4, 1/8 of this step's)
    # after which the ropes hold the carrier, and hold it where it would stop; else brake.
    _follow(p, v, a, limited, dt, limits, share, fence, anchors, boxes, out)
    full = out[1].copy()
    zero = np.zeros(3)
    gentler = np.empty(3)
    fraction = 1.0
    for _ in range(4):
        fence_limit(p, v + fraction * (full - v), limits[1], dt, limits[2], fence, anchors,
                    boxes, gentler)
        for j in range(3):
            out[1, j] = gentler[j]
            out[0, j] = p[j] + gentler[j] * dt
            out[2, j] = (gentler[j] - v[j]) / dt
        speed = math.sqrt((out[1] * out[1]).sum())
        stop = out[0] + out[1] * (speed / (2.0 * share * limits[1]))
        if holds(p, out[2], anchors, guard) and holds(stop, zero, anchors, guard):
            return
        fraction *= 0.5
    _follow(p, v, a, zero, dt, limits, share, fence, anchors, boxes, out)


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
