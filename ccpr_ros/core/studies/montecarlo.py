# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Monte-Carlo runs of a scenario: rig parameters drawn from distributions, with a seed.

A scenario's ``montecarlo:`` section::

    montecarlo:
      seed: 2026                 # same seed, same samples, same results (any batching)
      samples: 1000
      parameters:
        carrier.mass: {distribution: normal, mean: 5.0, std: 0.5}    # mean defaults to the rig's
        motor.torque_constant: {distribution: relative, percent: 10}  # uniform within +-10 %
        disturbance.wind.phases: {distribution: uniform, low: 0.0, high: 6.2832}
        control.kp: {distribution: relative, percent: 5, shared: false}

* ``normal``: ``mean`` (default: the rig's value) and ``std``;
* ``uniform``: ``low`` and ``high``;
* ``relative``: uniform within ``value (1 +- percent / 100)`` of the rig's value.

A per-element key (``control.kp``, ``disturbance.wind.amplitudes``) is drawn element by element
unless ``shared: true`` (one draw for every element: a relative draw then scales the whole list).
Only number keys of ``ccpr.yaml`` may be drawn. The samples are drawn all at once, in the order of
the section, from ``numpy.random.default_rng(seed)``, so they do not depend on how the runs are
split into batches or spread over workers. A drawn value that the rig refuses (a negative mass
from a wide normal) stops the run before it starts, naming the sample.

:func:`percentiles` and :func:`save_figure` report the distributions of the outcomes.
"""

from __future__ import annotations

import array
import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ccpr_ros.core.rig.config import Rig, SPEC_BY_KEY
from ccpr_ros.core.rig.errors import ScenarioError

DISTRIBUTIONS = {'normal': ('mean', 'std'), 'uniform': ('low', 'high'), 'relative': ('percent',)}
MAX_SAMPLES = 1_000_000
PERCENTILES = (5.0, 50.0, 95.0, 99.0)

#: Outcome columns reported (name in the run's row -> label, unit scale, unit).
OUTCOMES: dict[str, tuple[str, float, str]] = {
    'cartesian_error_max': ('max tracking error', 1e3, 'mm'),
    'cartesian_error_rms': ('RMS tracking error', 1e3, 'mm'),
    'saturation_time': ('time any motor saturates', 1.0, 's'),
    'slack_time': ('time any rope is slack', 1.0, 's'),
    'peak_tension': ('peak rope force', 1.0, 'N'),
}


@dataclasses.dataclass(frozen=True)
class ParameterDistribution:
    """How one flat ``ccpr.yaml`` key is drawn."""

    key: str
    distribution: str
    arguments: Mapping[str, Any]
    shared: bool = False


@dataclasses.dataclass(frozen=True)
class MonteCarloSpec:
    """A validated ``montecarlo:`` section."""

    seed: int
    samples: int
    parameters: tuple[ParameterDistribution, ...]

    def draw(self, rig: Rig) -> list[dict[str, Any]]:
        """The samples: one dict of drawn flat keys per run (floats, or arrays for list keys).

        :param rig: the rig with the scenario's overrides (its values are the ``relative``
            centres and the default ``normal`` means).
        """
        rng = np.random.default_rng(self.seed)
        columns: dict[str, np.ndarray] = {}
        for dist in self.parameters:
            base = np.asarray(rig.params[dist.key], dtype=float)
            elements = 1 if base.ndim == 0 else base.size
            width = 1 if dist.shared else elements
            args = dist.arguments
            if dist.distribution == 'normal':
                mean = base if args.get('mean') is None else np.asarray(args['mean'], float)
                if mean.ndim and mean.size != elements:
                    raise ScenarioError(f'montecarlo.parameters.{dist.key}.mean has '
                                        f'{mean.size} elements, the rig has {elements}')
                values = mean + args['std'] * rng.standard_normal((self.samples, width))
            elif dist.distribution == 'uniform':
                values = rng.uniform(args['low'], args['high'], (self.samples, width))
            else:
                spread = args['percent'] / 100.0
                values = base * (1.0 + spread * rng.uniform(-1.0, 1.0, (self.samples, width)))
            values = np.broadcast_to(values, (self.samples, elements)) if base.ndim else values
            columns[dist.key] = values.reshape(self.samples, -1) if base.ndim else values[:, 0]
        return [{key: (float(col[i]) if col.ndim == 1 else col[i].copy())
                 for key, col in columns.items()} for i in range(self.samples)]


def _positive_int(where: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ScenarioError(f'{where} must be an integer in [{low}, {high}], got {value!r}')
    return value


def _finite(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f'{where} must be a finite number, got {value!r}')
    return float(value)


def montecarlo_from_dict(doc: Any, source: str) -> MonteCarloSpec:
    """Validate a ``montecarlo:`` section.

    :raises ScenarioError: naming ``source``, the key and what would be valid.
    """
    where = f'{source}: montecarlo'
    if not isinstance(doc, Mapping):
        raise ScenarioError(f'{where} must be a mapping with seed, samples and parameters')
    unknown = sorted(set(doc) - {'seed', 'samples', 'parameters'})
    if unknown:
        raise ScenarioError(f'{where}: unknown key {unknown[0]!r}; valid keys: seed, samples, '
                            'parameters')
    for key in ('seed', 'samples', 'parameters'):
        if key not in doc:
            raise ScenarioError(f'{where}: missing key {key!r}')
    seed = _positive_int(f'{where}.seed', doc['seed'], 0, 2**63 - 1)
    samples = _positive_int(f'{where}.samples', doc['samples'], 1, MAX_SAMPLES)
    params = doc['parameters']
    if not isinstance(params, Mapping) or not params:
        raise ScenarioError(f'{where}.parameters must map ccpr.yaml keys to distributions, '
                            f'got {params!r}')
    out = []
    for key, entry in params.items():
        here = f'{where}.parameters.{key}'
        spec = SPEC_BY_KEY.get(key)
        if spec is None or spec.kind not in ('float', 'float_list'):
            numbers = sorted(k for k, s in SPEC_BY_KEY.items()
                             if s.kind in ('float', 'float_list'))
            raise ScenarioError(f'{here}: not a number key of ccpr.yaml; valid keys: '
                                f"{', '.join(numbers)}")
        if not isinstance(entry, Mapping) or entry.get('distribution') not in DISTRIBUTIONS:
            raise ScenarioError(f'{here} must be {{distribution: D, ...}} with D one of '
                                f'{list(DISTRIBUTIONS)}, got {entry!r}')
        name = entry['distribution']
        needed = DISTRIBUTIONS[name]
        allowed = set(needed) | {'distribution', 'shared'}
        extra = sorted(set(entry) - allowed)
        if extra:
            raise ScenarioError(f'{here}: unknown key {extra[0]!r} for a {name} distribution; '
                                f'valid keys: {", ".join(sorted(allowed))}')
        args: dict[str, Any] = {}
        for arg in needed:
            if arg == 'mean' and entry.get('mean') is None:
                args['mean'] = None  # the rig's value
                continue
            if arg not in entry:
                raise ScenarioError(f'{here}: a {name} distribution needs {arg!r}')
            if arg == 'mean' and isinstance(entry['mean'], (list, tuple)):
                if spec.kind == 'float':
                    raise ScenarioError(f'{here}.mean must be a number for a number key, got '
                                        f"{entry['mean']!r}")
                args['mean'] = [_finite(f'{here}.mean', v) for v in entry['mean']]
                continue
            args[arg] = _finite(f'{here}.{arg}', entry[arg])
        if name == 'normal' and args['std'] < 0:
            raise ScenarioError(f"{here}.std must be >= 0, got {args['std']}")
        if name == 'uniform' and not args['low'] <= args['high']:
            raise ScenarioError(f"{here}: low = {args['low']} must not exceed high = "
                                f"{args['high']}")
        if name == 'relative' and not 0.0 <= args['percent'] < 100.0:
            raise ScenarioError(f"{here}.percent must be in [0, 100), got {args['percent']}")
        shared = entry.get('shared', False)
        if not isinstance(shared, bool):
            raise ScenarioError(f'{here}.shared must be true or false, got {shared!r}')
        out.append(ParameterDistribution(key, name, args, shared))
    return MonteCarloSpec(seed=seed, samples=samples, parameters=tuple(out))


def variant_columns(variant: Mapping[str, Any]) -> dict[str, float]:
    """A drawn sample as CSV columns: ``key`` for a number, ``key[i]`` per list element."""
    out: dict[str, float] = {}
    for key, value in variant.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out[key] = float(arr)
        else:
            out.update({f'{key}[{i}]': float(v) for i, v in enumerate(arr)})
    return out


def outcome_columns(row: Mapping[str, float]) -> dict[str, float]:
    """The reported outcomes of one run's summary row (:data:`OUTCOMES`)."""
    motors = [row[f'saturation_fraction_{i}'] for i in range(1, 5)]
    forces = [row[f'force_peak_{i}'] for i in range(1, 5)]
    return {'cartesian_error_max': row['cartesian_error_max'],
            'cartesian_error_rms': row['cartesian_error_rms'],
            # saturation_fraction is of the run's duration; the worst motor's time [s].
            'saturation_time': max(motors) * row['duration'],
            'slack_time': row['slack_time'],
            'peak_tension': max(forces)}


def outcome_table() -> dict[str, array.array]:
    """Empty outcome columns (:data:`OUTCOMES`), 8 bytes a run each."""
    return {name: array.array('d') for name in OUTCOMES}


def collect(table: Mapping[str, array.array], row: Mapping[str, float]) -> None:
    """Append one run's outcomes (:func:`outcome_columns` of its summary row) to ``table``."""
    for name, value in outcome_columns(row).items():
        table[name].append(value)


def percentiles(columns: Mapping[str, Sequence[float]],
                levels: Sequence[float] = PERCENTILES) -> dict[str, dict[str, float]]:
    """Percentiles, mean, min and max of each outcome column over the runs (SI units)."""
    table = {}
    for name in OUTCOMES:
        values = np.asarray(columns[name], dtype=float)
        stats = {f'p{level:g}': float(np.percentile(values, level)) for level in levels}
        stats.update(mean=float(values.mean()), min=float(values.min()),
                     max=float(values.max()))
        table[name] = stats
    return table


def format_percentiles(table: Mapping[str, Mapping[str, float]], samples: int,
                       seed: int) -> str:
    """The percentile table as text, one outcome a line, in display units."""
    levels = [k for k in next(iter(table.values())) if k.startswith('p')]
    lines = [f'Monte-Carlo: {samples} runs, seed {seed}',
             f"{'outcome':28s}" + ''.join(f'{k:>10s}' for k in levels + ['mean', 'max'])]
    for name, (label, scale, unit) in OUTCOMES.items():
        stats = table[name]
        lines.append(f'{label + " [" + unit + "]":28s}'
                     + ''.join(f'{stats[k] * scale:10.3f}' for k in levels + ['mean', 'max']))
    return '\n'.join(lines)


def save_figure(columns: Mapping[str, Sequence[float]], path: str | Path,
                title: str = '') -> Path:
    """Histograms of the outcomes with their 5/50/95 % percentiles marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(OUTCOMES), figsize=(4 * len(OUTCOMES), 3.6))
    for ax, (name, (label, scale, unit)) in zip(axes, OUTCOMES.items()):
        values = np.asarray(columns[name], dtype=float) * scale
        ax.hist(values, bins=min(50, max(5, len(values) // 10)), color='tab:blue', alpha=0.8)
        for level, style in ((5, ':'), (50, '-'), (95, ':')):
            ax.axvline(np.percentile(values, level), color='k', ls=style, lw=1)
        ax.set_xlabel(f'{label} [{unit}]')
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel('runs')
    fig.suptitle(f'Monte-Carlo {title} (lines: 5, 50, 95 % percentiles)')
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
