#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Random goal sequences through the rope check in the headless elastic closed loop
(core/studies/goal_sequences.py), and the cost of the check.

    .venv/bin/python scripts/bench_tension.py [--sequences 1000] [--set key=value ...]

Prints: rope samples below t_min, saturated motor samples, goals flown and refused (and why),
the time-scaling; then the rope margin per pose (compiled, batched and one at a time) against
statics.tension_distribution in the same run, and the plan check of one goal.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time

import numpy as np

from ccpr_ros.core.rig.config import load_rig, parse_value
from ccpr_ros.core.model.statics import (disturbance_margin, required_rope_force,
                                         tension_distribution)
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.studies.goal_sequences import run_sequences, SequenceStats
from ccpr_ros.core.motion.tension import HoldGuard, TensionCheck


def costs(rig) -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform([0.3, 0.3, -1.0], [2.7, 0.9, -0.2], (2000, 3))
    f = required_rope_force(rng.normal(0, 1, (2000, 3)), np.zeros(3), rig)
    disturbance_margin(p[:2], f[:2], rig)
    t0 = time.perf_counter()
    disturbance_margin(p, f, rig)
    batched = (time.perf_counter() - t0) / len(p) * 1e6
    t0 = time.perf_counter()
    for k in range(300):
        disturbance_margin(p[k], f[k], rig)
    single = (time.perf_counter() - t0) / 300 * 1e6
    t0 = time.perf_counter()
    for k in range(300):
        tension_distribution(p[k], f[k], rig)
    baseline = (time.perf_counter() - t0) / 300 * 1e6
    print(f'rope margin per pose: {batched:.2f} us batched, {single:.1f} us one at a time; '
          f'statics.tension_distribution {baseline:.1f} us ({baseline / single:.1f}x slower)')
    guard = HoldGuard(TensionCheck(rig), rig.trajectory.max_acceleration)
    guard.holds(p[0], np.zeros(3))
    t0 = time.perf_counter()
    for k in range(2000):
        guard.holds(p[k], np.zeros(3))
    print(f'per-tick hold check (teleop guard, one pose): '
          f'{(time.perf_counter() - t0) / 2000 * 1e6:.1f} us')
    planner = OnlinePlanner(rig.control.period, rig.trajectory, [0.9, 0.6, -0.7],
                            check=TensionCheck(rig))
    times = []
    for goal in ([1.0, 0.6, -0.6], [0.8, 0.6, -0.7]) * 10:
        t0 = time.perf_counter()
        try:
            planner.set_target(goal)
        except TrajectoryError as exc:
            print(f'(cost goal refused: {exc})')
            return
        times.append(time.perf_counter() - t0)
        while not planner.done:
            planner.update()
    print(f'a goal planned with the check and its time-scaling: median '
          f'{np.median(times) * 1e3:.1f} ms (scale {planner.scale:.3f})')
    # the paper's move at the paper's 0.417 m/s: winch 1 needs more than 80 % of U_max, so the
    # plan is bisected to the fastest that passes (seven plans and their checks)
    paper = dataclasses.replace(rig.trajectory, max_speed=0.417)
    times = []
    for _ in range(10):
        planner = OnlinePlanner(rig.control.period, paper, [1.8, 0.3, -0.3],
                                check=TensionCheck(rig))
        t0 = time.perf_counter()
        planner.set_target([1.2, 0.9, -0.9])
        times.append(time.perf_counter() - t0)
    print(f'a time-scaled goal (the paper move at 0.417 m/s): median '
          f'{np.median(times) * 1e3:.1f} ms (scale {planner.scale:.3f})')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--sequences', type=int, default=1000)
    parser.add_argument('--batch', type=int, default=100)
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE')
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, _, text = item.partition('=')
        overrides[key] = parse_value(key, text)
    rig = load_rig(overrides=overrides)
    total = SequenceStats()
    start = time.perf_counter()
    for b, first in enumerate(range(0, args.sequences, args.batch)):
        s = run_sequences(rig, min(args.batch, args.sequences - first), seed=b)
        for key in ('sequences', 'goals', 'refused', 'samples', 'below_t_min', 'saturated',
                    'plan_seconds'):
            setattr(total, key, getattr(total, key) + getattr(s, key))
        total.refusals += s.refusals
        total.scales += s.scales
        total.least_tension = min(total.least_tension, s.least_tension)
        print(f'{total.sequences} sequences, {time.perf_counter() - start:.0f} s', flush=True)
    print(f'{total.sequences} sequences of 3 goals, elastic, m = {rig.carrier_mass} kg, wind '
          f'{"on" if rig.disturbance.wind_enabled else "off"}, safety.max_disturbance '
          f'{rig.safety.max_disturbance} N')
    print(f'goals flown {total.goals}, refused {total.refused}')
    kinds = collections.Counter(r.split(': ', 1)[1].split(' at [')[0][:60]
                                for r in total.refusals)
    for kind, count in kinds.most_common(4):
        print(f'  refused {count}x: {kind}')
    print(f'rope samples below t_min: {total.below_t_min} of {total.samples}; least tension '
          f'{total.least_tension:.2f} N; saturated motor samples: {total.saturated}')
    if total.scales:
        per_goal = total.plan_seconds / max(total.goals + total.refused, 1) * 1e3
        print(f'time-scaling: median {np.median(total.scales):.3f}, min '
              f'{min(total.scales):.3f}; planning {per_goal:.0f} ms per goal')
    costs(rig)


if __name__ == '__main__':
    main()
