#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What the safety supervisor costs per control tick, against the plant step it guards.

The supervisor runs in sim_plant's (and can_driver's) 500 Hz loop: every tick ``check`` (the
envelope, braking distance, speed, tensions, slack, watchdog) and ``output`` (the command, or
the supervisor's own stop). This times both over the paper's move in the elastic model, with
the commands it really gets, while following and while stopping, and prints p50 / p99 in
microseconds next to one plant step (the work of a tick without the supervisor) and the control
period. The same ticks also run the command gate (one command stamp checked per tick).

    .venv/bin/python scripts/bench_supervisor.py [--ticks N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.safety import checks, supervisor as safety
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.model.plants import make_plant, warm_up
from ccpr_ros.core.model.readout import rope_tensions
from ccpr_ros.core.motion import TrapezoidalMove


def percentiles(samples: list[float]) -> str:
    us = np.array(samples) * 1e6
    return f'p50 {np.percentile(us, 50):7.1f} us   p99 {np.percentile(us, 99):7.1f} us'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--ticks', type=int, default=3000)
    args = parser.parse_args()
    rig = load_rig()
    period = rig.control.period
    warm_up('elastic', rig, release_compiler=False)
    start, end = np.array([1.8, 0.3, -0.3]), np.array([1.2, 0.9, -0.9])
    move = TrapezoidalMove(start, end, rig.trajectory.max_speed, rig.trajectory.max_acceleration)
    plant = make_plant('elastic', rig)
    plant.reset(start)
    pd = PdController.from_rig(rig)
    sup = safety.SafetySupervisor(rig, watchdog_timeout=0.1)
    gate = checks.CommandGate(0.1, period)
    times = {'check': [], 'output': [], 'gate': [], 'plant step': [], 'stop: check + output': []}
    state = plant.state
    for k in range(args.ticks):
        t = k * period
        p, v, _ = move.sample(min(t, move.duration))
        u, _ = pd.command(kinematics.winch_angles(p, rig), kinematics.winch_rates(p, v, rig),
                          state.theta, state.theta_dot)
        stamp = k * 2_000_000
        gate.published(stamp)
        tensions = rope_tensions(state, 'elastic')
        slack = state.slack
        stopping = k >= args.ticks // 2
        if stopping and not sup.state.tripped:
            sup.trip('benchmark', 'stop from here', t)
        t0 = time.perf_counter()
        reason = gate.rejection(stamp)
        t1 = time.perf_counter()
        sup.check(t, state.theta, state.position, state.velocity, tensions, slack, wall=t)
        t2 = time.perf_counter()
        applied = sup.output(t, u, state.theta, state.theta_dot)
        t3 = time.perf_counter()
        sup.command_applied(t)
        sup.state_published(t)
        assert reason is None
        if stopping:
            times['stop: check + output'].append(t3 - t1)
        else:
            times['gate'].append(t1 - t0)
            times['check'].append(t2 - t1)
            times['output'].append(t3 - t2)
        t4 = time.perf_counter()
        state = plant.step(applied, period)
        times['plant step'].append(time.perf_counter() - t4)
    print(f'safety supervisor, {args.ticks} ticks of the paper move (elastic model, '
          f'{rig.control.rate_hz:g} Hz: period {period * 1e6:.0f} us)')
    for name, samples in times.items():
        print(f'  {name:22s} {percentiles(samples)}')
    following = np.array(times['check']) + np.array(times['output']) + np.array(times['gate'])
    print(f'  {"following: all three":22s} {percentiles(list(following))}   '
          f'= {np.median(following) / np.median(times["plant step"]):.2f} x the plant step, '
          f'{np.median(following) / period * 100:.1f} % of the period')
    print(f'  trips: {sup.fault_text()}')


if __name__ == '__main__':
    main()
