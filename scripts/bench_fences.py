#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Random stick episodes in the headless closed loop (core/studies/stick_episodes.py).

    .venv/bin/python scripts/bench_fences.py [--episodes 10000] [--batch 250] [--seed 0]

Prints the counts the fences promise (no reference beyond a fence, no carrier outside the
safety envelope, no rope below t_min), how close the carrier ends to the limit it was pushed
at, and the cost of one guarded teleop step (one carrier) against one unguarded.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.studies.stick_episodes import EpisodeStats, run_episodes
from ccpr_ros.core.motion.teleop import teleop_step
from ccpr_ros.core.motion.tension import HoldGuard, TensionCheck

KEEP_OUT = [1.2, 0.4, -0.8, 1.6, 0.8, -0.5]  # one keep-out box in the middle of the workspace


def step_cost(rig, guarded: bool, n: int = 5000) -> float:
    """Median cost of one teleop step of one carrier [us]."""
    limits, dt = rig.trajectory, rig.control.period
    fences = Fences(rig)
    guard = HoldGuard(TensionCheck(rig), limits.max_acceleration) if guarded else None
    p, v, a = np.array([0.9, 0.6, -0.7]), np.zeros(3), np.zeros(3)
    command = np.array([0.2, 0.1, 0.0])
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        p, v, a = teleop_step(p, v, a, command, dt, limits, fences, guard)
        times.append(time.perf_counter() - t0)
        if np.linalg.norm(v) > 0.1:
            p, v, a = np.array([0.9, 0.6, -0.7]), np.zeros(3), np.zeros(3)
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--episodes', type=int, default=10000)
    parser.add_argument('--batch', type=int, default=250)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    # (the shipped preset 'centre' lies in that box: drop the presets)
    rig = dataclasses.replace(load_rig(), presets={}).replace({'safety.keep_out': KEEP_OUT})
    total = EpisodeStats()
    start = time.perf_counter()
    for b, first in enumerate(range(0, args.episodes, args.batch)):
        total.add(run_episodes(rig, min(args.batch, args.episodes - first), seed=args.seed + b))
        print(f'{total.episodes} episodes, {time.perf_counter() - start:.0f} s', flush=True)
    gaps = np.array(total.end_gap) * 1e3
    print(f'episodes: {total.episodes} (5 s each, the last 2.5 s pushed at the nearest fence)')
    print(f'reference beyond a fence (deeper than 1 nm): {total.reference_penetrations} '
          f'episodes (deepest sample {total.reference_depth:.2e} m)')
    print(f'carrier: outside the safety envelope in {total.outside_envelope} episodes, '
          f'deepest beyond the fences {total.carrier_depth * 1e3:.2f} mm')
    print(f'reference: least rope tension margin above the planning floor (quasi-static) '
          f'{total.plan_margin:.3f} N')
    samples = total.episodes * int(round(5.0 / rig.control.period)) * 4
    print(f'rope samples below t_min: {total.below_t_min} of {samples} (least tension '
          f'{total.least_tension:.2f} N); motor samples saturated: {total.saturated}')
    lim = rig.trajectory
    jerk_over = (f'{total.max_jerk / lim.teleop_jerk - 1:.1e}' if lim.teleop_jerk > 0.0
                 else 'unlimited')
    print(f'reference peaks: {total.max_speed:.6f} m/s, {total.max_acceleration:.6f} m/s^2, '
          f'{total.max_jerk:.6f} m/s^3 (limits {lim.max_speed}, {lim.max_acceleration}, '
          f'{lim.teleop_jerk}; over by {total.max_speed / lim.max_speed - 1:.1e}, '
          f'{total.max_acceleration / lim.max_acceleration - 1:.1e}, {jerk_over})')
    print(f'end gap to the limit pushed at [mm]: p50 {np.median(gaps):.2f}, p95 '
          f'{np.percentile(gaps, 95):.2f}, max {gaps.max():.1f}; within 10 mm: '
          f'{np.mean(gaps <= 10.0):.1%}')
    plain, guarded = step_cost(rig, False), step_cost(rig, True)
    print(f'teleop step of one carrier: {plain:.1f} us, with the rope and motor guard '
          f'{guarded:.1f} us ({guarded / plain:.2f}x)')


if __name__ == '__main__':
    main()
