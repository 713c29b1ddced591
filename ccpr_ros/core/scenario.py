# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Scenario files and the headless closed loop: trajectory -> IK -> PD -> actuator -> plant.

A scenario YAML has three sections:

* ``scenario``: ``name``, ``model`` (paper | elastic), ``start`` and ``goal`` [m], ``move_start``
  and ``duration`` [s];
* ``parameters``: flat keys of ``ccpr.yaml`` overriding the rig for this scenario;
* ``sweep`` (optional): ``mode`` (grid | list) and ``parameters`` mapping flat keys to lists of
  values; each variant is one run and one summary row.

Everything is validated before anything runs, and an error names the file and the key.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import yaml

from ccpr_ros.core import kinematics, report
from ccpr_ros.core.config import check_value, parse_value, Rig, SPEC_BY_KEY
from ccpr_ros.core.control import feedforward_voltage
from ccpr_ros.core.disturbance import disturbance_from_rig
from ccpr_ros.core.errors import CcprError, ConfigError, ScenarioError
from ccpr_ros.core.simulation import simulate, simulate_batch
from ccpr_ros.core.trajectory import TrapezoidalMove

MODELS = ('paper', 'elastic')
SWEEP_MODES = ('grid', 'list')
_SCENARIO_KEYS = ('name', 'model', 'start', 'goal', 'move_start', 'duration')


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

    def variants(self) -> list[dict[str, Any]]:
        """The sweep's parameter sets (one empty set when there is no sweep)."""
        if not self.sweep:
            return [{}]
        keys = list(self.sweep)
        if self.sweep_mode == 'grid':
            combos: Iterable[tuple[Any, ...]] = itertools.product(*(self.sweep[k] for k in keys))
        else:
            combos = zip(*(self.sweep[k] for k in keys))
        return [dict(zip(keys, combo)) for combo in combos]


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
    unknown = sorted(set(doc) - {'scenario', 'parameters', 'sweep'})
    if unknown:
        raise ScenarioError(f'{source}: unknown section {unknown[0]!r}; valid sections: '
                            'scenario, parameters, sweep')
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
    sweep_doc = doc.get('sweep') or {}
    mode = sweep_doc.get('mode', 'grid') if isinstance(sweep_doc, Mapping) else None
    if mode not in SWEEP_MODES:
        raise ScenarioError(f'{source}: sweep.mode must be one of {list(SWEEP_MODES)}, '
                            f'got {mode!r}')
    sweep = _check_sweep(source, sweep_doc.get('parameters') or {}, mode)
    return Scenario(
        name=str(sc.get('name', Path(source).stem)), model=model,
        start=_vector(f'{source}: scenario.start', sc['start']),
        goal=_vector(f'{source}: scenario.goal', sc['goal']),
        move_start=_number(f'{source}: scenario.move_start', sc.get('move_start', 0.0), False),
        duration=_number(f'{source}: scenario.duration', sc['duration'], True),
        parameters=checked, sweep_mode=mode, sweep=sweep)


def _check_sweep(source: str, sweep: Any, mode: str) -> dict[str, list[Any]]:
    if not isinstance(sweep, Mapping):
        raise ScenarioError(f'{source}: sweep.parameters must map keys to lists of values')
    out: dict[str, list[Any]] = {}
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(f'{source}: sweep.parameters.{key} must be a non-empty list, '
                                f'got {values!r}')
        try:
            out[key] = [check_value(key, v) for v in values]
        except ConfigError as exc:
            raise ScenarioError(f'{source}: sweep: {exc}') from exc
    if mode == 'list' and len({len(v) for v in out.values()}) > 1:
        raise ScenarioError(f'{source}: sweep.mode list needs lists of equal length, got '
                            + ', '.join(f'{k}: {len(v)}' for k, v in out.items()))
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    :raises ScenarioError: if the file is missing, not YAML or invalid (naming the key).
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ScenarioError(f'cannot read scenario file {path}: {exc.strerror}') from exc
    except yaml.YAMLError as exc:
        raise ScenarioError(f'scenario file {path} is not valid YAML: {exc}') from exc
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
            fields[name] = yaml.safe_load(text)
            continue
        try:
            params[key] = parse_value(key, text)
        except ConfigError as exc:
            raise ScenarioError(f'--set {item!r}: {exc}') from exc
    doc = {'scenario': {**_scenario_fields(scenario), **fields}, 'parameters': params,
           'sweep': {'mode': scenario.sweep_mode, 'parameters': dict(scenario.sweep)}}
    return scenario_from_dict(doc, '--set')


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
# on them share one reference and one force grid in a sweep.
_REFERENCE_KEYS = ('trajectory.', 'control.rate_hz', 'geometry.', 'winch.radius')
_FORCE_KEYS = ('disturbance.', 'plant.step', 'control.rate_hz')


def _key(rig: Rig, prefixes: tuple[str, ...]) -> str:
    return repr([(k, np.asarray(v).tolist()) for k, v in sorted(rig.params.items())
                 if k.startswith(prefixes)])


def run_sweep(scenario: Scenario, rig: Rig, model: str | None = None, chunk: int = 100,
              progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Run every sweep variant; one row (variant values + scalar summary) per variant.

    Every variant's rig is validated before the first run. Variants run compiled and in
    parallel on all cores (:func:`simulate_batch`), ``chunk`` at a time so memory stays
    bounded; variants that change the control rate or the plant step run in groups of their
    own, and variants that share trajectory and disturbance parameters share one reference.
    ``progress`` is called with the number of variants finished after each chunk.
    """
    model = model or scenario.model
    variants = scenario.variants()
    rigs = [scenario_rig(scenario, rig, v) for v in variants]
    refs: dict[str, dict[str, np.ndarray]] = {}
    rows: list[tuple[int, dict[str, Any]]] = []
    groups: dict[tuple[float, float], list[int]] = {}
    for i, r in enumerate(rigs):
        groups.setdefault((r.control.rate_hz, r.plant.step), []).append(i)
    batches = [members[k:k + chunk] for members in groups.values()
               for k in range(0, len(members), chunk)]
    for batch in batches:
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
                             uff, force, scenario.start)
        for j, (i, ref) in enumerate(zip(batch, batch_refs)):
            summary = report.summarize(_timeseries(ref, sim, j))
            rows.append((i, {**{k: _scalar(v) for k, v in variants[i].items()},
                             **report.summary_row(summary)}))
        if progress is not None:
            progress(len(batch))
    return [row for _, row in sorted(rows, key=lambda item: item[0])]


def _scalar(value: Any) -> Any:
    arr = np.asarray(value)
    if arr.ndim and np.all(arr == arr.flat[0]):
        return float(arr.flat[0])
    return value.tolist() if isinstance(value, np.ndarray) else value


def sweep_key_values(text: str) -> tuple[str, list[Any]]:
    """Parse ``key=v1,v2,...`` of ``--sweep`` into a key and validated values."""
    key, sep, values = text.partition('=')
    key = key.strip()
    if not sep or key not in SPEC_BY_KEY:
        raise ScenarioError(f'--sweep {text!r}: expected key=v1,v2,... with a ccpr.yaml key')
    try:
        return key, [parse_value(key, v) for v in values.split(',') if v.strip()]
    except ConfigError as exc:
        raise ScenarioError(f'--sweep {text!r}: {exc}') from exc
