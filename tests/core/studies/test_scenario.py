# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's experiment headless: its qualitative results, the CLI, the sweep, bad input."""

import dataclasses
from pathlib import Path
import re

import numpy as np
import pytest

from ccpr_ros.core.studies import report
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ScenarioError
from ccpr_ros.core.studies.scenario import (apply_sets, load_scenario, run_scenario, run_sweep,
                                            scenario_rig)
from ccpr_ros.tools.scenario import main as scenario_main
from tests import REPO_ROOT  # noqa: E402

SCENARIOS = REPO_ROOT / 'config' / 'scenarios'
PAPER = SCENARIOS / 'paper.yaml'


@pytest.fixture(scope='module')
def paper_run():
    scenario = load_scenario(PAPER)
    return run_scenario(scenario, scenario_rig(scenario, load_rig()))


@pytest.fixture(scope='module')
def elastic_run():
    scenario = load_scenario(PAPER)
    return run_scenario(scenario, scenario_rig(scenario, load_rig()), model='elastic')


def _oscillation_amplitude(signal, t, f_low=1.5, f_high=5.0):
    """Amplitude of the part of a detrended signal between f_low and f_high [Hz] (FFT)."""
    detrended = signal - np.polyval(np.polyfit(t, signal, 3), t)
    spectrum = np.fft.rfft(detrended * np.hanning(len(t)))
    freqs = np.fft.rfftfreq(len(t), t[1] - t[0])
    band = (freqs >= f_low) & (freqs <= f_high)
    return 4.0 * np.max(np.abs(spectrum[band])) / len(t)


def test_paper_motor_1_saturates_from_the_start_of_the_move(paper_run):
    s = paper_run.summary
    move_end = 2.74  # 1.0392 m at 0.417 m/s plus the 0.25 s ramp
    ts = paper_run.timeseries
    t = ts['t']
    cruise = (t > 0.25) & (t < move_end - 0.25)
    sat1 = ts['sat_1'] > 0.5
    # Motor 1 enters saturation early in the move and is saturated most of the cruise ...
    assert s['first_saturation'][0] < 0.5
    assert np.mean(sat1[cruise]) > 0.6
    # ... and leaves it when the move decelerates.
    assert not np.any(sat1[t > move_end])
    # Motors 2-4 never saturate.
    assert np.all(s['saturation_fraction'][1:] == 0.0)


def test_paper_tracking_stays_good(paper_run):
    s = paper_run.summary
    # "very good tracking" in the figures: under 2 % of the 1.04 m move while saturated.
    assert s['cartesian_error_max'] < 0.02
    assert s['cartesian_error_rms'] < 0.008
    ts = paper_run.timeseries
    end = np.array([ts['x'][-1], ts['y'][-1], ts['z'][-1]])
    assert np.linalg.norm(end - np.array([1.2, 0.9, -0.9])) < 0.01


def test_paper_xyz_all_oscillate_and_x_still_does_at_the_end(paper_run):
    ts = paper_run.timeseries
    t = ts['t']
    move = (t > 0.3) & (t < 2.7)
    tail = t > 3.0  # after the move ended at 2.74 s
    for c in 'xyz':
        dev = ts[c] - ts[f'{c}_ref']
        # Wind only in x, but every axis shows the 2-4 Hz response during the move (coupling
        # through the saturated winch 1, paper Fig. 7a): measured 0.5-1.1 mm.
        assert _oscillation_amplitude(dev[move], t[move]) > 2e-4, c
    # At the end the x oscillation remains (measured 0.11 mm) ...
    assert _oscillation_amplitude(ts['x'][tail] - ts['x_ref'][tail], t[tail]) > 5e-5
    # ... but, unlike the paper's text, y and z calm down: with no winch saturated and four
    # identical winches the linear response of eq. 19 is dl = k C F, whose least-squares FK is
    # dp = k F, along the wind. This is the paper model's own physics, kept as published.
    for c in 'yz':
        assert _oscillation_amplitude(ts[c][tail] - ts[f'{c}_ref'][tail], t[tail]) < 1e-6
    # The rope forces oscillate strongly with the wind (Fig. 8).
    assert np.ptp(ts['force_1']) > 200.0


def test_paper_csv_has_exactly_the_columns(tmp_path, capsys):
    assert scenario_main([str(PAPER), '--out', str(tmp_path), '--no-figures']) == 0
    header = (tmp_path / 'timeseries.csv').read_text().splitlines()[0].split(',')
    assert tuple(header) == report.COLUMNS
    data = report.read_csv(tmp_path / 'timeseries.csv')
    assert set(np.unique(data['sat_1'])) <= {0.0, 1.0}
    out = capsys.readouterr().out
    assert 'carrier tracking error' in out and 'time saturated' in out


def test_cli_writes_figures(tmp_path):
    assert scenario_main([str(PAPER), '--out', str(tmp_path),
                          '--set', 'scenario.duration=1.0']) == 0
    for name in ('fig6_tracking.png', 'fig7_deviation.png', 'fig8_forces_controls.png'):
        assert (tmp_path / name).stat().st_size > 10_000


def test_elastic_model_in_the_paper_scenario(elastic_run):
    s = elastic_run.summary
    # A 5 kg carrier under a 260 N wind: the ropes cannot all stay taut (doc/model.md, "Results").
    assert s['slack_time'] > 0.0
    # Tensions never go negative: a slack rope pulls with zero force.
    forces = report.stack(elastic_run.timeseries, 'force')
    assert np.min(forces) >= 0.0
    slack = report.stack(elastic_run.timeseries, 'slack') > 0.5
    assert np.all(forces[slack] == 0.0)


def test_changing_a_parameter_changes_the_result():
    scenario = apply_sets(load_scenario(PAPER), ['scenario.duration=2.0'])
    rig = load_rig()
    low = run_scenario(scenario, scenario_rig(scenario, rig, {'motor.voltage_limit': 12.0}))
    high = run_scenario(scenario, scenario_rig(scenario, rig, {'motor.voltage_limit': 40.0}))
    assert np.sum(low.summary['saturation_fraction'] > 0) >= 2
    assert np.all(high.summary['saturation_fraction'] == 0.0)
    assert low.summary['cartesian_error_max'] > high.summary['cartesian_error_max']


def test_sweep_gives_one_row_per_variant(tmp_path):
    scenario = apply_sets(load_scenario(PAPER), ['scenario.duration=0.5'])
    scenario = dataclasses.replace(scenario, sweep={'carrier.mass': [2.0, 10.0],
                                                    'motor.voltage_limit': [20.0, 24.0]})
    rows = run_sweep(scenario, load_rig())
    assert len(rows) == 4
    assert [(r['carrier.mass'], r['motor.voltage_limit']) for r in rows] == [
        (2.0, 20.0), (2.0, 24.0), (10.0, 20.0), (10.0, 24.0)]
    assert all('cartesian_error_max' in r and 'saturation_fraction_1' in r for r in rows)
    assert scenario_main([str(SCENARIOS / 'paper_sweep.yaml'), '--out', str(tmp_path),
                          '--set', 'scenario.duration=0.2']) == 0
    lines = (tmp_path / 'sweep.csv').read_text().splitlines()
    assert len(lines) == 1 + 4 * 4 * 3


@pytest.mark.parametrize('args, words', [
    (['--set', 'carrier.mass=-1'], 'carrier.mass must be > 0'),
    (['--set', 'carrier.masss=1'], "unknown parameter 'carrier.masss'"),
    (['--set', 'scenario.speed=1'], 'scenario.speed: unknown scenario key'),
    (['--set', 'scenario.goal=[5, 0.5, -0.5]'], 'goal.*outside the workspace.*x = 5'),
    (['--set', 'novalue'], "expected key=value"),
    (['--sweep', 'carrier.mass=1,-2'], 'carrier.mass must be > 0, got -2'),
])
def test_bad_set_is_named_before_anything_runs(tmp_path, capsys, args, words):
    assert scenario_main([str(PAPER), '--out', str(tmp_path / 'o')] + args) == 2
    assert re.search(words, capsys.readouterr().err)
    assert not (tmp_path / 'o').exists()


@pytest.mark.parametrize('text, words', [
    ('scenario: {model: paper, start: [1.8, 0.3, -0.3], goal: [1.2, 0.9], duration: 4.0}',
     r'scenario.goal must be \[x, y, z\]'),
    ('scenario: {model: rigid, start: [1.8, 0.3, -0.3], goal: [1.2, 0.9, -0.9], duration: 4}',
     "scenario.model must be one of"),
    ('scenario: {model: paper, start: [1.8, 0.3, -0.3], goal: [1.2, 0.9, -0.9]}',
     'missing key scenario.duration'),
    ('scenario: {model: paper, start: [1.8, 0.3, -0.3], goal: [1.2, 0.9, -0.9], duration: 4}\n'
     'parameters: {motor.voltage_limit: -3.0}', 'motor.voltage_limit must be > 0'),
    ('scenario: [1, 2', 'not valid YAML'),
    ('sweep: {}', "needs a 'scenario:' mapping"),
])
def test_bad_scenario_file_is_named(tmp_path, text, words):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError, match=words):
        load_scenario(path)


def test_missing_scenario_file(tmp_path, capsys):
    assert scenario_main([str(tmp_path / 'nope.yaml')]) == 2
    assert 'cannot read scenario file' in capsys.readouterr().err
