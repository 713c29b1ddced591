# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Random goal sequences in the headless closed loop: the evidence for the rope check.

A sequence starts at rest at a random goal and flies to ``goals`` more, one after the other,
each planned by :class:`~.online.OnlinePlanner` with a :class:`~.tension.TensionCheck` (so
time-scaled until the ropes and motors can hold it, or refused). Goals are drawn where the
goal check accepts them (``goal_check.goal_rejection``); those the planner refuses are counted.
The reference drives the compiled closed loop (PD of eq. 20, saturation, ``elastic`` plant)
through the pretensioned winch reference (:func:`~ccpr_ros.core.model.statics.elastic_winch_reference`,
as inverse_kinematics commands it), and
every rope sample below ``t_min`` is counted.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.studies.simulation import simulate_batch
from ccpr_ros.core.model.statics import elastic_winch_reference
from ccpr_ros.core.motion._common import TrajectoryError
from ccpr_ros.core.motion.online import OnlinePlanner
from ccpr_ros.core.motion.tension import TensionCheck


@dataclasses.dataclass
class SequenceStats:
    """What the sequences did."""

    sequences: int = 0
    goals: int = 0  # goals flown
    refused: int = 0  # goals the planner could not make safe (said why)
    refusals: list = dataclasses.field(default_factory=list)  # their reasons
    samples: int = 0  # rope samples (rope x tick)
    below_t_min: int = 0
    saturated: int = 0  # motor samples
    least_tension: float = np.inf  # [N]
    scales: list = dataclasses.field(default_factory=list)  # time-scaling of each goal
    plan_seconds: float = 0.0  # planning time, all goals


def run_sequences(rig: Rig, n: int, goals: int = 3, seed: int = 0,
                  hold: float = 0.5) -> SequenceStats:
    """Fly ``n`` sequences (module docstring); ``hold`` [s] of rest after the last goal."""
    rng = np.random.default_rng(seed)
    check = TensionCheck(rig)
    dt = rig.control.period
    stats = SequenceStats(sequences=n)

    def draw() -> np.ndarray:
        while True:
            p = rng.uniform([0.0, 0.0, -rig.box[2]], [rig.box[0], rig.box[1], 0.0])
            if goal_rejection(p, rig.world_frame, rig) is None:
                return p

    references, starts = [], []
    for _ in range(n):
        start = draw()
        for _ in range(1000):  # a start the ropes hold, if there is one (with the wind: none)
            if check.hold_rejection(start) is None:
                break
            start = draw()
        planner = OnlinePlanner(dt, rig.trajectory, start, check=check)
        samples = [(start, np.zeros(3), np.zeros(3))]
        for _ in range(goals):
            goal = draw()
            t0 = time.perf_counter()
            try:
                planner.set_target(goal)
            except TrajectoryError as exc:
                stats.refused += 1
                stats.refusals.append(str(exc))
                continue
            finally:
                stats.plan_seconds += time.perf_counter() - t0
            stats.goals += 1
            stats.scales.append(planner.scale)
            while not planner.done:
                state = planner.update()
                samples.append((state.position, state.velocity, state.acceleration))
        samples.extend([samples[-1]] * int(round(hold / dt)))
        references.append(samples)
        starts.append(start)
    steps = max(len(r) for r in references)
    ref = np.zeros((3, n, steps, 3))
    for i, samples in enumerate(references):
        samples = samples + [samples[-1]] * (steps - len(samples))
        for k in range(3):
            ref[k, i] = [s[k] for s in samples]
    theta, theta_dot, _ = elastic_winch_reference(ref[0], ref[1], ref[2], rig)
    sim = simulate_batch([rig] * n, 'elastic', np.arange(steps) * dt, theta, theta_dot,
                         force_at=disturbance_from_rig(rig), p0=np.array(starts))
    stats.samples = int(sim.force.size)
    stats.below_t_min = int((sim.force < rig.rope.tension_min).sum())
    stats.saturated = int(sim.sat.sum())
    stats.least_tension = float(sim.force.min())
    return stats


__all__ = ['run_sequences', 'SequenceStats']
