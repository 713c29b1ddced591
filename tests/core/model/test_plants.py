# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Plant models and the compiled closed loop: physics against physics.

Energy conservation, static equilibrium against statics, unilateral ropes, eq. 19 against finite
differences, step-halving convergence, and the compiled kernels against the readable numpy
derivatives.
"""

import numpy as np
import pytest

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.model import kinematics, statics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.control.pd import feedforward_voltage
from ccpr_ros.core.model.disturbance import disturbance_from_rig, Wind
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.plants import (elastic_derivative_numpy, make_plant, pack_params,
                                        paper_derivative_numpy)
from ccpr_ros.core.studies.simulation import simulate, simulate_batch
from ccpr_ros.core.model.statics import elastic_winch_reference
from ccpr_ros.core.motion import TrapezoidalMove

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
CENTRE = np.array([1.5, 0.6, -0.6])


@pytest.fixture(scope='module')
def rig():
    # the paper's path speed (config/scenarios/paper.yaml; the rig's default is slower)
    return load_rig().replace({'trajectory.max_speed': 0.417})


@pytest.fixture(scope='module')
def windy(rig):
    return rig.replace({'disturbance.wind.enabled': True})


def paper_move(rig, model, ticks=2001, start=START):
    """The paper's closed-loop experiment (trapezoid, wind as configured in ``rig``)."""
    move = TrapezoidalMove(start, END, rig.trajectory.max_speed, rig.trajectory.max_acceleration)
    t = np.arange(ticks) * rig.control.period
    p, v, _ = move.sample(t)
    sim = simulate(rig, model, t, kinematics.winch_angles(p, rig),
                   kinematics.winch_rates(p, v, rig), None, disturbance_from_rig(rig), start)
    return sim, p


# ----------------------------------------------------------------------------- interface

def test_unknown_model_lists_the_valid_ones(rig):
    with pytest.raises(ConfigError, match=r"unknown plant model 'rigid'.*'paper', 'elastic'"):
        make_plant('rigid', rig)
    t = np.arange(3) * rig.control.period
    with pytest.raises(ConfigError, match='valid models'):
        simulate(rig, 'rigid', t, np.ones((3, 4)), np.zeros((3, 4)))


def test_step_duration_must_be_whole_steps(rig):
    plant = make_plant('elastic', rig)
    plant.reset(CENTRE)
    with pytest.raises(ConfigError, match='whole number of plant steps'):
        plant.step(None, 1.3 * rig.plant.step)
    state = plant.step(None, rig.control.period)
    assert state.t == pytest.approx(rig.control.period)


def test_simulate_checks_its_inputs(rig):
    t = np.arange(5) * rig.control.period
    with pytest.raises(ConfigError, match=r'theta_ref must have shape \(5, 4\)'):
        simulate(rig, 'paper', t, np.ones((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ConfigError, match='spaced by the control period'):
        simulate(rig, 'paper', t * 2, np.ones((5, 4)), np.zeros((5, 4)))


# ----------------------------------------------------------------------------- kernels vs numpy

def random_states(rig, rng, n):
    for _ in range(n):
        p = CENTRE + rng.uniform(-0.5, 0.5, 3) * [1.5, 0.5, 0.5]
        theta = kinematics.winch_angles(p, rig) * (1 - rng.uniform(-2e-3, 4e-3, 4))
        yield p, theta, rng.normal(0, 2, 4), rng.normal(0, 0.5, 3), rng.uniform(-22, 22, 4), \
            rng.normal(0, 100, 3)


def test_elastic_kernel_matches_numpy(rig):
    rng = np.random.default_rng(7)
    par = pack_params(rig)
    dy = np.empty(14)
    tension = np.empty(4)
    slack = np.zeros(4, dtype=bool)
    seen_slack = False
    for p, theta, dtheta, v, u, f in random_states(rig, rng, 200):
        y = np.concatenate([theta, dtheta, p, v])
        for locked in (False, True):
            K.elastic_rates(y, u, f, par, locked, dy, tension, slack)
            ref, ref_t = elastic_derivative_numpy(y, u, f, rig, locked)
            np.testing.assert_allclose(dy, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
            np.testing.assert_allclose(tension, ref_t, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(slack, kinematics.rope_lengths(p, rig.anchors)
                                      <= rig.winch_radius * theta)
        seen_slack |= slack.any()
    assert seen_slack  # the random states exercise the slack branch too


def test_paper_kernel_matches_numpy(rig):
    rng = np.random.default_rng(11)
    par = pack_params(rig)
    dy = np.empty(8)
    force = np.empty(4)
    info = np.empty(4)
    for p, theta, dtheta, _, u, f in random_states(rig, rng, 200):
        theta = kinematics.winch_angles(p, rig) + rng.normal(0, 1e-3, 4)  # inconsistent ropes
        y = np.concatenate([theta, dtheta])
        guess = p + 0.01
        ref, ref_f, ref_p, ref_res = paper_derivative_numpy(y, u, f, rig, guess=guess.copy())
        K.paper_rates(y, u, f, par, False, guess, dy, force, info, np.zeros(K.N_WORK))
        np.testing.assert_allclose(guess, ref_p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dy, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        np.testing.assert_allclose(force, ref_f, rtol=1e-12, atol=1e-12 * np.abs(ref_f).max())
        assert info[3] == pytest.approx(ref_res, rel=1e-9, abs=1e-15)
        np.testing.assert_allclose(info[:3], np.linalg.pinv(kinematics.jacobian(ref_p, rig))
                                   @ dtheta, rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- elastic physics

def test_elastic_energy_is_conserved_without_damping(rig):
    # Locked winches, no damping, no disturbance, the carrier displaced by ~0.4 mm from rest
    # (less than the ~1 mm static stretch, so every rope stays taut and the oscillation is
    # conservative). E = 1/2 m v^2 + m g z + sum 1/2 (EA/L)(l - L)^2.
    energies = {}
    for step in (rig.plant.step, rig.plant.step / 2):
        r = rig.replace({'rope.axial_damping': 0.0, 'plant.step': step})
        plant = make_plant('elastic', r, locked_winches=True)
        plant.reset(CENTRE)
        free = plant.state.theta * r.winch_radius
        plant.set_state(position=CENTRE + [2e-4, -1e-4, -3e-4])

        def energy(s):
            stretch = kinematics.rope_lengths(s.position, r.anchors) - free
            return 0.5 * r.carrier_mass * s.velocity @ s.velocity \
                + r.carrier_mass * r.gravity * s.position[2] \
                + np.sum(0.5 * r.rope.axial_stiffness / free * np.maximum(stretch, 0.0) ** 2)

        e0 = energy(plant.state)
        drift, speed = 0.0, 0.0
        for _ in range(1500):  # 3 s
            s = plant.step(None, r.control.period)
            assert not s.slack.any()
            drift = max(drift, abs(energy(s) - e0))
            speed = max(speed, np.linalg.norm(s.velocity))
        np.testing.assert_array_equal(s.theta, free / r.winch_radius)  # locked
        energies[step] = (drift, 0.5 * r.carrier_mass * speed ** 2)
    drift, oscillation = energies[rig.plant.step]
    assert oscillation > 1e-3  # J: a real oscillation (~7 mJ), not a carrier at rest
    # Over 3 s (about 100 periods of the 32 Hz rope mode) the energy stays within 0.5 % of the
    # oscillation energy: measured 6.4e-6 J = 1.3e-3 of it at h = 1 ms, as RK4's amplitude
    # error (w h)^6 / 144 per step predicts for w h = 0.2 over 3000 steps.
    assert drift < 5e-3 * oscillation
    # RK4 energy error ~ h^4..h^5: halving the step must cut it by > 16x (measured 32x).
    assert energies[rig.plant.step / 2][0] < drift / 16


def test_elastic_rest_matches_statics(rig):
    plant = make_plant('elastic', rig)
    hold = plant.reset(START)
    wanted = statics.tension_distribution(
        START, statics.required_rope_force(np.zeros(3), np.zeros(3), rig), rig).tensions
    s0 = plant.state
    np.testing.assert_allclose(s0.rope_force, wanted, rtol=1e-6)
    np.testing.assert_allclose(hold, -ActuatorModel.from_rig(rig).S * rig.winch_radius * wanted,
                               rtol=1e-12)
    s = plant.step(None, 2.0)  # held by the holding voltage alone (no PD)
    assert np.max(np.abs(s.position - START)) < 1e-6
    np.testing.assert_allclose(s.rope_force, wanted, rtol=1e-6)
    balance = statics.structure_matrix(s.position, rig) @ s.rope_force
    np.testing.assert_allclose(balance, [0.0, 0.0, rig.carrier_mass * rig.gravity], atol=1e-6)
    assert not s.slack.any()


def test_slack_rope_carries_exactly_zero_force(rig):
    plant = make_plant('elastic', rig)
    hold = plant.reset(CENTRE)
    theta = plant.state.theta.copy()
    theta[1] += 0.2  # 1 cm of excess rope on winch 2
    plant.set_state(theta=theta)
    s = plant.state
    assert s.slack[1] and s.rope_force[1] == 0.0 and not s.slack[[0, 2, 3]].any()
    seen = 0
    for _ in range(50):
        s = plant.step(hold, rig.control.period)
        length = kinematics.rope_lengths(s.position, rig.anchors)
        free = rig.winch_radius * s.theta
        np.testing.assert_array_equal(s.slack, length <= free)
        assert np.all(s.rope_force[s.slack] == 0.0)
        seen += int(s.slack[1])
    assert seen == 50


def test_locked_winches_do_not_turn(rig):
    for name in ('elastic', 'paper'):
        plant = make_plant(name, rig, locked_winches=True)
        plant.reset(CENTRE, hold_voltage=False)
        theta = plant.state.theta
        s = plant.step(np.full(4, 10.0), 0.1)
        np.testing.assert_array_equal(s.theta, theta)
        np.testing.assert_array_equal(s.theta_dot, 0.0)


# ----------------------------------------------------------------------------- paper physics

def test_paper_holding_voltage_keeps_the_carrier(rig):
    plant = make_plant('paper', rig)
    hold = plant.reset(START)
    rope = statics.paper_rope_forces(START, [0.0, 0.0, rig.carrier_mass * rig.gravity], rig)
    np.testing.assert_allclose(hold, ActuatorModel.from_rig(rig).S * rig.winch_radius * rope)
    assert np.all(rope < 0.0)  # F_i is the negative of a tension (section 1.4)
    s = plant.step(None, 2.0)
    assert np.max(np.abs(s.position - START)) < 1e-9
    np.testing.assert_allclose(s.rope_force, rope, rtol=1e-9)
    assert s.fk_residual < 1e-12 and not s.slack.any()


def test_paper_eq19_holds_along_the_scenario(windy):
    # Take a state from the closed-loop run with wind, integrate it with a 10 us step under the
    # same voltage and wind value, and check eq. 19, u = G phi_dd + L phi_d + S R F_nabla, with
    # phi_dd from finite differences of phi_dot (second order, one-sided).
    sim, _ = paper_move(windy, 'paper', ticks=801)
    k = 700
    fine = windy.replace({'plant.step': 1e-5})
    act = ActuatorModel.from_rig(fine)
    plant = make_plant('paper', fine)
    plant.reset(START)
    plant.set_state(theta=sim.theta[k], theta_dot=sim.dtheta[k], t=sim.t[k])
    wind = Wind.from_rig(fine).force(sim.t[k])
    s0 = plant.step(sim.u[k], 0.0, wind)
    np.testing.assert_allclose(s0.rope_force, sim.force[k], rtol=1e-9)
    s1 = plant.step(None, 1e-5, wind)
    s2 = plant.step(None, 1e-5, wind)
    phi_dd = (-3 * s0.theta_dot + 4 * s1.theta_dot - s2.theta_dot) / 2e-5
    residual = sim.u[k] - (act.G * phi_dd + act.L * s0.theta_dot
                           + act.S * fine.winch_radius * s0.rope_force)
    assert np.max(np.abs(phi_dd)) > 1.0  # rad/s^2: a genuinely accelerating state
    assert np.max(np.abs(residual)) < 1e-5  # V (of |u| up to 22 V)


def test_paper_fk_residual_is_reported(windy):
    sim, _ = paper_move(windy, 'paper', ticks=801)
    for k in (0, 200, 500, 800):
        fk = kinematics.forward_kinematics(sim.theta[k], windy, guess=sim.p[k])
        np.testing.assert_allclose(sim.p[k], fk.position, atol=1e-9)
        assert sim.fk_residual[k] == pytest.approx(float(fk.residual), rel=1e-6, abs=1e-12)
    # The four motor angles drift apart under the wind (the paper's model does not tie them
    # to one carrier position): the mismatch is millimetres.
    assert 1e-4 < sim.fk_residual.max() < 0.05
    # At rest the PD's sag offsets are consistent with one position (to rounding).
    assert sim.fk_residual[0] < 1e-9


# ----------------------------------------------------------------------------- closed loop

@pytest.mark.parametrize('model', ['paper', 'elastic'])
def test_closed_loop_holds_a_constant_reference(rig, model):
    t = np.arange(1001) * rig.control.period  # 2 s
    theta = np.tile(kinematics.winch_angles(START, rig), (t.size, 1))
    sim = simulate(rig, model, t, theta, np.zeros_like(theta), None, None, START)
    assert sim.rest_residual < 1e-8  # N, V (elastic) or rad (paper): a true rest
    assert np.max(np.abs(sim.p - sim.p[0])) < 1e-6
    assert np.max(np.abs(sim.dtheta)) < 1e-9
    # The rest is the PD's own equilibrium: u = the holding voltage, the carrier sagged a little.
    assert np.linalg.norm(sim.p[0] - START) < 0.01
    act = ActuatorModel.from_rig(rig)
    if model == 'paper':
        np.testing.assert_allclose(sim.u[0], act.S * rig.winch_radius * sim.force[0], rtol=1e-9)
    else:
        np.testing.assert_allclose(sim.u[0], -act.S * rig.winch_radius * sim.force[0],
                                   rtol=1e-9)
        balance = statics.structure_matrix(sim.p[0], rig) @ sim.force[0]
        np.testing.assert_allclose(balance, [0, 0, rig.carrier_mass * rig.gravity], atol=1e-8)


def test_halving_the_step_converges(windy):
    # The paper's scenario with wind: the paper model, and the elastic model with a carrier
    # heavy enough (40 kg) that the ropes only briefly go slack. With the 5 kg carrier the
    # 260 N wind throws the carrier around on slack ropes; that flight is chaotic (step
    # halving changes it by decimetres), so it is no test of the integrator.
    cases = [('paper', windy, 1e-9), ('elastic', windy.replace({'carrier.mass': 40.0}), 1e-6)]
    for model, r, tol in cases:
        a, _ = paper_move(r, model)
        b, _ = paper_move(r.replace({'plant.step': r.plant.step / 2}), model)
        assert np.max(np.abs(a.p - b.p)) < tol, model  # m (measured 3e-12 and 5e-8)
        assert np.max(np.abs(a.theta - b.theta)) < tol / r.winch_radius, model


def test_batch_matches_single_runs(windy):
    move = TrapezoidalMove(START, END, windy.trajectory.max_speed,
                           windy.trajectory.max_acceleration)
    t = np.arange(501) * windy.control.period
    p, v, _ = move.sample(t)
    th, dth = kinematics.winch_angles(p, windy), kinematics.winch_rates(p, v, windy)
    rigs = [windy.replace({'carrier.mass': m}) for m in (3.0, 5.0, 8.0)]
    for model in ('paper', 'elastic'):
        wind = disturbance_from_rig(windy)
        single = [simulate(r, model, t, th, dth, None, wind, START) for r in rigs]
        for parallel in (True, False):
            batch = simulate_batch(rigs, model, t, th, dth, None, wind, START, parallel=parallel)
            assert batch.p.shape == (3, t.size, 3)
            for i, s in enumerate(single):
                np.testing.assert_array_equal(batch.p[i], s.p)
                np.testing.assert_array_equal(batch.u[i], s.u)
                np.testing.assert_array_equal(batch.force[i], s.force)
        every = simulate_batch(rigs, model, t, th, dth, None, wind, START, record_every=10)
        np.testing.assert_array_equal(every.p[1], single[1].p[::10])
        np.testing.assert_allclose(every.t[1], t[::10], atol=1e-12)


def test_stretch_compensated_reference_rests_exactly_on_target(rig):
    # Elastic model with feedforward (the holding voltage) and the stretch-compensated reference
    # of elastic_winch_reference: the closed-loop rest is the target itself, with the statics
    # tensions; the plain IK reference sags by millimetres.
    r = rig.replace({'control.feedforward': True})
    t = np.arange(501) * r.control.period
    ones = np.ones((t.size, 1))
    u_ff = feedforward_voltage(r, START, np.zeros(3), np.zeros(3), 'elastic') * ones
    theta = elastic_winch_reference(START, np.zeros(3), np.zeros(3), r)[0] * ones
    sim = simulate(r, 'elastic', t, theta, np.zeros_like(theta), u_ff, None, START)
    assert np.max(np.abs(sim.p - START)) < 1e-9
    wanted = statics.tension_distribution(
        START, statics.required_rope_force(np.zeros(3), np.zeros(3), r), r).tensions
    np.testing.assert_allclose(sim.force[-1], wanted, rtol=1e-6)
    plain = kinematics.winch_angles(START, r) * ones
    sagged = simulate(r, 'elastic', t, plain, np.zeros_like(plain), u_ff, None, START)
    assert np.linalg.norm(sagged.p[0] - START) > 1e-3


# ----------------------------------------------------------------------------- disturbance sign

def _static_equilibrium(rig, model, theta_ref, force, guess):
    """Rest of the PD loop (eq. 20, zero rates) under a constant force ON the carrier: Newton
    on the numpy derivative (finite-difference Jacobian) until every acceleration is zero."""
    kp = np.asarray(rig.control.kp)

    def residual(x):
        if model == 'paper':
            y = np.concatenate([x, np.zeros(4)])
            y_dot = paper_derivative_numpy(y, kp * (theta_ref - x), force, rig, guess)[0]
            return y_dot[4:]
        y = np.concatenate([x[:4], np.zeros(4), x[4:], np.zeros(3)])
        y_dot = elastic_derivative_numpy(y, kp * (theta_ref - x[:4]), force, rig)[0]
        return np.concatenate([y_dot[4:8], y_dot[11:]])

    x = guess.copy() if model == 'elastic' else theta_ref.copy()
    if model == 'elastic':
        x = np.concatenate([elastic_winch_reference(guess, np.zeros(3), np.zeros(3), rig)[0],
                            guess])
    for _ in range(30):
        r0 = residual(x)
        jac = np.empty((x.size, x.size))
        for j in range(x.size):
            dx = np.zeros(x.size)
            dx[j] = 1e-7
            jac[:, j] = (residual(x + dx) - r0) / 1e-7
        step = np.linalg.solve(jac, -r0)
        x = x + step
        if np.max(np.abs(step)) < 1e-13:
            break
    if model == 'paper':
        return kinematics.forward_kinematics(x, rig, guess=guess).position
    return x[4:]


@pytest.mark.parametrize('model', ['paper', 'elastic'])
def test_a_step_force_pushes_the_carrier_along_it_in_both_models(rig, model):
    # 30 N in +y on the carrier from t = 0.5 s, reference held at the box centre. Both models
    # must move the carrier towards +y (before the sign was made one, the paper model moved it
    # by -0.021 mm), and settle at the static equilibrium of the PD loop under that force.
    force = np.array([0.0, 30.0, 0.0])
    t = np.arange(6001) * rig.control.period  # 12 s: the elastic swing mode (Re -0.9 1/s) dies
    theta = np.tile(kinematics.winch_angles(CENTRE, rig), (t.size, 1))
    sim = simulate(rig, model, t, theta, np.zeros_like(theta), None,
                   lambda s: np.where(np.asarray(s)[..., None] >= 0.5, force, 0.0), CENTRE)
    before, after = sim.p[int(0.5 / rig.control.period) - 1], sim.p[-1]
    moved = after - before
    assert moved[1] > 0.0, (model, moved)
    assert moved @ force > 0.9 * np.linalg.norm(moved) * np.linalg.norm(force)  # mostly along f
    np.testing.assert_allclose(after, _static_equilibrium(rig, model, theta[0], force, after),
                               atol=1e-8)  # m: settled exactly where statics puts it
    if model == 'paper':
        # At rest u = S R C (m a_cc - f) = kp (theta_ref - theta), so the PD loop yields by
        # theta - theta_0 = (S R / kp) C f and the carrier by J+ of that: (S R^2 / kp) f.
        act = ActuatorModel.from_rig(rig)
        compliance = act.S[0] * rig.winch_radius ** 2 / rig.control.kp[0]
        np.testing.assert_allclose(moved, compliance * force, rtol=1e-3, atol=1e-9)  # 2nd order
        assert moved[1] == pytest.approx(2.08e-5, rel=0.01)  # m
    else:
        # The ropes stretch (EA / L) and swing: three orders of magnitude softer than the PD.
        assert 0.5e-3 < moved[1] < 2e-3, moved
