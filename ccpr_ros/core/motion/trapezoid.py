# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's straight move with a trapezoidal path-speed profile, in closed form."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ccpr_ros.core.motion._common import _DOF, _number, _vector3, TrajectoryError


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
        # Same formulas as path() without array machinery, which dominates the cost of one
        # sample per control step (doc/performance.md, "Costs in the code").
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
