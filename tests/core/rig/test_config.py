# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The shipped config and its validation: bad values are refused with the key named."""

from pathlib import Path
import re

import numpy as np
import pytest
import yaml

from ccpr_ros.core.rig import config
from ccpr_ros.core.rig.config import load_rig, PARAMETERS, read_parameter_file, rig_from_params
from ccpr_ros.core.rig.errors import ConfigError
from tests import REPO_ROOT  # noqa: E402

CONFIG = REPO_ROOT / 'config'


@pytest.fixture(scope='module')
def params():
    return read_parameter_file(CONFIG / 'ccpr.yaml')


def test_shipped_config_is_complete_and_valid(params):
    rig = rig_from_params(params)
    assert {k for k in params if not k.startswith(config.PRESETS)} == {spec.key for spec in
                                                                       PARAMETERS}
    assert rig.presets  # named goals (presets.NAME)
    assert rig.gear_ratio == 50.0
    assert rig.anchors.shape == (4, 3)
    np.testing.assert_array_equal(rig.anchors[3], [0.0, 0.0, 0.0])  # rope k at the origin
    assert rig.control.period == pytest.approx(0.002)


def test_floats_are_written_as_floats():
    # YAML 1.1 reads 1.0e5 as a string; ROS would then type the parameter as a string.
    text = (CONFIG / 'ccpr.yaml').read_text()
    assert not re.search(r':\s*-?\d+\.?\d*e\d', text), 'write exponents with a sign: 1.0e+5'
    doc = yaml.safe_load(text)['/**']['ros__parameters']
    for key, value in config.flatten(doc).items():
        if key.startswith(config.PRESETS):
            assert all(isinstance(v, float) for v in value), f'{key} is {value!r}: floats'
        elif config.SPEC_BY_KEY[key].kind == 'float':
            assert isinstance(value, float), f'{key} is {value!r}, write it as a float'


def test_every_assumed_value_is_commented():
    for line in (CONFIG / 'ccpr.yaml').read_text().splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith('#') and re.match(r'[\w.]+: \S', stripped):
            assert '#' in stripped, f'config line without a comment: {stripped}'


@pytest.mark.parametrize('key, value, words', [
    ('carrier.mass', -5.0, 'carrier.mass must be > 0, got -5.0'),
    ('carrier.mass', float('nan'), 'carrier.mass must be finite'),
    ('winch.radius', 'big', 'winch.radius must be a number'),
    ('geometry.anchors.winch_2', [3.0, 1.0, 0.0], 'geometry.anchors.winch_2 .* not a top corner'),
    ('geometry.anchors.winch_1', [3.0, 0.0, -0.5], 'geometry.anchors.winch_1 must lie in the '
                                                    'anchor plane'),
    ('geometry.anchors.winch_3', [3.0, 0.0, 0.0], 'winch_3 .* not a top corner'),
    ('control.kp', [1.0, 2.0], 'control.kp must have 4 elements'),
    ('control.kd', [1.0, -2.0, 1.0, 1.0], r'control.kd\[1\] must be >= 0.0'),
    ('plant.model', 'rigid', "plant.model must be one of \\['paper', 'elastic'\\]"),
    ('plant.step', 0.0007, 'plant.step = 0.0007 must divide the control period'),
    ('rope.tension_min', 400.0, 'rope.tension_min = 400.0 must be below'),
    ('disturbance.wind.phases', [0.0], 'disturbance.wind.phases must have as many'),
    ('disturbance.csv', '/nonexistent.csv', 'disturbance.csv .* is not a file'),
    ('joints', ['a', 'a', 'b', 'c'], 'joints must not repeat a name'),
])
def test_bad_value_names_the_key(params, key, value, words):
    bad = dict(params, **{key: value})
    with pytest.raises(ConfigError, match=words):
        rig_from_params(bad)


def test_missing_and_unknown_keys_are_named(params):
    missing = {k: v for k, v in params.items() if k != 'motor.voltage_limit'}
    with pytest.raises(ConfigError, match="missing parameter 'motor.voltage_limit'"):
        rig_from_params(missing)
    with pytest.raises(ConfigError, match="unknown parameter 'motor.volt_limit'"):
        load_rig().replace({'motor.volt_limit': 20.0})


def test_bad_file_is_named(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('sim_plant:\n  ros__parameters: {}\n')
    with pytest.raises(ConfigError, match=r"bad.yaml has no '/\*\*: ros__parameters:'"):
        load_rig(path)
    with pytest.raises(ConfigError, match="unknown parameter 'carrier.masss' in .*bad.yaml"):
        path.write_text('/**:\n  ros__parameters:\n    carrier: {masss: 1.0}\n')
        load_rig(path)


def test_replace_changes_only_what_it_names():
    rig = load_rig()
    heavier = rig.replace({'carrier.mass': 10.0, 'control.kp': 900.0})
    assert heavier.carrier_mass == 10.0 and rig.carrier_mass == 5.0
    np.testing.assert_array_equal(heavier.control.kp, [900.0] * 4)  # scalar broadcast
    assert heavier.winch_radius == rig.winch_radius


def test_parse_value_uses_yaml_rules():
    assert config.parse_value('carrier.mass', '7') == 7.0
    assert config.parse_value('control.feedforward', 'true') is True
    with pytest.raises(ConfigError, match='control.feedforward must be true or false'):
        config.parse_value('control.feedforward', 'maybe')
