# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The three cyclic modes move the emulated carrier where asked; homing survives a restart."""

from __future__ import annotations

import numpy as np
import pytest

from ccpr_ros.core.drives.cia402 import State
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.model.kinematics import winch_angles
from ccpr_ros.core.motion import TrapezoidalMove

STEP = np.array([0.05, 0.03, -0.02])  # [m] a small move from the home point


def _move(bench, duration=1.0):
    """Follow a trapezoid from home to home + STEP; return the final carrier position."""
    rig = bench.rig
    start = bench.settings.home_position
    move = TrapezoidalMove(start, start + STEP, rig.trajectory.max_speed,
                           rig.trajectory.max_acceleration)
    pd = PdController.from_rig(rig)
    t0 = bench.clock.t

    def reference():
        t = bench.clock.t - t0
        p, v, _ = move.sample(t)
        from ccpr_ros.core.model.kinematics import winch_rates
        return winch_angles(p, rig), winch_rates(p, v, rig)

    def command():
        theta_ref, dtheta_ref = reference()
        fb = bench.master.feedback
        bench.master.set_setpoint(theta_ref, dtheta_ref, bench.clock.t)
        u, _ = pd.command(theta_ref, dtheta_ref, fb.theta, fb.theta_dot)
        return u

    bench.command = command
    bench.run(int((move.duration + duration) / bench.period))
    return bench.emulator.position()


@pytest.mark.parametrize('mode, tolerance', [('cst', 3e-3), ('csv', 3e-3), ('csp', 3e-3)])
def test_each_mode_moves_the_carrier_to_the_goal(make_bench, mode, tolerance):
    bench = make_bench(overrides={'can.mode': mode})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    theta = bench.master.feedback.theta
    bench.master.set_setpoint(theta, np.zeros(4), bench.clock.t)  # hold before enabling
    bench.command = lambda: bench.emulator.plant.hold_voltage
    assert bench.master.request_enable(True)[0]
    bench.run(20, until=lambda: bench.master.enabled)
    assert bench.master.enabled
    final = _move(bench)
    assert not bench.master.faults, [f.describe() for f in bench.master.faults]
    goal = bench.settings.home_position + STEP
    assert np.linalg.norm(final - goal) < tolerance
    # the forward kinematics of the drives' positions agree with the emulated carrier
    np.testing.assert_allclose(bench.carrier_position()[0], final, atol=2e-3)


def test_csp_refuses_a_setpoint_far_from_the_winch(make_bench):
    bench = make_bench(overrides={'can.mode': 'csp'})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    far = bench.master.feedback.theta + np.array([0.0, 1.0, 0.0, 0.0])
    bench.master.set_setpoint(far, np.zeros(4), bench.clock.t)
    bench.command = None
    assert bench.master.request_enable(True)[0]
    bench.run(10)
    assert bench.master.faults and 'max_setpoint_jump' in bench.master.faults[0].detail
    assert bench.master.faults[0].source == 'drive 2 (winch_2)'


def test_csp_watchdog_guards_the_setpoint_stream(make_bench):
    bench = make_bench(overrides={'can.mode': 'csp'})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    theta = bench.master.feedback.theta
    bench.command = lambda: (bench.master.set_setpoint(theta, np.zeros(4), bench.clock.t),
                             bench.emulator.plant.hold_voltage)[1]
    assert bench.master.request_enable(True)[0]
    bench.run(20, until=lambda: bench.master.enabled)
    bench.run(20)
    assert not bench.master.faults
    # motor_commands keep coming, winch_setpoint stops: that is a dead command stream in csp
    bench.command = lambda: bench.emulator.plant.hold_voltage
    bench.run(200, until=lambda: bool(bench.master.faults))
    from ccpr_ros.core.safety import supervisor as safety
    assert bench.master.faults[0].cause == safety.WATCHDOG
    assert 'no valid command' in bench.master.faults[0].detail


def test_homing_survives_a_driver_restart(bench):
    bench.run(3)
    ok, message = bench.master.set_home()
    assert ok and str(bench.settings.home_file) in message
    bench.master.request_enable(True)
    bench.run(20)
    bench.command = lambda: bench.emulator.plant.hold_voltage + np.array([0.3, 0.0, 0.0, 0.0])
    bench.run(100)  # move a little, so the new driver must read an absolute position
    bench.master.request_enable(False)
    bench.run(10)
    before = bench.master.feedback.theta
    bench.master.shutdown()
    restarted = bench.new_master()
    assert restarted.home.offsets is not None
    bench.master = restarted
    bench.boot()
    bench.run(3)
    # same encoders, same offsets: the angles carry on where the old driver left them
    np.testing.assert_allclose(restarted.feedback.theta, before, atol=1e-3)
    # and are absolute (l / R), up to the change of rope stretch since homing
    truth = winch_angles(bench.emulator.position(), bench.rig)
    np.testing.assert_allclose(restarted.feedback.theta, truth, atol=5e-3)
    assert restarted.feedback.homed
    ok, message = restarted.request_enable(True)
    assert ok, message
    bench.command = lambda: bench.emulator.plant.hold_voltage
    bench.run(20, until=lambda: restarted.enabled)
    assert all(s is State.OPERATION_ENABLED for s in bench.states())


def test_enable_refused_without_home_and_with_a_bad_home_file(make_bench):
    bench = make_bench()
    bench.settings.home_file.write_text('offsets: [1, 2]\nnode_ids: [1, 2, 3, 4]\n')
    master = bench.new_master()
    bench.master = master
    bench.boot()
    bench.run(3)
    ok, message = master.request_enable(True)
    assert not ok
    assert 'not homed' in message and 'set_home' in message and 'not 4 finite' in message
    assert bench.states() == [State.SWITCH_ON_DISABLED] * 4
    assert master.set_home()[0]
    assert master.request_enable(True)[0]


def test_cst_through_can_behaves_like_the_voltage_plant(bench):
    """The PD voltage converted to torque by the motor model and back in the drive moves the
    carrier as the same voltage on the simulated plant does (same one-period feedback delay),
    so gains tuned in simulation carry over."""
    from ccpr_ros.core.model.plants import make_plant
    rig, period = bench.rig, bench.period
    bench.home_and_enable()
    bench.run(int(rig.safety.enable_ramp / period) + 100)  # past the supervisor's blend-in
    start = bench.settings.home_position
    move = TrapezoidalMove(start, start + STEP, rig.trajectory.max_speed,
                           rig.trajectory.max_acceleration)
    from ccpr_ros.core.model.kinematics import winch_rates
    pd = PdController.from_rig(rig)

    def ref(t):
        p, v, _ = move.sample(t)
        return winch_angles(p, rig), winch_rates(p, v, rig)

    # the twin: plain plant, voltage in, state one period old out (as the drives report it)
    state = bench.emulator.plant.state
    twin = make_plant(rig.plant.model, rig)
    twin.set_state(theta=state.theta, theta_dot=state.theta_dot, position=state.position,
                   velocity=state.velocity)
    to_abs = bench.master.home.offsets - bench.emulator.theta_zero  # theta = plant theta + to_abs
    fb = bench.master.feedback
    last, before = fb.theta.copy(), fb.theta - fb.theta_dot * period
    t0 = bench.clock.t
    k = [0]

    def command():
        feedback = bench.master.feedback
        theta_ref, dtheta_ref = ref(k[0] * period)
        return pd.command(theta_ref, dtheta_ref, feedback.theta, feedback.theta_dot)[0]

    bench.command = command
    gap = 0.0
    for k[0] in range(int((move.duration + 0.5) / period)):
        bench.run(1)
        # the emulated drives act on the targets of this SYNC over the next period: let them,
        # so that the plant is at the instant the twin reaches with the same command
        bench.emulator.advance(bench.clock.t + period)
        theta_ref, dtheta_ref = ref(k[0] * period)
        u, _ = pd.command(theta_ref, dtheta_ref, last, (last - before) / period)
        before, last = last, twin.state.theta + to_abs
        twin.step(u, period, None)
        gap = max(gap, float(np.linalg.norm(twin.state.position - bench.emulator.position())))
    assert bench.clock.t - t0 > move.duration
    assert not bench.master.faults
    moved = float(np.linalg.norm(bench.emulator.position() - start))
    assert moved > 0.9 * float(np.linalg.norm(STEP))
    # [m] along a 62 mm move (measured 38 um): encoder counts, per-mille torque steps and the
    # back-EMF term evaluated with the measured instead of the true speed
    assert gap < 0.2e-3
