#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Speed of the compiled plant models and closed loop, against a solve_ivp baseline.

Prints, for both plant models:

* the cost of one RK4 step of the compiled kernel [us];
* the paper's scenario (4 s, 500 Hz PD, wind on) through :func:`simulate`: wall time and
  real-time factor;
* the same closed loop written as a researcher would: ``scipy.integrate.solve_ivp`` (RK45,
  rtol 1e-6) between the control ticks on the numpy right-hand side, and the speed ratio;
* a parameter sweep through :func:`simulate_batch` with numba ``prange`` against a
  multiprocessing pool of single runs (which is faster on this machine);
* resident memory (``resource.getrusage``).

Goals: RTF >= 200 at 500 Hz and >= 50x faster than solve_ivp. JIT compilation is excluded (one
warm-up call first; the kernels are cached on disk).

    .venv/bin/python scripts/bench_model.py [--variants 200] [--repeat 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import resource
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import load_rig, Rig
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.model.plants import (elastic_derivative_numpy, make_plant, pack_params,
                                        paper_derivative_numpy)
from ccpr_ros.core.studies.simulation import simulate, simulate_batch
from ccpr_ros.core.studies.scenario import load_scenario, reference, run_sweep

START = np.array([1.8, 0.3, -0.3])
MODELS = ('paper', 'elastic')


PAPER = Path(__file__).resolve().parents[1] / 'config' / 'scenarios' / 'paper.yaml'


def scenario(rig: Rig) -> dict[str, np.ndarray]:
    """The paper scenario's reference at the control ticks (what ccpr_scenario runs)."""
    ref = reference(load_scenario(PAPER), rig)
    return {**ref, 'dtheta': ref['theta_dot']}


def product_sweep(ivp_cpu_per_run: dict[str, float]) -> None:
    """1000 variants through the product path (run_sweep: references, batch, summaries)."""
    base = load_scenario(PAPER)
    grid = {'carrier.mass': [float(m) for m in np.linspace(2.0, 20.0, 10)],
            'motor.voltage_limit': [float(u) for u in np.linspace(18.0, 27.0, 10)],
            'control.kp': [float(k) for k in np.linspace(300.0, 1200.0, 10)]}
    rig = load_rig()
    for model in MODELS:
        sc = dataclasses.replace(base, model=model, sweep=grid)
        run_sweep(dataclasses.replace(sc, sweep={'carrier.mass': [5.0, 6.0]}), rig)  # JIT warm
        w0 = time.perf_counter()
        rows = run_sweep(sc, rig)
        wall = time.perf_counter() - w0
        ivp = ivp_cpu_per_run[model] * len(rows)
        print(f'  {model:8s} {len(rows)} variants (mass x U_max x kp) in {wall:6.2f} s wall '
              f'({wall / len(rows) * 1e3:5.2f} ms/variant); solve_ivp baseline '
              f'{ivp_cpu_per_run[model]:.2f} s/run x {len(rows)} = {ivp / 3600:.1f} h '
              f'(extrapolated) -> {ivp / wall:,.0f}x')


def best_of(fn, repeat: int) -> float:
    """Least wall time of ``repeat`` calls [s]."""
    return timed(fn, repeat)[0]


def timed(fn, repeat: int) -> tuple[float, float]:
    """Least wall time and least CPU time of this process over ``repeat`` calls [s].

    On a shared machine the CPU time is the fairer figure for single-threaded code.
    """
    wall = cpu = np.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def step_cost(rig: Rig, model: str, steps: int = 200_000) -> float:
    """CPU microseconds per RK4 step of the compiled kernel (winches turning, no input)."""
    plant = make_plant(model, rig)
    plant.reset(START)
    plant.set_state(theta_dot=np.array([1.0, -0.5, 0.3, -0.7]))
    grid = np.zeros((2 * steps + 1, 3))

    def run():
        K.integrate(plant.model, plant._y, plant._u, grid, 0, steps, plant.par, False,
                    plant._guess, plant._work, plant._force, plant._slack, plant._info,
                    plant._ws)

    run()
    return timed(run, 3)[1] / steps * 1e6


def solve_ivp_loop(rig: Rig, model: str, ref: dict[str, np.ndarray], start_y: np.ndarray
                   ) -> tuple[float, np.ndarray]:
    """The closed loop with solve_ivp between ticks; returns (wall time, carrier positions)."""
    pd = PdController.from_rig(rig)
    wind = disturbance_from_rig(rig)
    y = start_y.copy()
    guess = START.copy()
    out = np.zeros((ref['t'].size, 3))
    t0 = time.process_time()
    for k, tk in enumerate(ref['t']):
        if model == 'paper':
            out[k] = kinematics.forward_kinematics(y[:4], rig, guess=guess).position
            guess = out[k]
        else:
            out[k] = y[8:11]
        u, _ = pd.command(ref['theta'][k], ref['dtheta'][k], y[:4], y[4:8])
        if model == 'paper':
            def rhs(t, yy):
                return paper_derivative_numpy(yy, u, wind.force(t), rig, guess=guess)[0]
        else:
            def rhs(t, yy):
                return elastic_derivative_numpy(yy, u, wind.force(t), rig)[0]
        sol = solve_ivp(rhs, (tk, tk + rig.control.period), y, method='RK45', rtol=1e-6)
        y = sol.y[:, -1]
    return time.process_time() - t0, out


def start_state(rig: Rig, model: str, ref: dict[str, np.ndarray]) -> np.ndarray:
    """The closed loop's own rest state (what :func:`simulate` starts from)."""
    par = pack_params(rig)
    bias = par[K.I_KD:K.I_KD + 4] * ref['dtheta'][0]
    if model == 'paper':
        y = np.zeros(8)
        K.paper_rest(par, ref['theta'][0], bias, START, y, START.copy())
    else:
        y = np.zeros(14)
        K.elastic_rest(par, ref['theta'][0], bias, START, y)
    return y


def _pool_job(args):
    rig, model, ref = args
    sim = simulate(rig, model, ref['t'], ref['theta'], ref['dtheta'], None,
                   disturbance_from_rig(rig), START)
    return float(np.max(np.linalg.norm(sim.p - ref['p'], axis=1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--variants', type=int, default=200, help='sweep size')
    parser.add_argument('--repeat', type=int, default=5, help='timing repeats (best of)')
    args = parser.parse_args()

    rig = load_rig(overrides={'disturbance.wind.enabled': True})
    ref = scenario(rig)
    wind = disturbance_from_rig(rig)
    sim_time = float(ref['t'][-1])
    ticks = ref['t'].size
    nsub = int(round(rig.control.period / rig.plant.step))
    print(f'paper scenario: {sim_time:.1f} s, {rig.control.rate_hz:.0f} Hz PD ({ticks} ticks), '
          f'RK4 h = {rig.plant.step * 1e3:.2f} ms ({nsub} steps/tick), wind on')
    print(f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; times are CPU '
          f'seconds of this process (wall in brackets)')
    print(f'{"model":8s} {"us/RK4 step":>12s} {"sim [ms]":>16s} {"RTF":>6s} '
          f'{"solve_ivp [s]":>14s} {"RTF":>6s} {"speed-up":>9s} {"|dp| max [m]":>13s}')
    ivp_per_run = {}
    for model in MODELS:
        us = step_cost(rig, model)
        sim = simulate(rig, model, ref['t'], ref['theta'], ref['dtheta'], None, wind, START)

        def run(model=model):
            simulate(rig, model, ref['t'], ref['theta'], ref['dtheta'], None, wind, START)

        wall, cpu = timed(run, args.repeat)
        ivp_cpu, ivp_p = solve_ivp_loop(rig, model, ref, start_state(rig, model, ref))
        ivp_per_run[model] = ivp_cpu
        diff = np.max(np.abs(ivp_p - sim.p))
        print(f'{model:8s} {us:12.3f} {cpu * 1e3:7.2f} ({wall * 1e3:6.2f}) {sim_time / cpu:6.0f} '
              f'{ivp_cpu:14.2f} {sim_time / ivp_cpu:6.2f} {ivp_cpu / cpu:8.0f}x '
              f'{diff:13.2e}')
    print('  (|dp| max: solve_ivp vs compiled carrier path. The elastic 5 kg carrier flies on '
          'slack ropes under the 260 N wind,\n   a chaotic motion, so there the two differ by '
          'decimetres; the paper model agrees to rounding.)')

    print('\nPlant.step() per control tick from Python (what sim_plant calls; includes .state):')
    for model in MODELS:
        plant = make_plant(model, rig)
        hold = plant.reset(START)
        force = np.zeros(3)
        for _ in range(50):
            plant.step(hold, rig.control.period, force)

        def ticks_fn(plant=plant, hold=hold, force=force):
            for _ in range(2000):
                plant.step(hold, rig.control.period, force)

        _, cpu = timed(ticks_fn, 3)
        per_tick = cpu / 2000
        print(f'  {model:8s} {per_tick * 1e6:6.1f} us per {rig.control.period * 1e3:.0f} ms tick '
              f'({per_tick / rig.control.period * 100:.1f} % of one core at '
              f'{rig.control.rate_hz:.0f} Hz)')

    n = args.variants
    masses = np.linspace(3.0, 20.0, n)
    rigs = [rig.replace({'carrier.mass': float(m)}) for m in masses]
    print(f'\nsweep: {n} variants of carrier.mass, the same {sim_time:.0f} s scenario')
    for model in MODELS:
        simulate_batch(rigs[:2], model, ref['t'], ref['theta'], ref['dtheta'], None, wind,
                       START, record_every=ticks)  # warm-up (JIT)
        t_prange = best_of(lambda: simulate_batch(rigs, model, ref['t'], ref['theta'],
                                                  ref['dtheta'], None, wind, START,
                                                  record_every=10), 1)
        t_serial = best_of(lambda: simulate_batch(rigs, model, ref['t'], ref['theta'],
                                                  ref['dtheta'], None, wind, START,
                                                  record_every=10, parallel=False), 1)
        ctx = multiprocessing.get_context('forkserver')
        with ctx.Pool(2) as pool:
            pool.map(_pool_job, [(rigs[0], model, ref)] * 2)  # load the cached kernels
            t0 = time.perf_counter()
            pool.map(_pool_job, [(r, model, ref) for r in rigs], chunksize=8)
            t_pool = time.perf_counter() - t0
        print(f'  {model:8s} prange {t_prange:6.2f} s ({t_prange / n * 1e3:5.2f} ms/run)   '
              f'serial {t_serial:6.2f} s   multiprocessing pool(2) {t_pool:6.2f} s   '
              f'-> {"prange" if t_prange < t_pool else "pool"} is faster (wall times)')

    print('\nproduct sweep (ccpr_scenario --sweep path), the paper scenario, goal <= 10 s, '
          '>= 50x solve_ivp:')
    product_sweep(ivp_per_run)

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f'\nresident memory (max RSS of this process): {rss:.0f} MiB')


if __name__ == '__main__':
    main()
