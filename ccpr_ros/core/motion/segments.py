# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The pieces a plan is made of: hold, straight trapezoid, a ruckig plan in a turned frame,
straight brake, one piece after another. Each has ``duration``, ``end`` and ``sample(t)``."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from ruckig import Trajectory

from ccpr_ros.core.motion._common import _DOF, _norm
from ccpr_ros.core.motion.trapezoid import TrapezoidalMove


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


class _Teleop:
    """Teleoperation in progress: the reference is made step by step (teleop.py); ``end`` is
    the current position."""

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

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.move.sample(times)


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

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample` at each of ``times`` (K,), as (K, 3) arrays: one turn for all."""
        at = self.trajectory.at_time
        local = np.array([at(min(max(float(t), 0.0), self.duration)) for t in times])
        b = self.basis
        p, v, a = (local[:, k] @ b for k in range(3))
        p += self.origin
        late = times >= self.duration
        if late.any():  # the exact end (on the target, at rest)
            p[late], v[late], a[late] = self.end, self._final[0], self._final[1]
        return p, v, a

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = self.basis.T
        if t >= self.duration:
            return self.end.copy(), self._final[0].copy(), self._final[1].copy()
        x, v, a = self.trajectory.at_time(max(float(t), 0.0))
        return self.origin + b @ np.asarray(x), b @ np.asarray(v), b @ np.asarray(a)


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


def sample_many(segment: Any, times: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A segment's ``sample`` at each of ``times`` (K,): positions, velocities, accelerations,
    each (K, 3); batched where the segment can (``sample_many``), else one at a time."""
    times = np.asarray(times, dtype=float)
    batched = getattr(segment, 'sample_many', None)
    if batched is not None:
        return batched(times)
    samples = [segment.sample(t) for t in times]
    return tuple(np.array([s[k] for s in samples]).reshape(len(times), _DOF) for k in range(3))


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

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        first = times < self.first.duration
        out = [np.empty((len(times), _DOF)) for _ in range(3)]
        for mask, segment, shift in ((first, self.first, 0.0),
                                     (~first, self.second, self.first.duration)):
            if mask.any():
                for k, x in enumerate(sample_many(segment, times[mask] - shift)):
                    out[k][mask] = x
        return out[0], out[1], out[2]
