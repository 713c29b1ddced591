# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Random stick episodes in the headless closed loop: the evidence for the fences.

An episode starts the carrier at rest at a random point inside the fences where the ropes hold
it, then moves a stick at random: every 0.2-1.0 s a new direction and a speed of up to 1.5
times the speed limit, released (zero) a fifth of the time; the last ``push`` seconds push
straight at the nearest fence at full stick. The reference comes from :func:`~.teleop.teleop_step`
(with the rope and motor guard), the carrier from the compiled closed loop (PD of eq. 20,
saturation, the ``elastic`` plant) fed with the pretensioned winch reference
(:func:`~ccpr_ros.core.model.statics.elastic_winch_reference`, as inverse_kinematics commands it).

What is counted: the reference beyond a fence (a penetration: must never happen), its least
rope tension margin above the planning floor (quasi-static: never negative), the carrier
beyond the fences and outside the safety envelope, ropes below ``t_min``, motors saturated, and
how close the carrier ends to the limit it was pushed at: a fence, or, where the ropes cannot
hold the carrier before it, the edge of the region they can (the guard stops it there).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.studies.simulation import simulate_batch
from ccpr_ros.core.model.statics import elastic_winch_reference
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.teleop import teleop_step
from ccpr_ros.core.motion.tension import HoldGuard, TensionCheck


_ROUNDING = 1e-9  # [m]


@dataclasses.dataclass
class EpisodeStats:
    """Counts over a batch of episodes (module docstring); lengths in m."""

    episodes: int = 0
    reference_penetrations: int = 0  # episodes whose reference crossed a fence
    reference_depth: float = 0.0  # deepest reference sample beyond a fence
    carrier_depth: float = 0.0  # deepest carrier sample beyond a fence
    outside_envelope: int = 0  # episodes whose carrier left the safety envelope
    below_t_min: int = 0  # samples (rope x tick) below rope.tension_min
    least_tension: float = np.inf  # [N]
    # [N] the reference's least rope tension margin above the planning floor at its own
    # acceleration (quasi-static, tension.TensionCheck): negative = a plan step below the floor
    plan_margin: float = np.inf
    saturated: int = 0  # samples (motor x tick) saturated
    max_speed: float = 0.0  # reference [m/s]
    max_acceleration: float = 0.0  # reference [m/s^2]
    max_jerk: float = 0.0  # reference [m/s^3] (from the first step on, which starts at rest)
    end_gap: list = dataclasses.field(default_factory=list)  # carrier to the pushed fence

    def add(self, other: EpisodeStats) -> None:
        for field in ('episodes', 'reference_penetrations', 'outside_envelope', 'below_t_min',
                      'saturated'):
            setattr(self, field, getattr(self, field) + getattr(other, field))
        for field in ('reference_depth', 'carrier_depth', 'max_speed', 'max_acceleration',
                      'max_jerk'):
            setattr(self, field, max(getattr(self, field), getattr(other, field)))
        self.least_tension = min(self.least_tension, other.least_tension)
        self.plan_margin = min(self.plan_margin, other.plan_margin)
        self.end_gap.extend(other.end_gap)


def _starts(rig: Rig, fences: Fences, guard: HoldGuard, n: int, rng) -> np.ndarray:
    points: list[np.ndarray] = []
    while len(points) < n:
        q = rng.uniform(fences.low, fences.high, (4 * n, 3))
        d, _ = fences.distances(q)
        for point in q[d.min(-1) > 0.05]:
            if guard.holds(point, np.zeros(3)):
                points.append(point)
    return np.array(points[:n])


def run_episodes(rig: Rig, n: int, seconds: float = 5.0, push: float = 2.5, seed: int = 0,
                 closed_loop: bool = True) -> EpisodeStats:
    """Run ``n`` episodes (module docstring) and count what happened."""
    rng = np.random.default_rng(seed)
    limits, dt = rig.trajectory, rig.control.period
    fences = Fences(rig)
    guard = HoldGuard(TensionCheck(rig), limits.max_acceleration)
    p = _starts(rig, fences, guard, n, rng)
    v, a = np.zeros_like(p), np.zeros_like(p)
    steps = int(round(seconds / dt))
    ref = np.zeros((3, n, steps, 3))
    command, next_change = np.zeros_like(p), np.zeros(n)
    push_dir = None
    for k in range(steps):
        t = k * dt
        if t >= seconds - push:
            if push_dir is None:  # at the nearest fence, along its normal, at full stick
                d, normals = fences.distances(p)
                push_dir = normals[np.arange(n), d.argmin(-1)]
            command = push_dir * (1.5 * limits.max_speed)
        else:
            change = next_change <= t
            if change.any():
                m = int(change.sum())
                direction = rng.normal(size=(m, 3))
                direction /= np.linalg.norm(direction, axis=1, keepdims=True)
                speed = rng.uniform(0.0, 1.5 * limits.max_speed, m) * (rng.random(m) > 0.2)
                command[change] = direction * speed[:, None]
                next_change[change] = t + rng.uniform(0.2, 1.0, m)
        p, v, a = teleop_step(p, v, a, command, dt, limits, fences, guard)
        ref[0, :, k], ref[1, :, k], ref[2, :, k] = p, v, a
    stats = EpisodeStats(episodes=n)
    depth = fences.penetration(ref[0])
    # a reference stopped on a fence sits on it to the rounding of p + v dt (1e-16 m): a
    # penetration is a sample deeper than a nanometre
    stats.reference_penetrations = int((depth.max(-1) > _ROUNDING).sum())
    stats.reference_depth = float(depth.max())
    stats.max_speed = float(np.linalg.norm(ref[1], axis=-1).max())
    stats.max_acceleration = float(np.linalg.norm(ref[2], axis=-1).max())
    jerk = np.diff(ref[2], axis=1, prepend=0.0) / dt  # (the episodes start at rest)
    stats.max_jerk = float(np.linalg.norm(jerk, axis=-1).max())
    stats.plan_margin = guard.check.check(*(x.reshape(-1, 3) for x in ref)).tension_margin
    if not closed_loop:
        return stats
    theta, theta_dot, _ = elastic_winch_reference(ref[0], ref[1], ref[2], rig)
    sim = simulate_batch([rig] * n, 'elastic', np.arange(steps) * dt, theta, theta_dot,
                         p0=ref[0][:, 0])
    stats.carrier_depth = float(fences.penetration(sim.p).max())
    envelope = Fences(rig, grow=fences.clearance)  # the supervisor's envelope itself
    stats.outside_envelope = int((envelope.penetration(sim.p).max(-1) > 0.0).sum())
    stats.below_t_min = int((sim.force < rig.rope.tension_min).sum())
    stats.least_tension = float(sim.force.min())
    stats.saturated = int(sim.sat.sum())
    # at a limit: on a fence (sliding along it, or stopped), or short of where the ropes stop
    # holding it, along the push
    d, _ = fences.distances(sim.p[:, -1])
    stats.end_gap = [min(float(dk.min()), _gap_to_limit(x, u, fences, guard))
                     for x, u, dk in zip(sim.p[:, -1], push_dir, d)]
    return stats


def _gap_to_limit(p: np.ndarray, direction: np.ndarray, fences: Fences, guard: HoldGuard,
                  reach: float = 0.3) -> float:
    """How far along ``direction`` from ``p`` the first limit lies [m]: a fence, or where the
    ropes can no longer hold the carrier at rest (bisection to 0.1 mm; ``reach`` if none)."""
    def allowed(s: float) -> bool:
        q = p + s * direction
        return fences.penetration(q) == 0.0 and guard.holds(q, np.zeros(3))

    if allowed(reach):
        return reach
    lo, hi = 0.0, reach
    if not allowed(lo):
        return 0.0
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if allowed(mid) else (lo, mid)
    return lo


__all__ = ['EpisodeStats', 'run_episodes']
