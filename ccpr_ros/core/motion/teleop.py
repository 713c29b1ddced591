# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Teleoperation: a velocity command (``cmd_vel``) becomes a reference within the limits.

Every control step (:func:`teleop_step`, for one carrier or many at once):

1. the commanded velocity is clipped to the speed limit;
2. its speed toward every fence is limited to the speed from which the carrier can stop before
   the fence at :data:`FENCE_SHARE` of the acceleration and jerk limits (:meth:`Fences.limit`);
   with the rope and motor guard, the velocity left (pushed at a fence: along it) is also kept
   within what the motors drive and slowed, along itself, to the speed from which the carrier
   stops before the edge of what the ropes hold, both at rest (where the stop ends) and braking
   at the full acceleration limit (as the shield's brake may);
3. the nominal step: the reference velocity moves toward that target within the acceleration
   limit (a step of at most ``a_max dt``, of which what the fences need of the current
   velocity comes first); with a jerk limit (``trajectory.teleop_jerk``, its own: a stick
   moved at once would otherwise step the acceleration, and an acceleration step rings
   elastic ropes far below their quasi-static tensions) the acceleration moves toward
   ``min(a_max, sqrt((j dt / 2)^2 + 2 j |e|) - j dt / 2) e / |e|`` (``e`` the velocity error:
   the fastest approach that still removes the acceleration in time, in steps of ``dt``) by at
   most ``j dt``, and the target is taken in one step only when that step's acceleration and
   the next one's (zero) are each within ``j dt``;
4. the shield: the step taken is the nominal one if, after it, **the brake** keeps every
   limit, or else the first of 1/2, 1/4, 1/8 of the way from the brake's step to the nominal
   one that does, or else the brake's step itself. The brake is the stop against the current
   velocity at the full acceleration limit, the acceleration turned toward it by at most
   ``j dt`` a step (:func:`._kernels.brake_velocity`); "keeps every limit" is simulated to rest
   step by step (:func:`._kernels.brake_is_safe`): never faster than ``v_max``, never beyond a
   fence, and, with the guard, the ropes hold the carrier at the step, at every step of the
   brake with its acceleration, and where it comes to rest;
5. the position advances by ``v dt`` (semi-implicit Euler); the acceleration is ``dv / dt``.

Why it holds, by induction from a state at rest: every candidate of step 4 lies on the segment
between two velocities that each keep ``|a| <= a_max`` and ``|a - a_prev| <= j dt`` (balls,
so the segment does too); a candidate is taken only after its brake was simulated safe, and
the brake's own step from a safe state is the first step of that same simulated brake (the
same arithmetic), so it is safe too. Hence speed, acceleration and jerk limits hold at every
step to the rounding, no step crosses a fence, and the stick never takes the carrier where the
brake could not stop it. Steps 1-3 are the smooth preference (they brake early, at the share
of the limits); the shield only decides, so it acts where the nominal step comes too late (a
fence curving faster than the profile, the jerk-limited velocity lagging its target, a brake
that the ropes would not hold).

The fence profile of step 2 uses a share of ``a_max`` (:data:`FENCE_SHARE`): a corner brakes
for three fences at once, and the share keeps their sum within the limit.

:class:`Teleop` holds the command and the dead-man timer for one carrier: a command older than
``timeout`` counts as zero, so the carrier brakes smoothly to rest within the limits.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ccpr_ros.core.rig.config import TrajectoryLimits
from ccpr_ros.core.motion._common import _number, _vector3
from ccpr_ros.core.motion import _kernels as _k
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.tension import HoldGuard

#: Share of the acceleration (and jerk) limit that the fence braking profile uses: at a corner
#: three fences brake at once, each along its own normal, and sqrt(3) * 0.55 < 1 keeps the sum
#: within a_max, so the nominal step brakes smoothly and the shield (step 4) rarely has to.
FENCE_SHARE = 0.55
_REST = 1e-9  # [m/s] below this the reference counts as at rest


def teleop_step(p: np.ndarray, v: np.ndarray, a: np.ndarray, command: np.ndarray, dt: float,
                limits: TrajectoryLimits, fences: Fences, guard: HoldGuard | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of the reference (module docstring), shapes (..., 3), compiled
    (:func:`._kernels.teleop_step`).

    :param guard: the ropes' and motors' limits (:class:`~.tension.HoldGuard`): the target
        speed is kept within what the motors drive and slowed before the edge of what the
        ropes hold, and the shield (step 4) also requires the ropes to hold the carrier at
        the step, along the brake and where it would stop.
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
