# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Actuator model (eq. 3, doc/model.md "Actuator"): coefficients, steady state, stall,
saturation and the current-limit window."""

import numpy as np
import pytest

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.model.plants import make_plant, pack_params


@pytest.fixture(scope='module')
def rig():
    return load_rig()


@pytest.fixture(scope='module')
def act(rig):
    return ActuatorModel.from_rig(rig)


def test_coefficients_follow_the_dc_motor_reduction(rig, act):
    m, n = rig.motor, rig.gear_ratio
    np.testing.assert_allclose(
        act.G, m.armature_resistance * (m.rotor_inertia * n + rig.winch_inertia / n)
        / m.torque_constant, rtol=1e-15)
    np.testing.assert_allclose(
        act.L, m.armature_resistance * (m.viscous_friction * n + rig.winch_friction / n)
        / m.torque_constant + m.back_emf_constant * n, rtol=1e-15)
    np.testing.assert_allclose(act.S, m.armature_resistance / (m.torque_constant * n),
                               rtol=1e-15)
    # Back-EMF dominates L_v on this rig (doc/model.md, "Actuator"): k_e N is > 95 % of it.
    assert m.back_emf_constant * n > 0.95 * act.L[0]


def test_bare_motor_reaches_u_over_l(act):
    # G theta_dd = u - L theta_d from rest; RK4 with a step of tau/100 over 30 time constants.
    u = np.array([6.0, -12.0, 1.0, 24.0])
    tau = act.G[0] / act.L[0]
    h = tau / 100
    w = np.zeros(4)

    def acc(w_):
        return act.acceleration(u, w_, np.zeros(4))

    for _ in range(3000):
        k1 = acc(w)
        k2 = acc(w + 0.5 * h * k1)
        k3 = acc(w + 0.5 * h * k2)
        k4 = acc(w + h * k3)
        w = w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(w, u / act.L, rtol=1e-10)
    np.testing.assert_allclose(act.no_load_speed(u), u / act.L, rtol=1e-15)


def test_winch_on_a_slack_rope_runs_at_no_load_speed(rig, act):
    # The elastic plant's winch 1 with 5 cm of excess rope carries no load: after 25 time
    # constants (tau = G/L ~ 21 ms) it turns at u/L_v to 1e-9.
    plant = make_plant('elastic', rig)
    hold = plant.reset([1.5, 0.6, -0.6])
    plant.set_state(theta=plant.state.theta + np.array([1.0, 0.0, 0.0, 0.0]))
    u = hold.copy()
    u[0] = 2.0
    state = plant.step(u, 0.5)
    assert state.slack[0] and state.rope_force[0] == 0.0
    assert state.theta_dot[0] == pytest.approx(2.0 / act.L[0], rel=1e-9)


def test_stall_torque_and_current(rig, act):
    u = np.full(4, rig.motor.voltage_limit)
    np.testing.assert_allclose(act.stall_current(u), u / rig.motor.armature_resistance)
    tau = act.stall_torque(u)
    np.testing.assert_allclose(
        tau, rig.gear_ratio * rig.motor.torque_constant * u / rig.motor.armature_resistance,
        rtol=1e-15)
    np.testing.assert_allclose(act.winch_torque(u, np.zeros(4)), tau, rtol=1e-15)
    # Winding in at -U_max, the stalled drum balances the rope tension T = -tau / R
    # (M = -T R in eq. 3): the largest load the motor can hold.
    tension = act.stall_torque(-u) / -rig.winch_radius
    assert np.all(tension > 0.0)
    np.testing.assert_allclose(act.acceleration(-u, np.zeros(4), -tension * rig.winch_radius),
                               0.0, atol=1e-9)


def test_torque_voltage_round_trip(act):
    u = np.array([3.0, -7.5, 0.0, 21.0])
    w = np.array([0.5, -2.0, 4.0, 0.0])
    np.testing.assert_allclose(act.voltage_for_torque(act.winch_torque(u, w), w), u,
                               rtol=1e-14, atol=1e-14)
    # Eq. 3 and the torque form agree: G dd + L d + S M = u with the torque balance.
    dd = act.acceleration(u, w, np.array([1.0, -2.0, 3.0, 0.0]))
    np.testing.assert_allclose(act.voltage(dd, w, np.array([1.0, -2.0, 3.0, 0.0])), u,
                               atol=1e-13)


def test_saturation_clips_and_flags_exactly_the_clipped_motors(rig, act):
    umax = rig.motor.voltage_limit
    u = np.array([umax + 8.0, -umax - 8.0, umax - 0.1, -umax])
    u_sat, flags = act.saturate(u)
    np.testing.assert_array_equal(u_sat, [umax, -umax, umax - 0.1, -umax])
    np.testing.assert_array_equal(flags, [True, True, False, False])


def test_current_limit_window(rig):
    rig_i = rig.replace({'motor.current_limit': 10.0})
    act = ActuatorModel.from_rig(rig_i)
    ri = rig.motor.armature_resistance * 10.0  # 5 V of armature drop
    w = np.array([0.0, 2.0, -2.0, 5.0])
    emf = act.emf * w  # [0, 6, -6, 15] V
    lo, hi = act.voltage_window(w)
    np.testing.assert_allclose(lo, np.maximum(emf - ri, -rig.motor.voltage_limit))
    np.testing.assert_allclose(hi, np.minimum(emf + ri, rig.motor.voltage_limit))
    u_sat, flags = act.saturate(np.array([10.0, 0.0, 0.0, 21.0]), w)
    np.testing.assert_allclose(u_sat, [5.0, 1.0, -1.0, 20.0])
    assert flags.all()
    np.testing.assert_allclose(np.abs(act.current(u_sat, w)), 10.0)
    u_ok, flags = act.saturate(np.array([4.0, 10.0, -10.0, 15.0]), w)
    np.testing.assert_array_equal(u_ok, [4.0, 10.0, -10.0, 15.0])
    assert not flags.any()
    # Overspeed: back-EMF beyond U_max + R_a I_max; the supply limit wins.
    u_fast, flags = act.saturate(np.zeros(4), np.full(4, 20.0))
    np.testing.assert_allclose(u_fast, rig.motor.voltage_limit)
    assert flags.all()


def test_compiled_saturation_matches_numpy(rig):
    rng = np.random.default_rng(3)
    rig_i = rig.replace({'motor.current_limit': 12.0})
    act = ActuatorModel.from_rig(rig_i)
    par = pack_params(rig_i)
    out = np.empty(4)
    sat = np.zeros(4, dtype=bool)
    for _ in range(200):
        u = rng.uniform(-40, 40, 4)
        w = rng.uniform(-12, 12, 4)
        K.saturate(u, w, par, out, sat)
        ref, ref_sat = act.saturate(u, w)
        np.testing.assert_array_equal(out, ref)
        np.testing.assert_array_equal(sat, ref_sat)
