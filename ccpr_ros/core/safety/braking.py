# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The controlled stop: braking along the current motion to rest within a deceleration and a jerk."""

from __future__ import annotations

import math

import numpy as np


class BrakingStop:
    """Decelerate along the current velocity to rest within ``a`` and ``jerk``, then hold.

    A straight line with a trapezoidal deceleration profile: it ramps up to ``a`` in
    ``tj = a / jerk``, stays there, and ramps down to zero as the speed reaches zero (a peak
    below ``a`` if the speed is too low for the full ramps), so the ropes are not struck as a
    step in deceleration would strike them. The profile is symmetric, so the carrier stops after
    ``s0 T / 2 = s0^2 / (2 a) + s0 tj / 2`` (:func:`stopping_distance`).
    """

    def __init__(self, position, velocity, deceleration: float, t0: float,
                 jerk: float = math.inf) -> None:
        self.p0 = np.array(position, dtype=float)
        v0 = np.array(velocity, dtype=float)
        speed = float(np.linalg.norm(v0))
        self.t0 = t0
        self.direction = v0 / speed if speed > 0.0 else np.zeros(3)
        self.speed = speed
        a, tj = deceleration, deceleration / jerk
        if speed < a * tj:  # too slow for the full ramps: a triangle of lower peak
            a = math.sqrt(speed * jerk)
            tj = a / jerk
        self.a, self.tj = a, tj
        self.tc = speed / a - tj if a > 0.0 else 0.0  # time at the full deceleration
        self.duration = 2.0 * tj + self.tc if speed > 0.0 else 0.0
        self.distance = stopping_distance(speed, deceleration, jerk)
        self.stop_point = self.p0 + self.direction * self.distance

    def _along(self, tau: float) -> tuple[float, float, float]:
        """Distance, speed and acceleration along the direction after ``tau`` [s]."""
        s0, a, tj, tc = self.speed, self.a, self.tj, self.tc
        jerk = a / tj if tj > 0.0 else 0.0
        if tau <= tj:
            return s0 * tau - jerk * tau ** 3 / 6.0, s0 - jerk * tau * tau / 2.0, -jerk * tau
        s1 = s0 - a * tj / 2.0
        d1 = s0 * tj - jerk * tj ** 3 / 6.0
        u = tau - tj
        if u <= tc:
            return d1 + s1 * u - a * u * u / 2.0, s1 - a * u, -a
        s2 = s1 - a * tc
        d2 = d1 + s1 * tc - a * tc * tc / 2.0
        u -= tc
        return (d2 + s2 * u - a * u * u / 2.0 + jerk * u ** 3 / 6.0,
                s2 - a * u + jerk * u * u / 2.0, -a + jerk * u)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity and acceleration at plant time ``t``."""
        tau = t - self.t0
        if tau >= self.duration:
            return self.stop_point, np.zeros(3), np.zeros(3)
        along, speed, accel = self._along(max(tau, 0.0))
        d = self.direction
        return self.p0 + d * along, d * speed, d * accel

    def done(self, t: float) -> bool:
        """Whether the stop has come to rest."""
        return t - self.t0 >= self.duration


def stopping_distance(speed: float, deceleration: float, jerk: float = math.inf) -> float:
    """How far [m] :class:`BrakingStop` takes to stop from ``speed``."""
    tj = deceleration / jerk
    if speed < deceleration * tj:
        return speed * math.sqrt(speed / jerk)  # the triangle: T = 2 sqrt(s0 / jerk)
    return speed * speed / (2.0 * deceleration) + speed * tj / 2.0


def stopping_point(p, v, deceleration: float, jerk: float = math.inf
                   ) -> tuple[float, float, float]:
    """Where a carrier at ``p`` with velocity ``v`` comes to rest under :class:`BrakingStop`."""
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if speed == 0.0:
        return (p[0], p[1], p[2])
    k = stopping_distance(speed, deceleration, jerk) / speed
    return (p[0] + v[0] * k, p[1] + v[1] * k, p[2] + v[2] * k)
