# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Core helpers of the nodes: goal checks, winch-space feedforward, loop stats, node settings."""

import numpy as np
import pytest

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.control.feedforward import cartesian_reference
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.ros.node_settings import pd_settings, sim_plant_settings
from ccpr_ros.core.model.plants import make_plant
from ccpr_ros.core.model.readout import cable_readout
from ccpr_ros.core.model.statics import required_rope_force, structure_matrix


@pytest.fixture(scope='module')
def rig():
    return load_rig()


def test_goal_rejection_names_each_problem(rig):
    assert goal_rejection(np.array([1.5, 0.6, -0.6]), 'world', rig) is None
    assert "'map'" in goal_rejection(np.array([1.5, 0.6, -0.6]), 'map', rig)
    assert 'finite' in goal_rejection(np.array([1.5, np.nan, -0.6]), 'world', rig)
    assert 'outside the workspace' in goal_rejection(np.array([1.5, 0.6, 0.1]), 'world', rig)
    reason = goal_rejection(np.array([1.5, 0.1, -0.06]), 'world', rig)
    assert 'no feasible static tension' in reason


def test_cartesian_reference_inverts_the_winch_reference(rig):
    p = np.array([1.3, 0.5, -0.7])
    v = np.array([0.3, -0.1, 0.2])
    a = np.array([-0.4, 0.2, 0.6])
    got = cartesian_reference(kinematics.winch_angles(p, rig), kinematics.winch_rates(p, v, rig),
                              kinematics.winch_accelerations(p, v, a, rig), rig)
    for value, expected in zip(got, (p, v, a)):
        np.testing.assert_allclose(value, expected, atol=1e-9)


def test_loop_monitor_rate_and_late_ticks():
    monitor = LoopMonitor(0.002)
    for t in [0.0, 0.002, 0.004, 0.010, 0.012]:
        monitor.tick(t)
    stats = monitor.take()
    assert stats.count == 5 and stats.late == 1
    assert stats.max_interval == pytest.approx(0.006)
    assert stats.rate == pytest.approx(4 / 0.012)
    monitor.tick(0.014)
    assert monitor.take().rate == pytest.approx(500.0)


def test_node_settings_refuse_bad_values(rig):
    good = {'setpoint_timeout': 0.1, 'state_timeout': 0.1, 'wait_for_setpoint': 'auto',
            'setpoint_wait': 0.05, 'realtime_priority': 50}
    assert pd_settings(good).state_timeout == 0.1
    with pytest.raises(ConfigError, match='wait_for_setpoint'):
        pd_settings({**good, 'wait_for_setpoint': 'sometimes'})
    with pytest.raises(ConfigError, match='state_timeout must be > 0'):
        pd_settings({**good, 'state_timeout': 0.0})
    for bad, message in ((100, 'realtime_priority must be <= 99, got 100'),
                         (-1, 'realtime_priority must be >= 0, got -1'),
                         (50.0, 'realtime_priority must be an integer, got 50.0'),
                         (True, 'realtime_priority must be an integer, got True')):
        with pytest.raises(ConfigError, match=message):
            pd_settings({**good, 'realtime_priority': bad})
    assert pd_settings({**good, 'realtime_priority': 0}).realtime_priority == 0
    plant = {'initial_position': [1.8, 0.3, -0.3], 'command_timeout': 0.1,
             'real_time_factor': 1.0, 'lockstep': False, 'lockstep_timeout': 1.0,
             'publish_clock': False,
             'start_enabled': True, 'markers_rate_hz': 20.0, 'tf_rate_hz': 50.0,
             'realtime_priority': 0,
             'command_source': 'pd_controller'}
    assert not sim_plant_settings(plant, rig).publish_clock
    assert sim_plant_settings({**plant, 'real_time_factor': 4.0}, rig).publish_clock
    with pytest.raises(ConfigError, match='initial_position'):
        sim_plant_settings({**plant, 'initial_position': [1.8, 0.3, 0.2]}, rig)
    with pytest.raises(ConfigError, match='lockstep_timeout must be > 0'):
        sim_plant_settings({**plant, 'lockstep_timeout': -1.0}, rig)


@pytest.mark.parametrize('model', ['elastic', 'paper'])
def test_cable_readout_tensions_pull(rig, model):
    plant = make_plant(model, rig)
    p = np.array([1.8, 0.3, -0.3])
    plant.reset(p)
    lengths, rates, tensions = cable_readout(plant.state, rig, model)
    np.testing.assert_allclose(lengths, kinematics.rope_lengths(p, rig.anchors), atol=1e-6)
    np.testing.assert_allclose(rates, 0.0, atol=1e-9)
    if model == 'elastic':
        # statics: the tensions hold the weight
        np.testing.assert_allclose(structure_matrix(p, rig) @ tensions,
                                   required_rope_force(np.zeros(3), np.zeros(3), rig), atol=1e-6)
    assert np.all(tensions > 0.0)
