# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""PD law of eq. 20, saturation, feedforward switch and gain validation."""

import numpy as np
import pytest

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.control.pd import feedforward_voltage, PdController
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.plants import make_plant
from ccpr_ros.core.studies.simulation import simulate
from ccpr_ros.core.motion import TrapezoidalMove

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])


@pytest.fixture(scope='module')
def rig():
    # the paper's path speed (config/scenarios/paper.yaml; the rig's default is slower)
    return load_rig().replace({'trajectory.max_speed': 0.417})


@pytest.fixture(scope='module')
def pd(rig):
    return PdController.from_rig(rig)


def test_zero_error_gives_zero_voltage(pd):
    theta = np.array([25.0, 30.0, 40.0, 37.0])
    w = np.array([0.3, -0.2, 0.0, 1.0])
    u, sat = pd.command(theta, w, theta, w)
    np.testing.assert_array_equal(u, np.zeros(4))
    assert not sat.any()


def test_pd_values_by_hand(rig):
    pd = PdController.from_rig(rig).with_gains([600.0, 600.0, 300.0, 100.0],
                                               [10.0, 10.0, 20.0, 0.0])
    theta = np.array([25.0, 30.0, 40.0, 37.0])
    e = np.array([0.01, -0.02, 0.0, 0.005])
    ed = np.array([0.1, 0.0, -0.2, 3.0])
    u, sat = pd.command(theta + e, ed, theta, np.zeros(4))
    # 600*0.01 + 10*0.1, 600*(-0.02), 20*(-0.2), 100*0.005 + 0*3
    np.testing.assert_allclose(u, [7.0, -12.0, -4.0, 0.5], rtol=1e-12)
    assert not sat.any()


def test_saturation_flags(rig, pd):
    umax = rig.motor.voltage_limit
    theta = np.zeros(4)
    u, sat = pd.command(np.array([1.0, -1.0, 0.001, 0.0]), np.zeros(4), theta, np.zeros(4))
    np.testing.assert_allclose(u, [umax, -umax, 0.6, 0.0])
    np.testing.assert_array_equal(sat, [True, True, False, False])


def test_feedforward_is_off_by_default_and_added_when_on(rig, pd):
    assert rig.control.feedforward is False
    assert pd.use_feedforward is False
    theta = np.array([25.0, 30.0, 40.0, 37.0])
    ff = np.array([1.0, -2.0, 0.5, 0.0])
    u_off, _ = pd.command(theta + 0.001, np.zeros(4), theta, np.zeros(4), feedforward=ff)
    np.testing.assert_allclose(u_off, 0.6)
    u_on, _ = pd.with_feedforward(True).command(theta + 0.001, np.zeros(4), theta, np.zeros(4),
                                                feedforward=ff)
    np.testing.assert_allclose(u_on, 0.6 + ff)
    assert PdController.from_rig(rig.replace({'control.feedforward': True})).use_feedforward


@pytest.mark.parametrize('kp, kd, needle', [
    ([600.0, -1.0, 600.0, 600.0], [10.0] * 4, 'kp[1]'),
    ([600.0] * 4, [10.0, 10.0, float('nan'), 10.0], 'kd[2]'),
    ([600.0] * 4, [10.0, 10.0, float('inf'), 10.0], 'kd[2]'),
    ([600.0] * 3, [10.0] * 4, 'kp must have 4'),
    ('fast', [10.0] * 4, 'kp must be 4'),
])
def test_bad_gains_are_refused(pd, kp, kd, needle):
    with pytest.raises(ConfigError, match=needle.replace('[', r'\[').replace(']', r'\]')):
        pd.with_gains(kp, kd)


def test_scalar_gain_is_broadcast(pd):
    np.testing.assert_array_equal(pd.with_gains(kp=100.0).kp, np.full(4, 100.0))


@pytest.mark.parametrize('model', ['paper', 'elastic'])
def test_feedforward_at_rest_is_the_holding_voltage(rig, model):
    p = np.array([1.5, 0.6, -0.6])
    plant = make_plant(model, rig)
    hold = plant.reset(p)
    u_ff = feedforward_voltage(rig, p, np.zeros(3), np.zeros(3), model)
    np.testing.assert_allclose(u_ff, hold, rtol=1e-12, atol=1e-14)


def test_feedforward_matches_eq3_on_the_reference(rig):
    # Along the move, u_ff - S M = G theta_dd + L theta_d with theta from IK; check the winch
    # terms against finite differences of the IK angles (central, h = 1e-4 s).
    act = ActuatorModel.from_rig(rig)
    move = TrapezoidalMove(START, END, rig.trajectory.max_speed, rig.trajectory.max_acceleration)
    t, h = 1.3, 1e-4
    (p, v, a), (pp, _, _), (pm, _, _) = move.sample(t), move.sample(t + h), move.sample(t - h)
    th, thp, thm = (kinematics.winch_angles(x, rig) for x in (p, pp, pm))
    dth = (thp - thm) / (2 * h)
    ddth = (thp - 2 * th + thm) / h ** 2
    load = rig.winch_radius * rig.carrier_mass * (
        kinematics.rope_directions(p, rig.anchors) @ (a + [0.0, 0.0, rig.gravity]))
    u_ff = feedforward_voltage(rig, p, v, a, 'paper')
    np.testing.assert_allclose(u_ff, act.G * ddth + act.L * dth + act.S * load, atol=1e-6)


def test_feedforward_reduces_the_tracking_error(rig):
    # Paper model, no wind, a supply that does not saturate (2 x U_max): PD alone lags the move
    # (back-EMF dominates the voltage, ~2 mm); the model feedforward must cut the worst position
    # error by at least 10x (measured 23x).
    rig = rig.replace({'motor.voltage_limit': 2 * rig.motor.voltage_limit})
    rig_ff = rig.replace({'control.feedforward': True})
    move = TrapezoidalMove(START, END, rig.trajectory.max_speed, rig.trajectory.max_acceleration)
    t = np.arange(1751) * rig.control.period
    p, v, a = move.sample(t)
    th = kinematics.winch_angles(p, rig)
    dth = kinematics.winch_rates(p, v, rig)
    u_ff = feedforward_voltage(rig, p, v, a, 'paper')
    errors = []
    for r in (rig, rig_ff):
        sim = simulate(r, 'paper', t, th, dth, u_ff, None, START)
        assert not sim.sat.any()
        errors.append(np.max(np.linalg.norm(sim.p - p, axis=1)))
    assert errors[1] < errors[0] / 10, errors
