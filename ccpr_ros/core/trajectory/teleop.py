# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Teleoperation: a velocity command (``cmd_vel``) becomes a reference within the limits.

Every control step (:func:`teleop_step`, for one carrier or many at once):

1. the commanded velocity is clipped to the speed limit;
2. its speed toward every fence is limited to the speed from which the carrier can stop before
   the fence at :data:`FENCE_SHARE` of the acceleration limit (:meth:`Fences.limit`);
3. the reference velocity moves toward that target within the acceleration limit (a step of
   at most ``a_max dt``, of which what the fences need of the current velocity comes first);
   with a jerk limit the acceleration moves toward
   ``min(a_max, sqrt(2 j |e|)) e / |e|`` (``e`` the velocity error: the fastest approach that
   still removes the acceleration in time) by at most ``j dt``;
4. the result is limited once more against the fences at the full acceleration limit and one
   step's reach (so the reference never crosses a fence, whatever steps 1-3 did);
5. the position advances by ``v dt`` (semi-implicit Euler); the acceleration is ``dv / dt``.

The fence profile of step 2 uses a share of ``a_max`` (:data:`FENCE_SHARE`): a corner brakes
for three fences at once, and the share keeps their sum within the limit, so step 4 acts only
where a fence curves faster than the profile (an anchor sphere at speed), never in the
10,000 random episodes of ``scripts/bench_fences.py``.

:class:`Teleop` holds the command and the dead-man timer for one carrier: a command older than
``timeout`` counts as zero, so the carrier brakes smoothly to rest within the limits.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ccpr_ros.core.config import TrajectoryLimits
from ccpr_ros.core.trajectory._common import _number, _vector3
from ccpr_ros.core.trajectory.fences import Fences
from ccpr_ros.core.trajectory.tension import HoldGuard

#: Share of the acceleration (and jerk) limit that the fence braking profile uses: at a corner
#: three fences brake at once, each along its own normal, and sqrt(3) * 0.55 < 1 keeps the sum
#: within a_max (with 0.8 the reference broke a_max by 41 % running into box corners).
FENCE_SHARE = 0.55
_REST = 1e-9  # [m/s] below this the reference counts as at rest


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    size = np.linalg.norm(x, axis=-1, keepdims=True)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(size > limit, x * (limit / size), x)


def _clip_vec(x: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """``x`` (..., 3) clipped to the norms ``limit`` (..., 1)."""
    size = np.linalg.norm(x, axis=-1, keepdims=True)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(size > limit, x * (limit / size), x)


def teleop_step(p: np.ndarray, v: np.ndarray, a: np.ndarray, command: np.ndarray, dt: float,
                limits: TrajectoryLimits, fences: Fences, guard: HoldGuard | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of the reference (module docstring), shapes (..., 3).

    :param guard: the ropes' and motors' limits (:class:`~.tension.HoldGuard`): the target
        speed is kept within what the motors drive, and a step after which the ropes could not
        hold the carrier, or could not hold it where it would stop, brakes instead.
    :returns: the new position, velocity and acceleration.
    """
    a_max, j_max = limits.max_acceleration, limits.max_jerk
    target = _clip_norm(np.asarray(command, dtype=float), limits.max_speed)
    if guard is not None:
        target = guard.limit_velocity(p, target)
    target = fences.limit(p, target, FENCE_SHARE * a_max, dt, FENCE_SHARE * j_max)
    p_new, v_new, a_new = _follow(p, v, a, target, dt, limits, fences)
    if guard is None:
        return p_new, v_new, a_new
    speed = np.linalg.norm(v_new, axis=-1, keepdims=True)
    stop = p_new + v_new * speed / (2.0 * FENCE_SHARE * a_max)
    unsafe = ~(guard.holds(p, a_new) & guard.holds(stop, np.zeros(3)))
    if not unsafe.any():
        return p_new, v_new, a_new
    braking = _follow(p, v, a, np.zeros_like(target), dt, limits, fences)
    pick = unsafe[..., None]
    return tuple(np.where(pick, b, x) for b, x in zip(braking, (p_new, v_new, a_new)))


def _follow(p: np.ndarray, v: np.ndarray, a: np.ndarray, target: np.ndarray, dt: float,
            limits: TrajectoryLimits, fences: Fences
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3-5 of the module docstring: move toward ``target`` within the limits."""
    a_max, j_max = limits.max_acceleration, limits.max_jerk
    if j_max == 0.0:
        # The fences first: what the current velocity must lose toward them, then the rest of
        # the step's budget toward the target, so the total change stays within a_max dt.
        budget = a_max * dt
        first = _clip_norm(fences.limit(p, v, FENCE_SHARE * a_max, dt) - v, budget)
        rest = budget - np.linalg.norm(first, axis=-1, keepdims=True)
        v_new = v + first + _clip_vec(target - v - first, rest)
    else:
        error = target - v
        size = np.linalg.norm(error, axis=-1, keepdims=True)
        want = np.minimum(a_max, np.sqrt(2.0 * j_max * size))
        with np.errstate(divide='ignore', invalid='ignore'):
            want = np.where(size > 0.0, error * (want / size), 0.0)
        a_new = _clip_norm(a + _clip_norm(want - a, j_max * dt), a_max)
        step = a_new * dt
        # do not step past the target along the error (that would be an overshoot)
        along = np.maximum((step * error).sum(-1, keepdims=True), 0.0)
        with np.errstate(divide='ignore', invalid='ignore'):
            factor = np.where(along > (error * error).sum(-1, keepdims=True),
                              (error * error).sum(-1, keepdims=True) / along, 1.0)
        v_new = v + step * factor
    v_new = fences.limit(p, v_new, a_max, dt, j_max)
    return p + v_new * dt, v_new, (v_new - v) / dt


@dataclasses.dataclass(frozen=True)
class TeleopSettings:
    """:ivar timeout: a command older than this counts as zero (dead man) [s]."""

    timeout: float = 0.25


class Teleop:
    """Velocity commands for one carrier: the latest command and when it came."""

    def __init__(self, settings: TeleopSettings | None = None) -> None:
        self.settings = settings or TeleopSettings()
        self.command = np.zeros(3)
        self.received = -math.inf

    def set_command(self, velocity: Any, now: float) -> None:
        """Take a velocity command [m/s] in ``world`` at time ``now`` [s]."""
        self.command = _vector3('velocity', velocity)
        self.received = _number('now', now, positive=False)

    def active(self, now: float) -> np.ndarray:
        """The command in force at ``now``: zero once it is older than the timeout."""
        if now - self.received > self.settings.timeout:
            return np.zeros(3)
        return self.command

    def expired(self, now: float) -> bool:
        """Whether the dead man has let go (no command for longer than the timeout)."""
        return now - self.received > self.settings.timeout


def at_rest(v: np.ndarray, a: np.ndarray) -> bool:
    """Whether a teleop reference has come to rest (velocity and acceleration gone)."""
    return float(np.abs(v).max()) < _REST and float(np.abs(a).max()) < _REST / 1e-3


__all__ = ['at_rest', 'FENCE_SHARE', 'Teleop', 'teleop_step', 'TeleopSettings']
