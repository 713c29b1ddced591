# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's wind and CSV time series disturbances."""

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.model.disturbance import (ConstantForce, CsvDisturbance, disturbance_from_rig,
                                             half_step_grid, Wind)
from ccpr_ros.core.rig.errors import ConfigError


@pytest.fixture(scope='module')
def wind():
    return Wind.from_rig(load_rig(overrides={'disturbance.wind.enabled': True}))


def test_paper_wind_values(wind):
    # The shipped wind is the paper's P_p as a force ON the carrier: -P_p (eq. 5 adds P_p to the
    # force the ropes must supply), i.e. -(200 sin(4 pi t) + 100 sin(8 pi t)) along x.
    t = np.linspace(0.0, 1.0, 101)
    f = wind.force(t)
    assert f.shape == (101, 3)
    np.testing.assert_allclose(f[:, 0], -200 * np.sin(4 * np.pi * t) - 100 * np.sin(8 * np.pi * t),
                               atol=1e-12)
    np.testing.assert_array_equal(f[:, 1:], 0.0)
    # Peak 259.8 N at 4 pi t = pi / 3: d/dt (2 sin 4 pi t + sin 8 pi t) = 0 at cos 4 pi t = 1/2.
    assert wind.force(1 / 12)[0] == pytest.approx(-150 * np.sqrt(3), rel=1e-12)
    assert wind.force(0.3).shape == (3,)


def test_wind_disabled_is_zero():
    rig = load_rig()
    assert rig.disturbance.wind_enabled is False
    np.testing.assert_array_equal(disturbance_from_rig(rig).force(np.linspace(0, 2, 7)), 0.0)


def test_wind_axis_is_normalised():
    rig = load_rig(overrides={'disturbance.wind.enabled': True,
                              'disturbance.wind.axis': [1.0, 1.0, 0.0]})
    f = Wind.from_rig(rig).force(1 / 12)
    assert f[0] == pytest.approx(f[1]) and f[2] == 0.0
    assert np.linalg.norm(f) == pytest.approx(150 * np.sqrt(3), rel=1e-12)


def test_half_step_grid_samples_the_rk4_stages(wind):
    grid = wind.sample_half_steps(0.1, 0.0005, 4)
    assert grid.shape == (9, 3)
    np.testing.assert_allclose(grid, wind.force(0.1 + 0.00025 * np.arange(9)), atol=1e-12)
    np.testing.assert_array_equal(half_step_grid(np.array([1.0, 2.0, 3.0]), 0.0, 0.1, 2),
                                  np.tile([1.0, 2.0, 3.0], (5, 1)))
    np.testing.assert_array_equal(half_step_grid(None, 0.0, 0.1, 2), np.zeros((5, 3)))
    scalar_fn = half_step_grid(lambda t: np.array([t, 0.0, -t]), 0.0, 0.1, 1)
    np.testing.assert_allclose(scalar_fn[:, 0], [0.0, 0.05, 0.1])
    np.testing.assert_array_equal(ConstantForce(np.array([0.0, 1.0, 0.0])).force([0, 1])[:, 1],
                                  1.0)


def test_csv_series_interpolates_and_holds(tmp_path):
    path = tmp_path / 'gust.csv'
    path.write_text('t,fx,fy,fz\n0.0, 0, 0, 0\n1.0, 10, -20, 4\n# calm\n\n3.0, 10, 0, 0\n')
    d = CsvDisturbance.from_file(path)
    np.testing.assert_allclose(d.force(0.5), [5.0, -10.0, 2.0])
    np.testing.assert_allclose(d.force(2.0), [10.0, -10.0, 2.0])
    np.testing.assert_allclose(d.force(-1.0), [0.0, 0.0, 0.0])  # held before the first row
    np.testing.assert_allclose(d.force(9.0), [10.0, 0.0, 0.0])  # and after the last
    assert d.force(np.zeros((2, 5))).shape == (2, 5, 3)
    rig = load_rig(overrides={'disturbance.csv': str(path)})
    assert isinstance(disturbance_from_rig(rig), CsvDisturbance)


@pytest.mark.parametrize('text, line, needle', [
    ('t,fx,fy,fz\n0,1,2,3\n1,1,x,3\n', 3, 'expected 4 numbers'),
    ('0,1,2,3\n1,1,2\n', 2, 'expected 4 columns'),
    ('0,1,2,3\n0,1,2,3\n', 2, 'must be greater'),
    ('0,1,2,3\n1,nan,2,3\n', 2, 'finite'),
])
def test_bad_csv_names_file_and_line(tmp_path, text, line, needle):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(ConfigError, match=f'bad.csv:{line}: .*{needle}'):
        CsvDisturbance.from_file(path)


def test_empty_or_missing_csv(tmp_path):
    path = tmp_path / 'empty.csv'
    path.write_text('t,fx,fy,fz\n')
    with pytest.raises(ConfigError, match='empty.csv: no data rows'):
        CsvDisturbance.from_file(path)
    with pytest.raises(ConfigError, match='cannot read disturbance file'):
        CsvDisturbance.from_file(tmp_path / 'missing.csv')
