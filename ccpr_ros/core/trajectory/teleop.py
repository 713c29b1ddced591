# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Teleoperation: a velocity command (``cmd_vel``) becomes a reference within the limits.

Every control step (:func:`teleop_step`, for one carrier or many at once):

1. the commanded velocity is clipped to the speed limit;
2. its speed toward every fence is limited to the speed from which the carrier can stop before
   the fence at :data:`FENCE_SHARE` of the acceleration limit (:meth:`Fences.limit`);
3. the reference velocity moves toward that target within the acceleration limit (a step of
   at most ``a_max dt``, of which what the fences need of the current velocity comes first);
   with a jerk limit (``trajectory.teleop_jerk``, its own: a stick moved at once would
   otherwise step the acceleration, and an acceleration step rings elastic ropes far below
   their quasi-static tensions) the acceleration moves toward
   ``min(a_max, sqrt((j dt / 2)^2 + 2 j |e|) - j dt / 2) e / |e|`` (``e`` the velocity error:
   the fastest approach that still removes the acceleration in time, in steps of ``dt``) by at
   most ``j dt`` (a step change of the command is thus overshot by at most about ``j dt^2``);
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
from ccpr_ros.core.trajectory import _kernels as _k
from ccpr_ros.core.trajectory.fences import Fences
from ccpr_ros.core.trajectory.tension import HoldGuard

#: Share of the acceleration (and jerk) limit that the fence braking profile uses: at a corner
#: three fences brake at once, each along its own normal, and sqrt(3) * 0.55 < 1 keeps the sum
#: within a_max (with 0.8 the reference broke a_max by 41 % running into box corners).
FENCE_SHARE = 0.55
_REST = 1e-9  # [m/s] below this the reference counts as at rest


def teleop_step(p: np.ndarray, v: np.ndarray, a: np.ndarray, command: np.ndarray, dt: float,
                limits: TrajectoryLimits, fences: Fences, guard: HoldGuard | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of the reference (module docstring), shapes (..., 3), compiled
    (:func:`._kernels.teleop_step`).

    :param guard: the ropes' and motors' limits (:class:`~.tension.HoldGuard`): the target
        speed is kept within what the motors drive, and a step after which the ropes could not
        hold the carrier, or could not hold it where it would stop, is tried gentler (half,
        a quarter, an eighth of the velocity change) and, failing that, brakes instead.
    :returns: the new position, velocity and acceleration.
    """
    shape = np.shape(p)
    rows = [np.array(np.broadcast_to(np.asarray(x, dtype=float), shape)).reshape(-1, 3)
            for x in (p, v, a, command)]
    packed = guard.packed if guard is not None else np.empty(0)
    bounds = np.array([limits.max_speed, limits.max_acceleration, limits.teleop_jerk])
    _k.teleop_step_batch(*rows, dt, bounds, FENCE_SHARE, *fences.packed, packed)
    return rows[0].reshape(shape), rows[1].reshape(shape), rows[2].reshape(shape)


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
