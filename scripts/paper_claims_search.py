#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A scored search over the assumed parameters for a set that meets the paper's four statements.

The paper's experiment (section III, Figs. 6-8) states, for its move under its wind:

1. motor 1 is saturated from the start to the end of the move;
2. motors 2-4 never saturate;
3. the tracking is "very good";
4. the carrier oscillates in x, y and z at the end of the task.

The paper gives none of the numbers behind them, so every one of these is a claim about the
assumed values of ``config/ccpr.yaml``. This script draws those assumed values within plausible
catalogue ranges, runs the paper's scenario (model ``paper``) for each draw with the compiled
batch kernel, scores each run against the four statements and refines around the best:

* round 0: ``--samples`` draws, uniform (log-uniform for gains and motor constants) in RANGES;
* rounds 1..``--rounds``: ``--samples`` perturbations of the best 5 % (normal, 10 % of each
  range), clipped to the ranges.

Thresholds (what "met" means here; the paper states none):

* S1: motor 1 saturated during >= 90 % of the move, in one interval (``sat1_cover``,
  ``sat1_intervals``);
* S2: motors 2-4 saturated 0 % of the run (``sat234``);
* S3: "very good tracking": the Cartesian error never above 20 mm, 2 % of the 1.04 m path
  (``err_max``);
* S4: in the last second (from 0.25 s after the move), each axis's deviation from its
  reference has a 1.5-5 Hz component (the wind's 2 and 4 Hz) of at least 0.05 mm
  (``osc_x``, ``osc_y``, ``osc_z``), half the 0.11 mm that x shows with the shipped values.

Score (0 when all four are met; each term is about 1 for a clear miss): ``(0.9 - cover)+ / 0.1
+ 0.5 (intervals - 1) + 100 sat234 + (err_max - 20 mm)+ / 20 mm + sum_axes log10(0.05 mm /
osc)+``.

Writes ``--out``/search.csv (every run), best.txt (the best sets) and tradeoff.png (motor 1's
saturation cover against the tracking error, coloured by the other two statements). Re-run it
whenever the plant model changes; its numbers are doc/model.md's.

    .venv/bin/python scripts/paper_claims_search.py --samples 4000 --rounds 3 --out out/claims
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
from pathlib import Path
import sys
import time
from typing import Any, Mapping

import numpy as np

from ccpr_ros.core.rig.config import load_rig, Rig
from ccpr_ros.core.studies.scenario import load_scenario, run_sweep, Scenario
from ccpr_ros.core.motion import TrapezoidalMove

PAPER = Path(__file__).resolve().parents[1] / 'config' / 'scenarios' / 'paper.yaml'

# name: (ccpr.yaml key, low, high, log-uniform, per winch). Plausible catalogue ranges for a
# ~200 W brushed DC motor on a 24-30 V drive, the paper's 0.417 m/s path with a 0.1-0.5 s ramp,
# and PD gains from soft to the stiffest the 2 ms loop takes well (w_n up to ~180 rad/s).
RANGES: dict[str, tuple[str, float, float, bool, bool]] = {
    'u_max': ('motor.voltage_limit', 18.0, 30.0, False, False),
    'accel': ('trajectory.max_acceleration', 0.834, 4.17, True, False),
    'kp': ('control.kp', 200.0, 2000.0, True, True),
    'kd': ('control.kd', 3.0, 40.0, True, True),
    'r_a': ('motor.armature_resistance', 0.15, 1.5, True, False),
    'k_t': ('motor.torque_constant', 0.03, 0.12, True, False),  # = k_e (SI)
    'j_m': ('motor.rotor_inertia', 5e-5, 4e-4, True, False),
}
THRESHOLDS = {'cover': 0.9, 'err_max': 0.020, 'osc': 5e-5}


def _oscillation(signal: np.ndarray, t: np.ndarray, f_low: float = 1.5,
                 f_high: float = 5.0) -> float:
    """Amplitude of the f_low..f_high Hz part of a detrended signal (Hann-windowed FFT)."""
    if len(t) < 16:
        return 0.0
    detrended = signal - np.polyval(np.polyfit(t - t[0], signal, 3), t - t[0])
    spectrum = np.fft.rfft(detrended * np.hanning(len(t)))
    freqs = np.fft.rfftfreq(len(t), t[1] - t[0])
    band = (freqs >= f_low) & (freqs <= f_high)
    return float(4.0 * np.max(np.abs(spectrum[band])) / len(t))


def claims_metrics(ts: Mapping[str, np.ndarray], scenario: Scenario, rig: Rig
                   ) -> dict[str, float]:
    """The four statements' measures of one run (module docstring)."""
    move = TrapezoidalMove(scenario.start, scenario.goal, rig.trajectory.max_speed,
                           rig.trajectory.max_acceleration)
    t = ts['t']
    t0, t1 = scenario.move_start, scenario.move_start + move.duration
    in_move = (t >= t0) & (t <= t1)
    sat1 = ts['sat_1'] > 0.5
    edges = np.diff(np.r_[0, sat1[in_move].astype(int), 0])
    tail = t >= t1 + 0.25
    out = {'move_end': t1,
           'sat1_cover': float(sat1[in_move].mean()),
           'sat1_intervals': float(np.sum(edges == 1)),
           'sat1_first': float(t[in_move][np.argmax(sat1[in_move])] - t0) if sat1.any()
           else float('nan'),
           'sat234': float(max((ts[f'sat_{i}'] > 0.5).mean() for i in (2, 3, 4)))}
    for c in 'xyz':
        out[f'osc_{c}'] = _oscillation(ts[c][tail] - ts[f'{c}_ref'][tail], t[tail])
    return out


def score(row: Mapping[str, float]) -> tuple[float, dict[str, bool]]:
    """The search score (0: all four statements met) and which statements are met."""
    osc = [row[f'osc_{c}'] for c in 'xyz']
    met = {'S1': row['sat1_cover'] >= THRESHOLDS['cover'] and row['sat1_intervals'] == 1,
           'S2': row['sat234'] == 0.0,
           'S3': row['cartesian_error_max'] <= THRESHOLDS['err_max'],
           'S4': min(osc) >= THRESHOLDS['osc']}
    value = (max(0.0, THRESHOLDS['cover'] - row['sat1_cover']) / 0.1
             + 0.5 * max(0.0, row['sat1_intervals'] - 1)
             + 100.0 * row['sat234']
             + max(0.0, row['cartesian_error_max'] - THRESHOLDS['err_max'])
             / THRESHOLDS['err_max']
             + sum(max(0.0, np.log10(THRESHOLDS['osc'] / max(o, 1e-12))) for o in osc))
    return float(value), met


def _to_unit(name: str, value: np.ndarray) -> np.ndarray:
    _, low, high, log, _ = RANGES[name]
    if log:
        return (np.log(value) - np.log(low)) / (np.log(high) - np.log(low))
    return (value - low) / (high - low)


def _from_unit(name: str, unit: np.ndarray) -> np.ndarray:
    _, low, high, log, _ = RANGES[name]
    unit = np.clip(unit, 0.0, 1.0)
    if log:
        return np.exp(np.log(low) + unit * (np.log(high) - np.log(low)))
    return low + unit * (high - low)


def _dims() -> list[tuple[str, int]]:
    return [(name, i) for name, spec in RANGES.items() for i in range(4 if spec[4] else 1)]


def _variants(unit: np.ndarray) -> dict[str, list[Any]]:
    """Unit-cube samples (N, dims) -> the sweep's list-mode values."""
    columns: dict[str, list[Any]] = {}
    dims = _dims()
    for name, spec in RANGES.items():
        idx = [k for k, (n, _) in enumerate(dims) if n == name]
        values = _from_unit(name, unit[:, idx])
        key = spec[0]
        columns[key] = [v.copy() for v in values] if spec[4] else [float(v[0]) for v in values]
    columns['motor.back_emf_constant'] = list(columns['motor.torque_constant'])
    return columns


def run_round(scenario: Scenario, rig: Rig, unit: np.ndarray, client: Any = None
              ) -> list[dict[str, Any]]:
    sweep = _variants(unit)
    sc = dataclasses.replace(scenario, sweep=sweep, sweep_mode='list')
    rows = run_sweep(sc, rig, metrics=claims_metrics, client=client)
    for row, u in zip(rows, unit):
        row['score'], met = score(row)
        row.update({k: float(v) for k, v in met.items()})
        row['_unit'] = u
    return rows


def _flat(row: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in row.items():
        if key == '_unit':
            continue
        if isinstance(value, (list, np.ndarray)):
            for i, v in enumerate(value):
                out[f'{key}[{i}]'] = float(v)
        else:
            out[key] = value
    return out


def describe(row: Mapping[str, Any]) -> str:
    kp = np.atleast_1d(row['control.kp'])
    kd = np.atleast_1d(row['control.kd'])
    met = ''.join(s if row[s] else '-' for s in ('S1', 'S2', 'S3', 'S4'))
    return (f"score {row['score']:7.3f} [{met}]  U_max {row['motor.voltage_limit']:5.2f} V, "
            f"a {row['trajectory.max_acceleration']:5.2f} m/s2, kp "
            f"{np.array2string(np.asarray(kp), precision=0, separator=',')}, kd "
            f"{np.array2string(np.asarray(kd), precision=1, separator=',')}, R_a "
            f"{row['motor.armature_resistance']:.3f} ohm, k_t=k_e "
            f"{row['motor.torque_constant']:.4f}, J_m {row['motor.rotor_inertia']:.2e} | "
            f"motor 1 {100 * row['sat1_cover']:5.1f} % of the move in "
            f"{row['sat1_intervals']:.0f} interval(s) from {row['sat1_first']:.3f} s, "
            f"motors 2-4 {100 * row['sat234']:.1f} %, error max "
            f"{1e3 * row['cartesian_error_max']:.1f} mm (RMS "
            f"{1e3 * row['cartesian_error_rms']:.1f}), end oscillation x/y/z "
            f"{1e3 * row['osc_x']:.3f}/{1e3 * row['osc_y']:.3f}/{1e3 * row['osc_z']:.3f} mm")


def tradeoff_figure(rows: list[dict[str, Any]], shipped: dict[str, Any], path: Path) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cover = np.array([r['sat1_cover'] for r in rows]) * 100
    err = np.array([r['cartesian_error_max'] for r in rows]) * 1e3
    both = np.array([bool(r['S2']) and bool(r['S4']) for r in rows])
    s2 = np.array([bool(r['S2']) for r in rows])
    fig, ax = plt.subplots(figsize=(9, 6))
    ax.scatter(cover[~s2], err[~s2], s=3, c='lightgray', label='motors 2-4 saturate (S2 fails)')
    ax.scatter(cover[s2 & ~both], err[s2 & ~both], s=4, c='tab:blue',
               label='S2 met, end oscillation in x, y, z too small (S4 fails)')
    ax.scatter(cover[both], err[both], s=6, c='tab:green', label='S2 and S4 met')
    # Pareto front of the S2-and-S4 runs: the least error for at least this cover.
    order = np.argsort(-cover[both])
    front_c, front_e, best = [], [], np.inf
    for c, e in zip(cover[both][order], err[both][order]):
        if e < best:
            best = e
            front_c.append(c)
            front_e.append(e)
    ax.plot(front_c, front_e, 'g-', lw=1.5, label='front (S2, S4 met)')
    ax.plot(100 * shipped['sat1_cover'], 1e3 * shipped['cartesian_error_max'], 'r*', ms=14,
            label='shipped config/ccpr.yaml')
    ax.axvline(100 * THRESHOLDS['cover'], color='k', ls=':', lw=1)
    ax.axhline(1e3 * THRESHOLDS['err_max'], color='k', ls=':', lw=1)
    ax.fill_between([100 * THRESHOLDS['cover'], 100], 0, 1e3 * THRESHOLDS['err_max'],
                    color='gold', alpha=0.2, label='S1 cover and S3 met')
    ax.set_xlabel('motor 1 saturated, share of the move [%]')
    ax.set_ylabel('max tracking error [mm]')
    ax.set_yscale('log')
    ax.set_xlim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='upper left')
    ax.set_title("the paper's statements: motor 1 saturated all move vs. very good tracking")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--samples', type=int, default=4000, help='runs per round')
    parser.add_argument('--rounds', type=int, default=3, help='refinement rounds after round 0')
    parser.add_argument('--seed', type=int, default=2026)
    parser.add_argument('--dask', help='local:N or a scheduler address')
    parser.add_argument('--out', default='out/claims')
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(PAPER)
    # The search runs the path acceleration up to 4.17 m/s^2 (a 0.1 s ramp): the rig's hard
    # limit and its stop's deceleration are raised to that for the study (the paper has none).
    top = RANGES['accel'][2]
    rig = load_rig().replace({'limits.max_acceleration': top,
                              'safety.braking_deceleration': top})
    rng = np.random.default_rng(args.seed)
    n_dims = len(_dims())
    client_cm = None
    client = None
    if args.dask:
        from ccpr_ros.core.studies.cluster import dask_client
        client_cm = dask_client(args.dask)
        client = client_cm.__enter__()
    start = time.perf_counter()
    try:
        shipped = run_sweep(dataclasses.replace(scenario, sweep={'carrier.mass': [5.0]}), rig,
                            metrics=claims_metrics)[0]
        shipped['score'], met = score(shipped)
        shipped.update({k: float(v) for k, v in met.items()})
        for key in ('motor.voltage_limit', 'trajectory.max_acceleration',
                    'motor.armature_resistance', 'motor.torque_constant',
                    'motor.rotor_inertia'):
            shipped[key] = float(rig.params[key])
        shipped['control.kp'] = rig.control.kp
        shipped['control.kd'] = rig.control.kd
        print('shipped: ' + describe(shipped), flush=True)
        rows = run_round(scenario, rig, rng.uniform(0, 1, (args.samples, n_dims)), client)
        print(f'round 0: {len(rows)} runs, best {min(r["score"] for r in rows):.3f}', flush=True)
        for k in range(1, args.rounds + 1):
            elite = sorted(rows, key=lambda r: r['score'])[:max(10, len(rows) // 20)]
            parents = np.array([elite[i]['_unit'] for i in
                                rng.integers(0, len(elite), args.samples)])
            children = np.clip(parents + rng.normal(0, 0.1 / k, parents.shape), 0, 1)
            rows += run_round(scenario, rig, children, client)
            print(f'round {k}: {len(rows)} runs, best {min(r["score"] for r in rows):.3f}',
                  flush=True)
    finally:
        if client_cm is not None:
            client_cm.__exit__(None, None, None)
    elapsed = time.perf_counter() - start
    rows.sort(key=lambda r: r['score'])
    flat = [_flat(r) for r in rows]
    with (out / 'search.csv').open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
    lines = [f'{len(rows)} runs in {elapsed:.0f} s ({elapsed / len(rows) * 1e3:.2f} ms a run)',
             'shipped: ' + describe(shipped), 'best sets:']
    lines += [describe(r) for r in rows[:10]]
    counts = {s: sum(bool(r[s]) for r in rows) for s in ('S1', 'S2', 'S3', 'S4')}
    lines.append('runs meeting each statement: ' + ', '.join(f'{s} {n}' for s, n in
                                                             counts.items()))
    for combo in (('S1', 'S2'), ('S1', 'S3'), ('S1', 'S2', 'S3'), ('S2', 'S3', 'S4'),
                  ('S1', 'S2', 'S4'), ('S1', 'S2', 'S3', 'S4')):
        n = sum(all(bool(r[s]) for s in combo) for r in rows)
        lines.append(f"  {' + '.join(combo)}: {n}")
    s1s2 = [r for r in rows if r['S1'] and r['S2']]
    if s1s2:
        best = min(s1s2, key=lambda r: r['cartesian_error_max'])
        lines.append('least error with S1 and S2 met: ' + describe(best))
    s2s3 = [r for r in rows if r['S2'] and r['S3']]
    if s2s3:
        best = max(s2s3, key=lambda r: r['sat1_cover'])
        lines.append('most motor-1 cover with S2 and S3 met: ' + describe(best))
    text = '\n'.join(lines)
    (out / 'best.txt').write_text(text + '\n')
    print(text)
    print('wrote', tradeoff_figure(rows, shipped, out / 'tradeoff.png'), out / 'search.csv')
    return 0


if __name__ == '__main__':
    sys.exit(main())
