# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Monte-Carlo: the draws follow their distributions, runs are reproducible from the seed and
independent of the batching, and the CLI reports percentiles and a figure."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ccpr_ros.core.studies import montecarlo
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.studies.scenario import apply_sets, load_scenario, run_sweep, scenario_rig
from ccpr_ros.tools.scenario import main as scenario_main
from tests import REPO_ROOT  # noqa: E402

SCENARIOS = REPO_ROOT / 'config' / 'scenarios'
MC = SCENARIOS / 'paper_montecarlo.yaml'


@pytest.fixture(scope='module')
def rig():
    return load_rig()


def _spec(parameters, samples=20_000, seed=1):
    return montecarlo.montecarlo_from_dict({'seed': seed, 'samples': samples,
                                            'parameters': parameters}, 'test')


def test_draws_follow_their_distributions(rig):
    spec = _spec({
        'carrier.mass': {'distribution': 'normal', 'mean': 5.0, 'std': 0.5},
        'gravity': {'distribution': 'normal', 'std': 0.1},  # mean: the rig's 9.81
        'motor.torque_constant': {'distribution': 'relative', 'percent': 10},
        'disturbance.wind.phases': {'distribution': 'uniform', 'low': 0.0, 'high': 6.0},
        'control.kp': {'distribution': 'relative', 'percent': 5, 'shared': True},
        'control.kd': {'distribution': 'relative', 'percent': 5},
    })
    draws = spec.draw(rig)
    n = len(draws)
    mass = np.array([d['carrier.mass'] for d in draws])
    # Sample mean within 4 standard errors; sample std within 4 % (n = 20,000).
    assert abs(mass.mean() - 5.0) < 4 * 0.5 / np.sqrt(n)
    assert abs(mass.std() - 0.5) < 0.02
    gravity = np.array([d['gravity'] for d in draws])
    assert abs(gravity.mean() - 9.81) < 4 * 0.1 / np.sqrt(n)
    kt = np.array([d['motor.torque_constant'] for d in draws])
    assert kt.min() >= 0.06 * 0.9 and kt.max() <= 0.06 * 1.1
    assert abs(kt.mean() - 0.06) < 4 * (0.006 / np.sqrt(3)) / np.sqrt(n)  # uniform: a/sqrt(3)
    phases = np.array([d['disturbance.wind.phases'] for d in draws])
    assert phases.shape == (n, 2) and phases.min() >= 0 and phases.max() <= 6.0
    assert abs(np.corrcoef(phases.T)[0, 1]) < 0.05  # each sine's phase drawn on its own
    kp = np.array([d['control.kp'] for d in draws])
    assert np.all(kp == kp[:, :1])  # shared: one factor for all four winches
    kd = np.array([d['control.kd'] for d in draws])
    assert np.all(np.ptp(kd, axis=1) > 0)  # per winch
    assert kd.min() >= 10 * 0.95 and kd.max() <= 10 * 1.05


def test_same_seed_same_draws_other_seed_other_draws(rig):
    params = {'carrier.mass': {'distribution': 'uniform', 'low': 2.0, 'high': 8.0}}
    a = _spec(params, 100, seed=7).draw(rig)
    b = _spec(params, 100, seed=7).draw(rig)
    c = _spec(params, 100, seed=8).draw(rig)
    assert a == b
    assert a != c


def test_montecarlo_run_is_reproducible_from_its_seed_whatever_the_batching(rig):
    scenario = apply_sets(load_scenario(MC), ['scenario.duration=1.0'])
    scenario = dataclasses.replace(
        scenario, montecarlo=dataclasses.replace(scenario.montecarlo, samples=24))
    first = run_sweep(scenario, rig, chunk=5)
    again = run_sweep(scenario, rig, chunk=24)
    np.testing.assert_equal(first, again)  # bit for bit (NaN = NaN), in another batching
    other = run_sweep(dataclasses.replace(
        scenario, montecarlo=dataclasses.replace(scenario.montecarlo, seed=99)), rig, chunk=24)
    assert [r['cartesian_error_max'] for r in other] != [r['cartesian_error_max'] for r in first]
    # Each row is the run of its drawn rig: rerun sample 17 alone.
    drawn = scenario.montecarlo.draw(scenario_rig(scenario, rig))[17]
    row17 = run_sweep(dataclasses.replace(scenario, montecarlo=None,
                                          sweep={k: [v] for k, v in drawn.items()},
                                          sweep_mode='list'), rig)[0]
    assert row17['cartesian_error_max'] == first[17]['cartesian_error_max']
    assert first[17]['carrier.mass'] == drawn['carrier.mass']
    assert first[17]['disturbance.wind.phases[1]'] == drawn['disturbance.wind.phases'][1]


def test_cli_reports_percentiles_and_a_figure(tmp_path, capsys):
    out = tmp_path / 'mc'
    args = [str(MC), '--samples', '40', '--seed', '5', '--set', 'scenario.duration=1.0',
            '--out', str(out)]
    assert scenario_main(args) == 0
    printed = capsys.readouterr().out
    assert 'Monte-Carlo: 40 runs, seed 5' in printed
    with (out / 'montecarlo.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 40
    errors = np.array([float(r['cartesian_error_max']) for r in rows])
    summary = (out / 'montecarlo_summary.txt').read_text()
    line = next(ln for ln in summary.splitlines() if ln.startswith('max tracking error'))
    p5, p50, p95 = (float(v) for v in line.split()[-6:-3])
    np.testing.assert_allclose([p5, p50, p95], np.percentile(errors, [5, 50, 95]) * 1e3,
                               atol=1e-3)
    assert (out / 'montecarlo.png').stat().st_size > 20_000
    # The same seed again: the same file.
    first = (out / 'montecarlo.csv').read_text()
    assert scenario_main(args) == 0
    assert (out / 'montecarlo.csv').read_text() == first
