# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Scenario files and the headless closed loop: trajectory -> IK -> PD -> actuator -> plant.

A scenario YAML has these sections:

* ``scenario``: ``name``, ``model`` (paper | elastic), ``start`` and ``goal`` [m], ``move_start``
  and ``duration`` [s];
* ``parameters``: flat keys of ``ccpr.yaml`` overriding the rig for this scenario;
* ``sweep`` (optional): ``mode`` (grid | list) and ``parameters`` mapping flat keys to lists of
  values; each variant is one run and one summary row;
* ``montecarlo`` (optional, instead of ``sweep``): a seed, a number of samples and a
  distribution per flat key (:mod:`ccpr_ros.core.studies.montecarlo`).

Everything is validated before anything runs, and an error names the file and the key. The file
is read through :func:`ccpr_ros.core.rig.files.load_yaml_file` (a regular text file of at most
:data:`~ccpr_ros.core.rig.files.MAX_YAML_BYTES`).

A sweep runs in batches of variants (:func:`run_batch`, the compiled batch kernel on all cores
here, or one batch per task on a Dask cluster through :mod:`ccpr_ros.core.studies.cluster`);
:func:`stream_sweep` yields each batch's rows as it completes, so nothing holds all the rows.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.studies import report
from ccpr_ros.core.rig.config import check_value, parse_value, Rig, SPEC_BY_KEY
from ccpr_ros.core.control.pd import feedforward_voltage
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.rig.errors import CcprError, ConfigError, ScenarioError
from ccpr_ros.core.rig.files import load_yaml_file
from ccpr_ros.core.studies.montecarlo import montecarlo_from_dict, MonteCarloSpec
from ccpr_ros.core.studies.simulation import simulate, simulate_batch
from ccpr_ros.core.motion import TrapezoidalMove

MODELS = ('paper', 'elastic')
SWEEP_MODES = ('grid', 'list')
_SCENARIO_KEYS = ('name', 'model', 'start', 'goal', 'move_start', 'duration')
_SECTIONS = ('scenario', 'parameters', 'sweep', 'montecarlo')
#: Most variants one sweep may have: at a few ms a run, 1e7 variants take hours on a cluster.
MAX_VARIANTS = 10_000_000
#: Variants per batch (one simulate_batch call, one cluster task): about 0.6 MB each for the
#: paper's 4 s at 500 Hz, so a batch of 100 holds about 60 MB while it runs.
BATCH_SIZE = 100
#: metrics(timeseries, scenario, rig) -> extra scalar columns of a run's row.
Metrics = Callable[[Mapping[str, np.ndarray], 'Scenario', Rig], Mapping[str, float]]


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario: the move, the model and the rig overrides."""

    name: str
    model: str
    start: np.ndarray
    goal: np.ndarray
    move_start: float
    duration: float
    parameters: Mapping[str, Any]
    sweep_mode: str = 'grid'
    sweep: Mapping[str, Sequence[Any]] = dataclasses.field(default_factory=dict)
    montecarlo: MonteCarloSpec | None = None

    def variant_count(self) -> int:
        """Number of sweep variants (1 without a sweep; Monte-Carlo: its samples)."""
        if self.montecarlo is not None:
            return self.montecarlo.samples
        if not self.sweep:
            return 1
        lengths = [len(v) for v in self.sweep.values()]
        return math.prod(lengths) if self.sweep_mode == 'grid' else lengths[0]

    def iter_variants(self) -> Iterator[dict[str, Any]]:
        """The sweep's parameter sets, generated lazily (one empty set without a sweep).

        A Monte-Carlo scenario's samples need the rig: :func:`scenario_variants`.
        """
        if not self.sweep:
            yield {}
            return
        keys = list(self.sweep)
        if self.sweep_mode == 'grid':
            combos: Iterable[tuple[Any, ...]] = itertools.product(*(self.sweep[k] for k in keys))
        else:
            combos = zip(*(self.sweep[k] for k in keys))
        for combo in combos:
            yield dict(zip(keys, combo))

    def variants(self) -> list[dict[str, Any]]:
        """:meth:`iter_variants` as a list."""
        return list(self.iter_variants())


def _vector(where: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f'{where} must be [x, y, z] in metres, got {value!r}') from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(f'{where} must be [x, y, z] in metres (finite), got {value!r}')
    return arr


def _number(where: str, value: Any, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ScenarioError(f'{where} must be a finite number of seconds, got {value!r}')
    if value < 0 or (positive and value == 0):
        raise ScenarioError(f"{where} must be {'> 0' if positive else '>= 0'}, got {value}")
    return float(value)


def scenario_from_dict(doc: Mapping[str, Any], source: str = 'scenario') -> Scenario:
    """Validate a scenario document (the parsed YAML).

    :raises ScenarioError: naming ``source`` and the bad key.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get('scenario'), Mapping):
        raise ScenarioError(f"{source}: needs a 'scenario:' mapping with keys "
                            f"{', '.join(_SCENARIO_KEYS)}")
    unknown = sorted(set(map(str, doc)) - set(_SECTIONS))
    if unknown:
        raise ScenarioError(f'{source}: unknown section {unknown[0]!r}; valid sections: '
                            f"{', '.join(_SECTIONS)}")
    sc = doc['scenario']
    for key in sc:
        if key not in _SCENARIO_KEYS:
            raise ScenarioError(f'{source}: unknown key scenario.{key}; valid keys: '
                                f"{', '.join(_SCENARIO_KEYS)}")
    for key in ('model', 'start', 'goal', 'duration'):
        if key not in sc:
            raise ScenarioError(f'{source}: missing key scenario.{key}')
    model = sc['model']
    if model not in MODELS:
        raise ScenarioError(f'{source}: scenario.model must be one of {list(MODELS)}, '
                            f'got {model!r}')
    parameters = doc.get('parameters') or {}
    if not isinstance(parameters, Mapping):
        raise ScenarioError(f"{source}: 'parameters' must map ccpr.yaml keys to values")
    checked = {}
    for key, value in parameters.items():
        try:
            checked[key] = check_value(key, value)
        except ConfigError as exc:
            raise ScenarioError(f'{source}: parameters: {exc}') from exc
    mode, sweep = _sweep_section(source, doc)
    montecarlo = None
    if 'montecarlo' in doc:
        if sweep:
            raise ScenarioError(f'{source}: a scenario has a sweep: or a montecarlo: section, '
                                'not both')
        montecarlo = montecarlo_from_dict(doc['montecarlo'], source)
    return Scenario(
        name=str(sc.get('name', Path(source).stem)), model=model,
        start=_vector(f'{source}: scenario.start', sc['start']),
        goal=_vector(f'{source}: scenario.goal', sc['goal']),
        move_start=_number(f'{source}: scenario.move_start', sc.get('move_start', 0.0), False),
        duration=_number(f'{source}: scenario.duration', sc['duration'], True),
        parameters=checked, sweep_mode=mode, sweep=sweep, montecarlo=montecarlo)


_SWEEP_FORM = ("'sweep:' must be a mapping with 'parameters:' (ccpr.yaml keys to non-empty "
               "lists of values) and optionally 'mode: grid' or 'mode: list'")


def _sweep_section(source: str, doc: Mapping[str, Any]) -> tuple[str, dict[str, list[Any]]]:
    """The sweep mode and values; a ``sweep:`` that is present must be complete (a misspelt or
    missing ``parameters:`` would otherwise run one variant and exit 0)."""
    if 'sweep' not in doc:
        return 'grid', {}
    section = doc['sweep']
    if not isinstance(section, Mapping):
        raise ScenarioError(f'{source}: {_SWEEP_FORM}; got {section!r}')
    unknown = sorted(set(map(str, section)) - {'mode', 'parameters'})
    if unknown:
        raise ScenarioError(f'{source}: unknown key sweep.{unknown[0]}; {_SWEEP_FORM}')
    mode = section.get('mode', 'grid')
    if mode not in SWEEP_MODES:
        raise ScenarioError(f'{source}: sweep.mode must be one of {list(SWEEP_MODES)}, '
                            f'got {mode!r}')
    values = section.get('parameters')
    if not isinstance(values, Mapping) or not values:
        raise ScenarioError(f'{source}: {_SWEEP_FORM}; got parameters: {values!r}')
    return mode, check_sweep(source, values, mode)


def check_sweep(source: str, sweep: Mapping[str, Any], mode: str) -> dict[str, list[Any]]:
    """Validate sweep values: every key a ``ccpr.yaml`` key, every list non-empty and every
    value valid; ``list`` mode needs lists of one length; at most :data:`MAX_VARIANTS`.

    :raises ScenarioError: naming ``source`` and the bad key or value.
    """
    out: dict[str, list[Any]] = {}
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(f'{source}: sweep.parameters.{key} must be a non-empty list, '
                                f'got {values!r}')
        try:
            out[key] = [check_value(key, v) for v in values]
        except ConfigError as exc:
            raise ScenarioError(f'{source}: sweep: {exc}') from exc
    lengths = [len(v) for v in out.values()]
    if mode == 'list' and len(set(lengths)) > 1:
        raise ScenarioError(f'{source}: sweep.mode list needs lists of equal length, got '
                            + ', '.join(f'{k}: {len(v)}' for k, v in out.items()))
    count = math.prod(lengths) if mode == 'grid' else lengths[0]
    if count > MAX_VARIANTS:
        raise ScenarioError(f'{source}: the sweep has {count:,} variants, over the limit of '
                            f'{MAX_VARIANTS:,}; split it into several sweeps')
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    :raises ScenarioError: if the file is missing, not a regular text file, too large, not
        YAML or invalid (naming the key).
    """
    path = Path(path)
    doc = load_yaml_file(path, 'scenario file', error=ScenarioError)
    return scenario_from_dict(doc, str(path))


def apply_sets(scenario: Scenario, sets: Sequence[str]) -> Scenario:
    """Apply ``--set key=value`` overrides: ``scenario.<key>`` or a ``ccpr.yaml`` key.

    :raises ScenarioError: for a malformed item, an unknown key or a bad value.
    """
    fields: dict[str, Any] = {}
    params = dict(scenario.parameters)
    for item in sets:
        key, sep, text = item.partition('=')
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(f'--set {item!r}: expected key=value')
        if key.startswith('scenario.'):
            name = key[len('scenario.'):]
            if name not in _SCENARIO_KEYS:
                raise ScenarioError(f'--set {key}: unknown scenario key; valid: '
                                    + ', '.join(f'scenario.{k}' for k in _SCENARIO_KEYS))
            try:
                fields[name] = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ScenarioError(f'--set {item!r}: cannot parse {text!r}: {exc}') from None
            continue
        try:
            params[key] = parse_value(key, text)
        except ConfigError as exc:
            raise ScenarioError(f'--set {item!r}: {exc}') from exc
    doc = {'scenario': {**_scenario_fields(scenario), **fields}, 'parameters': params}
    out = scenario_from_dict(doc, '--set')
    return dataclasses.replace(out, sweep_mode=scenario.sweep_mode, sweep=scenario.sweep,
                               montecarlo=scenario.montecarlo)


def _scenario_fields(scenario: Scenario) -> dict[str, Any]:
    return {'name': scenario.name, 'model': scenario.model, 'start': scenario.start.tolist(),
            'goal': scenario.goal.tolist(), 'move_start': scenario.move_start,
            'duration': scenario.duration}


def scenario_rig(scenario: Scenario, rig: Rig, variant: Mapping[str, Any] | None = None) -> Rig:
    """The rig with the scenario's (and a sweep variant's) overrides applied and validated."""
    try:
        out = rig.replace({**scenario.parameters, **(variant or {})})
    except CcprError as exc:
        raise ScenarioError(f'scenario {scenario.name}: {exc}') from exc
    for name in ('start', 'goal'):
        reason = kinematics.workspace_violation(getattr(scenario, name), out)
        if reason is not None:
            raise ScenarioError(f'scenario {scenario.name}: scenario.{name} = '
                                f'{getattr(scenario, name).tolist()} is outside the workspace: '
                                f'{reason}')
    return out


@dataclasses.dataclass(frozen=True)
class ScenarioResult:
    """Outcome of one run: the time series (report.COLUMNS), its summary and the inputs."""

    timeseries: dict[str, np.ndarray]
    summary: dict[str, Any]
    rig: Rig
    scenario: Scenario
    fk_residual: np.ndarray


def reference(scenario: Scenario, rig: Rig) -> dict[str, np.ndarray]:
    """The reference at the control ticks: p, v, a and winch theta, theta_dot, theta_ddot."""
    move = TrapezoidalMove(scenario.start, scenario.goal, rig.trajectory.max_speed,
                           rig.trajectory.max_acceleration)
    ticks = int(round(scenario.duration * rig.control.rate_hz))
    t = np.arange(ticks + 1) * rig.control.period
    p, v, a = move.sample(t - scenario.move_start)
    theta, theta_dot, theta_ddot = kinematics.winch_reference(p, v, a, rig)
    return {'t': t, 'p': p, 'v': v, 'a': a,
            'theta': theta, 'theta_dot': theta_dot, 'theta_ddot': theta_ddot}


def _timeseries(ref: Mapping[str, np.ndarray], sim: Any, v: int | None = None
                ) -> dict[str, np.ndarray]:
    """Lay out a simulation (variant ``v`` of a batch, or a single run) as report.COLUMNS."""
    def pick(name: str) -> np.ndarray:
        arr = getattr(sim, name)
        return arr if v is None else arr[v]

    p, theta, u = pick('p'), pick('theta'), pick('u')
    sat, force, slack = pick('sat'), pick('force'), pick('slack')
    ts = {'t': ref['t']}
    for k, c in enumerate('xyz'):
        ts[f'{c}_ref'] = ref['p'][:, k]
        ts[c] = p[:, k]
    for i in range(4):
        ts[f'theta_ref_{i + 1}'] = ref['theta'][:, i]
        ts[f'theta_{i + 1}'] = theta[:, i]
        ts[f'u_{i + 1}'] = u[:, i]
        ts[f'sat_{i + 1}'] = sat[:, i].astype(float)
        ts[f'force_{i + 1}'] = force[:, i]
        ts[f'slack_{i + 1}'] = slack[:, i].astype(float)
    return ts


def _feedforward(rig: Rig, ref: Mapping[str, np.ndarray], model: str) -> np.ndarray | None:
    if not rig.control.feedforward:
        return None
    return feedforward_voltage(rig, ref['p'], ref['v'], ref['a'], model)


def run_scenario(scenario: Scenario, rig: Rig, model: str | None = None) -> ScenarioResult:
    """Run the closed loop of one scenario on ``rig`` (already including its overrides).

    :param model: overrides ``scenario.model``.
    """
    model = model or scenario.model
    ref = reference(scenario, rig)
    sim = simulate(rig, model, ref['t'], ref['theta'], ref['theta_dot'],
                   _feedforward(rig, ref, model), disturbance_from_rig(rig), scenario.start)
    ts = _timeseries(ref, sim)
    return ScenarioResult(timeseries=ts, summary=report.summarize(ts), rig=rig,
                          scenario=scenario, fk_residual=sim.fk_residual)


# Parameters that the reference trajectory and the external force depend on: variants that agree
# on them share one reference and one force grid in a batch.
_REFERENCE_KEYS = ('trajectory.', 'control.rate_hz', 'geometry.', 'winch.radius')
_FORCE_KEYS = ('disturbance.', 'plant.step', 'control.rate_hz')


def _key(rig: Rig, prefixes: tuple[str, ...]) -> str:
    return repr([(k, np.asarray(v).tolist()) for k, v in sorted(rig.params.items())
                 if k.startswith(prefixes)])


def scenario_variants(scenario: Scenario, rig: Rig
                      ) -> tuple[int, Callable[[], Iterator[dict[str, Any]]]]:
    """The number of variants and a function that returns a new iterator over them: the
    sweep's grid or list (generated lazily), or the Monte-Carlo samples (drawn once, from the
    scenario's rig)."""
    if scenario.montecarlo is not None:
        samples = scenario.montecarlo.draw(scenario_rig(scenario, rig))
        return len(samples), lambda: iter(samples)
    return scenario.variant_count(), scenario.iter_variants


def check_variants(scenario: Scenario, rig: Rig, variants: Iterable[Mapping[str, Any]],
                   progress: Callable[[int], None] | None = None) -> int:
    """Build (and drop) every variant's rig, so that a bad one stops the sweep before it starts.

    Cheap next to the runs themselves (doc/studies.md, "Sweeps").

    :returns: the number of variants.
    :raises ScenarioError: naming the variant (its index and values) and the bad key.
    """
    count = 0
    for count, variant in enumerate(variants, start=1):
        try:
            scenario_rig(scenario, rig, variant)
        except ScenarioError as exc:
            shown = ', '.join(f'{k}={_scalar(v)}' for k, v in variant.items())
            raise ScenarioError(f'variant {count - 1} ({shown}): {exc}') from None
        if progress is not None and count % 1000 == 0:
            progress(1000)
    if progress is not None and count % 1000:
        progress(count % 1000)
    return count


def run_batch(scenario: Scenario, rig: Rig, model: str | None, first: int,
              variants: Sequence[Mapping[str, Any]], parallel: bool = True,
              metrics: Metrics | None = None) -> list[dict[str, Any]]:
    """Run one batch of variants; one row per variant, in order.

    A row is ``{'variant': index, **summary}`` (:func:`ccpr_ros.core.studies.report.summary_row`, plus
    ``metrics`` if given); the variant's values are the caller's to add (it has them). The
    batch runs the compiled batch kernel (:func:`simulate_batch`) on all cores (``parallel``)
    or in this thread (one Dask task on one worker thread). Variants that change the control
    rate or the plant step run in groups of their own; variants that share trajectory and
    disturbance parameters share one reference and one force grid.

    :param first: index of ``variants[0]`` in the whole sweep.
    """
    model = model or scenario.model
    rigs = [scenario_rig(scenario, rig, v) for v in variants]
    rows: list[dict[str, Any]] = [{} for _ in rigs]
    groups: dict[tuple[float, float], list[int]] = {}
    for i, r in enumerate(rigs):
        groups.setdefault((r.control.rate_hz, r.plant.step), []).append(i)
    refs: dict[str, dict[str, np.ndarray]] = {}
    for batch in groups.values():
        ref_keys = [_key(rigs[i], _REFERENCE_KEYS) for i in batch]
        for i, key in zip(batch, ref_keys):
            if key not in refs:
                refs[key] = reference(scenario, rigs[i])
        batch_refs = [refs[key] for key in ref_keys]
        shared = len(set(ref_keys)) == 1
        theta = batch_refs[0]['theta'] if shared else np.stack([r['theta'] for r in batch_refs])
        dtheta = batch_refs[0]['theta_dot'] if shared else np.stack(
            [r['theta_dot'] for r in batch_refs])
        uffs = [_feedforward(rigs[i], ref, model) for i, ref in zip(batch, batch_refs)]
        uff = None if all(u is None for u in uffs) else np.stack(
            [np.zeros_like(ref['theta']) if u is None else u for u, ref in zip(uffs, batch_refs)])
        if len({_key(rigs[i], _FORCE_KEYS) for i in batch}) == 1:
            force: Any = disturbance_from_rig(rigs[batch[0]])
        else:
            force = [disturbance_from_rig(rigs[i]) for i in batch]
        sim = simulate_batch([rigs[i] for i in batch], model, batch_refs[0]['t'], theta, dtheta,
                             uff, force, scenario.start, parallel=parallel)
        for j, (i, ref) in enumerate(zip(batch, batch_refs)):
            ts = _timeseries(ref, sim, j)
            row: dict[str, Any] = {'variant': first + i,
                                   **report.summary_row(report.summarize(ts))}
            if metrics is not None:
                row.update(metrics(ts, scenario, rigs[i]))
            rows[i] = row
    return rows


def iter_batches(variants: Iterable[dict[str, Any]], size: int = BATCH_SIZE
                 ) -> Iterator[tuple[int, list[dict[str, Any]]]]:
    """Consecutive batches ``(index of the first variant, variants)`` of at most ``size``."""
    iterator = iter(variants)
    first = 0
    while True:
        batch = list(itertools.islice(iterator, size))
        if not batch:
            return
        yield first, batch
        first += len(batch)


def stream_sweep(scenario: Scenario, rig: Rig, model: str | None = None,
                 variants: Iterable[dict[str, Any]] | None = None, chunk: int = BATCH_SIZE,
                 client: Any = None, metrics: Metrics | None = None
                 ) -> Iterator[tuple[list[dict[str, Any]], list[dict[str, Any]]]]:
    """Run a sweep batch by batch and yield ``(variants, rows)`` of each batch as it completes.

    Locally (``client`` None) the batches run one after another, each on all cores. With a
    ``dask.distributed`` client each batch is one task (:func:`run_batch` in the worker's
    thread), a bounded number in flight (:func:`ccpr_ros.core.studies.cluster.map_batches`), and the
    batches arrive in the order they complete; a batch whose worker dies is run again by the
    scheduler. The rows are equal either way (the same compiled code on the same inputs).

    :param variants: default: :func:`scenario_variants`; validate them first
        (:func:`check_variants`).
    """
    if variants is None:
        variants = scenario_variants(scenario, rig)[1]()
    batches = iter_batches(variants, chunk)
    if client is None:
        for first, batch in batches:
            yield batch, run_batch(scenario, rig, model, first, batch, True, metrics)
        return
    from ccpr_ros.core.studies.cluster import map_batches
    yield from map_batches(client, run_batch, (scenario, rig, model), batches,
                           extra=(False, metrics))


def run_sweep(scenario: Scenario, rig: Rig, model: str | None = None, chunk: int = BATCH_SIZE,
              progress: Callable[[int], None] | None = None, client: Any = None,
              metrics: Metrics | None = None) -> list[dict[str, Any]]:
    """Every variant's row (its values, then the summary), in variant order.

    Validates every variant first (:func:`check_variants`), then :func:`stream_sweep`;
    ``progress`` is called with the number of variants finished after each batch. This holds
    every row in memory: a long sweep streams them to a file instead (``ccpr_scenario``).
    """
    _, variants = scenario_variants(scenario, rig)
    check_variants(scenario, rig, variants())
    rows: list[dict[str, Any]] = []
    for batch, batch_rows in stream_sweep(scenario, rig, model, variants(), chunk, client,
                                          metrics):
        rows.extend(variant_row(scenario, v, r) for v, r in zip(batch, batch_rows))
        if progress is not None:
            progress(len(batch))
    return sorted(rows, key=lambda row: row['variant'])


def variant_row(scenario: Scenario, variant: Mapping[str, Any],
                row: Mapping[str, Any]) -> dict[str, Any]:
    """A CSV row: the variant index, its parameter values, then the run's columns."""
    if scenario.montecarlo is not None:
        from ccpr_ros.core.studies.montecarlo import variant_columns
        values: dict[str, Any] = variant_columns(variant)
    else:
        values = {k: _scalar(v) for k, v in variant.items()}
    return {'variant': row['variant'], **values,
            **{k: v for k, v in row.items() if k != 'variant'}}


def _scalar(value: Any) -> Any:
    arr = np.asarray(value)
    if arr.ndim and np.all(arr == arr.flat[0]):
        return float(arr.flat[0])
    return value.tolist() if isinstance(value, np.ndarray) else value


def sweep_key_values(text: str) -> tuple[str, list[Any]]:
    """Parse ``key=v1,v2,...`` of ``--sweep`` into a key and validated values.

    :raises ScenarioError: for a missing ``=``, an unknown key, no value, an empty item
        (``1,,2``) or a bad value.
    """
    key, sep, values = text.partition('=')
    key = key.strip()
    if not sep or key not in SPEC_BY_KEY:
        raise ScenarioError(f'--sweep {text!r}: expected key=v1,v2,... with a ccpr.yaml key')
    items = [v.strip() for v in values.split(',')]
    if not any(items):
        raise ScenarioError(f'--sweep {text!r}: no values after {key}=; give key=v1,v2,...')
    if not all(items):
        raise ScenarioError(f'--sweep {text!r}: an empty value at position '
                            f'{items.index("") + 1}; give key=v1,v2,...')
    try:
        return key, [parse_value(key, v) for v in items]
    except ConfigError as exc:
        raise ScenarioError(f'--sweep {text!r}: {exc}') from exc
