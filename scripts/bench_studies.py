#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Speed and memory of the design-study tools, each against a baseline in the same run.

1. **Sweep, local vs Dask**: ``--variants`` runs of the paper's scenario (4 s, model ``paper``,
   a grid of carrier mass x position gain), streamed into a CSV as ``ccpr_scenario`` does,
   on this machine (the compiled batch kernel with ``prange`` on all cores) and on a Dask
   ``local:2`` cluster (2 worker processes, one thread each), back to back in ``--rounds``
   alternating rounds (a shared machine's load changes by the minute). Prints both
   wall times, the ratio (total and per round), the per-task overhead of the cluster (a no-op
   task's round trip), each worker's resident memory after the sweep, and the extrapolation
   to M machines of c cores.
2. **Workspace map**: the 1 cm map of the default box (4.4 million points) for each
   disturbance set, best of 3, and the peak resident memory of a fresh process that maps it.
3. **One-pose feasibility** (the planner's per-tick call): microseconds per
   ``is_wrench_feasible`` against ``tension_distribution`` (lstsq + SVD) on the same poses.

    .venv/bin/python scripts/bench_studies.py [--variants 100000] [--skip-sweep]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from ccpr_ros.core.model import statics, workspace
from ccpr_ros.core.studies.cluster import dask_client
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.studies.scenario import load_scenario, stream_sweep, variant_row

PAPER = Path(__file__).resolve().parents[1] / 'config' / 'scenarios' / 'paper.yaml'


def _sweep(n: int):
    masses = int(np.ceil(n / 100))
    return dataclasses.replace(load_scenario(PAPER), sweep={
        'carrier.mass': [float(m) for m in np.linspace(2.0, 20.0, masses)],
        'control.kp': [float(k) for k in np.linspace(300.0, 1500.0, 100)]})


def _run(scenario, rig, path: Path, client=None, limit: int | None = None) -> tuple[float, int]:
    """Wall time of the sweep streamed into ``path``, and the rows written."""
    start = time.perf_counter()
    written = 0
    variants = (v for i, v in enumerate(scenario.iter_variants()) if limit is None or i < limit)
    with path.open('w', newline='') as handle:
        writer = None
        for batch, rows in stream_sweep(scenario, rig, None, variants, 100, client):
            out = [variant_row(scenario, v, r) for v, r in zip(batch, rows)]
            if writer is None:
                writer = csv.DictWriter(handle, fieldnames=list(out[0]))
                writer.writeheader()
            writer.writerows(out)
            written += len(out)
            if written % 10_000 == 0:
                print(f'    {written} rows, {time.perf_counter() - start:.0f} s', flush=True)
    return time.perf_counter() - start, written


def _worker_rss(dask_worker=None) -> float:
    import psutil
    return psutil.Process().memory_info().rss / 2**20


def bench_sweep(n: int, rounds: int) -> None:
    rig = load_rig()
    scenario = _sweep(n)
    part = n // rounds
    print(f'\n1. sweep: {n} variants of the paper scenario (4 s, model paper), batches of 100, '
          f'in {rounds} rounds of {part} here then {part} on Dask local:2 (back to back, so '
          'a change of the machine\'s load hits both)')
    local = remote = 0.0
    ratios = []
    with tempfile.TemporaryDirectory() as tmp, dask_client('local:2') as client:
        _run(scenario, rig, Path(tmp) / 'warm.csv', limit=200)  # kernels loaded here
        _run(scenario, rig, Path(tmp) / 'warm2.csv', client, limit=400)  # and on the workers
        t0 = time.perf_counter()
        for _ in range(200):
            client.submit(int, 0, pure=False).result()
        task_ms = (time.perf_counter() - t0) / 200 * 1e3
        for k in range(rounds):
            a, _ = _run(scenario, rig, Path(tmp) / 'local.csv', limit=part)
            b, _ = _run(scenario, rig, Path(tmp) / 'dask.csv', client, limit=part)
            local += a
            remote += b
            ratios.append(b / a)
            print(f'    round {k + 1}: here {a:6.1f} s, Dask {b:6.1f} s, ratio {b / a:.3f}, '
                  f'load {os.getloadavg()[0]:.1f}', flush=True)
        rss = client.run(_worker_rss)
        same = sorted((Path(tmp) / 'local.csv').read_text().splitlines()) == \
            sorted((Path(tmp) / 'dask.csv').read_text().splitlines())
    rows = part * rounds
    print(f'  here (prange, 2 cores): {local:8.1f} s ({local / rows * 1e3:.2f} ms a variant)')
    print(f'  dask local:2 (2 processes x 1 thread): {remote:8.1f} s '
          f'({remote / rows * 1e3:.2f} ms a variant)')
    print(f'  ratio dask / here: total {remote / local:.3f}, per round median '
          f'{np.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})')
    print(f'  a no-op task round trip: {task_ms:.2f} ms; a batch of 100 variants: '
          f'{remote / (rows / 100) * 2e3:.0f} ms of worker time')
    print('  worker resident memory after the sweep [MB]: '
          + ', '.join(f'{v:.0f}' for v in rss.values()))
    print(f'  last round: the same CSV rows here and from Dask (in completion order '
          f'there), byte for byte: {same}')
    per_thread = rows / remote / 2  # variants/s of one worker thread (2 threads ran)
    print('  extrapolation (variants/s = M machines x c cores x '
          f'{per_thread:.0f} variants/s a core, one task per {100 / per_thread:.2f} s):')
    for machines, cores in ((1, 2), (4, 8), (16, 16), (64, 32)):
        threads = machines * cores
        # The scheduler handles a few thousand tasks/s; one task per 100 variants.
        tasks_per_s = threads * per_thread / 100
        print(f'    {machines:3d} x {cores:2d} cores: {threads * per_thread:9.0f} variants/s, '
              f'1e6 variants in {1e6 / (threads * per_thread) / 60:6.1f} min, '
              f'{tasks_per_s:6.0f} tasks/s at the scheduler')


def bench_workspace() -> None:
    rig = load_rig()
    x, y, z = workspace.grid_axes(rig, 0.01)
    print(f'\n2. workspace map, 1 cm over the box {rig.box.tolist()} m: '
          f'{x.size * y.size * z.size:,} points, {os.cpu_count()} cores')
    workspace.map_slab(rig, x[:2], y, z, np.zeros((1, 3)))  # compiled or loaded
    for name in ('none', 'wind', 'constant:0,100,0'):
        dist = workspace.parse_disturbance(name, rig)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            feasible, _ = workspace.feasibility_map(rig, x, y, z, dist)
            best = min(best, time.perf_counter() - t0)
        print(f'  {name:18s} {best:6.2f} s ({best / feasible.size * 1e9:5.0f} ns a point, '
              f'{len(dist.forces)} force(s)), {100 * feasible.mean():5.1f} % feasible')
    code = ('import numpy as np, psutil\n'
            'from ccpr_ros.core import workspace\nfrom ccpr_ros.core.rig.config import load_rig\n'
            'rig = load_rig()\nworkspace.map_slab(rig, np.zeros(1), np.zeros(1), -np.ones(1), '
            'np.zeros((1, 3)))\n'
            'before = psutil.Process().memory_info().rss\n'
            'x, y, z = workspace.grid_axes(rig, 0.01)\n'
            'f, m = workspace.feasibility_map(rig, x, y, z, workspace.parse_disturbance("wind", '
            'rig))\n'
            'after = psutil.Process().memory_info().rss\n'
            'print(before / 2**20, after / 2**20)\n')
    before, after = (float(v) for v in subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, check=True).stdout.split())
    print(f'  resident memory: {before:.0f} MB with the kernels loaded, {after:.0f} MB holding '
          f'the map (+{after - before:.0f} MB; the map itself is 5 bytes a point = '
          f'{x.size * y.size * z.size * 5 / 2**20:.0f} MB, the kernel allocates nothing more)')


def bench_one_pose(n: int = 20_000) -> None:
    rig = load_rig()
    rng = np.random.default_rng(1)
    points = rng.uniform([0.1, 0.1, -1.1], [2.9, 1.1, -0.1], (n, 3))
    force = statics.required_rope_force(np.zeros(3), np.array([100.0, 0.0, 0.0]), rig)
    statics.is_wrench_feasible(points[0], force, rig)
    pts = [tuple(p) for p in points]
    t0 = time.perf_counter()
    for p in pts:
        statics.is_wrench_feasible(p, force, rig)
    closed = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for p in points[:2000]:
        statics.tension_distribution(p, force, rig)
    lstsq = (time.perf_counter() - t0) / 2000 * 1e6
    print(f'\n3. one pose: is_wrench_feasible {closed:.1f} us a call; tension_distribution '
          f'(lstsq + SVD + 28 crossings in numpy) {lstsq:.0f} us: {lstsq / closed:.0f}x')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--variants', type=int, default=100_000)
    parser.add_argument('--rounds', type=int, default=10)
    parser.add_argument('--skip-sweep', action='store_true')
    args = parser.parse_args()
    print(f'load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores')
    bench_one_pose()
    bench_workspace()
    if not args.skip_sweep:
        bench_sweep(args.variants, args.rounds)
    print(f'\npeak resident memory of this process: '
          f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; load average '
          f'at the end: {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
