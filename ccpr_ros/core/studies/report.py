# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Time series of a run: the CSV layout, the numeric summary and the paper's Figs. 6-8.

The same functions serve the headless scenario runner and the ROS demo (which rebuilds the time
series from its recording), so both produce the same files.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Mapping

import numpy as np

W = range(1, 5)
COLUMNS: tuple[str, ...] = (
    't', 'x_ref', 'y_ref', 'z_ref', 'x', 'y', 'z',
    *(f'theta_ref_{i}' for i in W), *(f'theta_{i}' for i in W), *(f'u_{i}' for i in W),
    *(f'sat_{i}' for i in W), *(f'force_{i}' for i in W), *(f'slack_{i}' for i in W),
)
_FLAGS = {f'{name}_{i}' for name in ('sat', 'slack') for i in W}
Timeseries = Mapping[str, np.ndarray]


def stack(ts: Timeseries, prefix: str) -> np.ndarray:
    """Columns ``prefix_1..prefix_4`` (or ``x, y, z`` for prefix ``p``) as an (N, k) array."""
    if prefix == 'p':
        return np.column_stack([ts[c] for c in 'xyz'])
    if prefix == 'p_ref':
        return np.column_stack([ts[f'{c}_ref'] for c in 'xyz'])
    return np.column_stack([ts[f'{prefix}_{i}'] for i in W])


def write_csv(ts: Timeseries, path: str | Path) -> Path:
    """Write exactly :data:`COLUMNS` (SI units; flags as 0/1) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack([np.asarray(ts[c], dtype=float) for c in COLUMNS])
    with path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(COLUMNS)
        for row in data:
            writer.writerow([str(int(v)) if c in _FLAGS else repr(float(v))
                             for c, v in zip(COLUMNS, row)])
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a time series written by :func:`write_csv`."""
    with Path(path).open(newline='') as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = np.array([[float(v) for v in row] for row in reader], dtype=float)
    rows = rows.reshape(-1, len(header))
    return {name: rows[:, k] for k, name in enumerate(header)}


def summarize(ts: Timeseries) -> dict[str, Any]:
    """Tracking errors, saturation, peak rope forces and slack time of a run.

    Durations use the sample spacing, so the fraction of time saturated is the fraction of
    control ticks at which the motor's control signal was clipped.
    """
    t = np.asarray(ts['t'], dtype=float)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    cart = stack(ts, 'p') - stack(ts, 'p_ref')
    cart_norm = np.linalg.norm(cart, axis=1)
    winch = stack(ts, 'theta') - stack(ts, 'theta_ref')
    sat = stack(ts, 'sat') > 0.5
    slack = stack(ts, 'slack') > 0.5
    force = stack(ts, 'force')
    duration = float(np.sum(dt))
    return {
        'duration': duration,
        'samples': int(len(t)),
        'cartesian_error_max': float(np.max(cart_norm)),
        'cartesian_error_rms': float(np.sqrt(np.mean(cart_norm ** 2))),
        'axis_error_max': np.max(np.abs(cart), axis=0),
        'axis_error_rms': np.sqrt(np.mean(cart ** 2, axis=0)),
        'winch_error_max': np.max(np.abs(winch), axis=0),
        'winch_error_rms': np.sqrt(np.mean(winch ** 2, axis=0)),
        'saturation_fraction': np.sum(sat * dt[:, None], axis=0) / duration,
        'first_saturation': np.array([float(t[np.argmax(sat[:, i])]) if sat[:, i].any()
                                      else float('nan') for i in range(4)]),
        'force_peak': np.max(np.abs(force), axis=0),
        'slack_time': float(np.sum(dt[np.any(slack, axis=1)])),
        'slack_time_per_rope': np.sum(slack * dt[:, None], axis=0),
        'final_error': float(cart_norm[-1]),
    }


def summary_row(summary: Mapping[str, Any]) -> dict[str, float]:
    """Flatten a summary to scalar columns (for the sweep CSV)."""
    row: dict[str, float] = {}
    for key, value in summary.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            row[key] = float(arr)
        else:
            names = 'xyz' if key.startswith('axis_') else [str(i) for i in W]
            for name, v in zip(names, arr):
                row[f'{key}_{name}'] = float(v)
    return row


def format_summary(summary: Mapping[str, Any]) -> str:
    """Human-readable summary, one quantity a line."""
    def vec(values: np.ndarray, unit: str, scale: float = 1.0, fmt: str = '.3g') -> str:
        return '  '.join(f'{i}: {v * scale:{fmt}}{unit}' for i, v in zip(W, values))

    ax = summary['axis_error_max'] * 1e3
    return '\n'.join([
        f"run: {summary['duration']:.3f} s, {summary['samples']} samples",
        f"carrier tracking error: max {summary['cartesian_error_max'] * 1e3:.3f} mm, "
        f"RMS {summary['cartesian_error_rms'] * 1e3:.3f} mm "
        f'(max per axis x {ax[0]:.3f}, y {ax[1]:.3f}, z {ax[2]:.3f} mm), '
        f"final {summary['final_error'] * 1e3:.3f} mm",
        f"winch tracking error max [mrad]: {vec(summary['winch_error_max'], '', 1e3)}",
        f"winch tracking error RMS [mrad]: {vec(summary['winch_error_rms'], '', 1e3)}",
        f"time saturated: {vec(summary['saturation_fraction'], ' %', 100.0, '.1f')}",
        f"peak rope force [N]: {vec(summary['force_peak'], '', 1.0, '.1f')}",
        f"time any rope is slack: {summary['slack_time']:.3f} s "
        f"(per rope: {vec(summary['slack_time_per_rope'], ' s', 1.0, '.3f')})",
    ])


def save_figures(ts: Timeseries, out_dir: str | Path, voltage_limit: float | None = None,
                 title: str = '') -> list[Path]:
    """Write PNG figures equivalent to the paper's Figs. 6-8 and return their paths.

    * ``fig6_tracking.png``: reference and actual carrier x, y, z (a) and winch angles (b);
    * ``fig7_deviation.png``: their deviations (actual - reference);
    * ``fig8_forces_controls.png``: rope forces F_i (a) and control signals u_i (b), with the
      voltage limit.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = ts['t']
    colors = ['tab:blue', 'tab:orange', 'tab:green', 'tab:red']
    paths = []

    fig, (ax_p, ax_q) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for k, c in enumerate('xyz'):
        ax_p.plot(t, ts[f'{c}_ref'], '--', color=colors[k], label=f'{c} reference')
        ax_p.plot(t, ts[c], color=colors[k], label=f'{c}')
    ax_p.set_ylabel('carrier position [m]')
    ax_p.set_title('a) carrier: reference (dashed) and actual')
    for i in W:
        ax_q.plot(t, ts[f'theta_ref_{i}'], '--', color=colors[i - 1])
        ax_q.plot(t, ts[f'theta_{i}'], color=colors[i - 1], label=f'theta_{i}')
    ax_q.set_ylabel('winch angle [rad]')
    ax_q.set_xlabel('t [s]')
    ax_q.set_title('b) winches: reference (dashed) and actual')
    for ax in (ax_p, ax_q):
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=3, fontsize=8)
    fig.suptitle(f'Fig. 6 {title}')
    paths.append(_save(fig, out / 'fig6_tracking.png'))

    fig, (ax_p, ax_q) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for k, c in enumerate('xyz'):
        ax_p.plot(t, (ts[c] - ts[f'{c}_ref']) * 1e3, color=colors[k], label=f'e_{c}')
    ax_p.set_ylabel('carrier deviation [mm]')
    ax_p.set_title('a) carrier deviation (actual - reference)')
    for i in W:
        ax_q.plot(t, (ts[f'theta_{i}'] - ts[f'theta_ref_{i}']) * 1e3, color=colors[i - 1],
                  label=f'e_theta_{i}')
    ax_q.set_ylabel('winch deviation [mrad]')
    ax_q.set_xlabel('t [s]')
    ax_q.set_title('b) winch deviation (actual - reference)')
    for ax in (ax_p, ax_q):
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=4, fontsize=8)
    fig.suptitle(f'Fig. 7 {title}')
    paths.append(_save(fig, out / 'fig7_deviation.png'))

    fig, (ax_f, ax_u) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i in W:
        ax_f.plot(t, ts[f'force_{i}'], color=colors[i - 1], label=f'F_{i}')
        ax_u.plot(t, ts[f'u_{i}'], color=colors[i - 1], label=f'u_{i}')
    if voltage_limit is not None:
        for sign in (1, -1):
            ax_u.axhline(sign * voltage_limit, color='k', ls=':', lw=1)
    ax_f.set_ylabel('rope force [N]')
    ax_f.set_title('a) rope forces acting on the winches')
    ax_u.set_ylabel('control signal u [V]')
    ax_u.set_xlabel('t [s]')
    ax_u.set_title('b) control signals (dotted: voltage limit)')
    for ax in (ax_f, ax_u):
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=4, fontsize=8)
    fig.suptitle(f'Fig. 8 {title}')
    paths.append(_save(fig, out / 'fig8_forces_controls.png'))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
