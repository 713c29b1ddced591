# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Enable sequence, the supervisor on the drives (a drive fault quick-stops all four, a carrier
trip is a controlled stop), recovery."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from ccpr_ros.core.drives.cia402 import State
from ccpr_ros.core.safety import supervisor as safety
from ccpr_ros.core.drives.emulator import EMCY_HEARTBEAT, Injection
from ccpr_ros.core.drives.master import Cause
from ccpr_ros.core.model.kinematics import winch_angles

STOPPED = (State.QUICK_STOP_ACTIVE, State.FAULT, State.SWITCH_ON_DISABLED)


def test_enable_reaches_operation_enabled_without_a_stale_target(bench):
    bench.run(3)
    ok, message = bench.master.request_enable(True)
    assert not ok and 'set_home' in message  # not homed: refused, with what to do
    ok, _ = bench.master.set_home()
    assert ok
    # a stale large command from before the enable must never reach a drive
    bench.master.set_voltage_command(np.full(4, 20.0), bench.clock.t)
    bench.command = None
    p0 = bench.emulator.position()
    ok, message = bench.master.request_enable(True)
    assert ok, message
    seen = []
    for _ in range(10):
        bench.run(1)
        seen.append([d.targets.get('target_torque', 0) for d in bench.emulator.drives.values()])
    assert all(s is State.OPERATION_ENABLED for s in bench.states())
    assert bench.master.enabled
    # until a fresh command, the supervisor holds the carrier where it was (its own PD), and
    # the stale 20 V command never reaches a drive
    stale = bench.master.commands.units.torque_to_dev(bench.emulator.actuator.winch_torque(
        np.full(4, 20.0), np.zeros(4)))
    hold = bench.master.commands.units.torque_to_dev(bench.emulator.actuator.winch_torque(
        bench.hold(), np.zeros(4)))
    assert np.max(np.abs(np.array(seen) - hold)) < 0.1 * np.min(np.abs(stale - hold))
    # [m] the PD hold (no gravity feed-forward) sags by u_hold / kp at the winches
    assert np.linalg.norm(bench.emulator.position() - p0) < 0.5e-3
    # fresh commands go through, converted by the motor model: tau = k_t N (u - k_e N w) / R_a
    bench.command = bench.hold
    bench.run(round(bench.rig.safety.enable_ramp / bench.period) + 4)  # blended in
    speed = bench.master.feedback.theta_dot  # what the next cycle converts with
    bench.run(1)
    act = bench.emulator.actuator
    want = bench.master.commands.units.torque_to_dev(act.winch_torque(bench.hold(), speed))
    got = [d.targets['target_torque'] for d in bench.emulator.drives.values()]
    assert np.max(np.abs(np.array(got) - want)) <= 2


def test_disable_quick_stops_then_disables_and_holds_the_carrier(bench):
    bench.home_and_enable()
    bench.run(50)
    p0 = bench.emulator.position()
    bench.master.request_enable(False)
    passed = []
    for _ in range(6):
        bench.run(1)
        passed.append(set(bench.states()))
    assert any(State.QUICK_STOP_ACTIVE in s for s in passed)
    assert bench.states() == [State.SWITCH_ON_DISABLED] * 4
    bench.run(250)  # the brakes hold the carrier
    assert np.linalg.norm(bench.emulator.position() - p0) < 2e-3
    assert not bench.master.faults


def test_hold_command_keeps_the_carrier_still(bench):
    """cst through the motor model: the plant's holding voltages hold it, as in sim."""
    bench.home_and_enable()
    p0 = bench.emulator.position()
    bench.run(500)
    assert not bench.master.faults
    assert np.linalg.norm(bench.emulator.position() - p0) < 1e-3
    fb = bench.master.feedback
    # homed angles are l / R of the true carrier (the elastic ropes' stretch is in the offsets)
    np.testing.assert_allclose(fb.theta, winch_angles(bench.emulator.position(), bench.rig),
                               atol=1e-3)
    position, residual = bench.carrier_position()
    np.testing.assert_allclose(position, bench.emulator.position(), atol=1e-3)


def _assert_all_stopped(bench, node_id, cause):
    faults = [f for f in bench.master.faults if f.cause == cause]
    assert faults, [f.describe() for f in bench.master.faults]
    text = faults[0].describe()
    assert cause in text
    if node_id is not None:
        assert faults[0].source == f'drive {node_id} (winch_{node_id})'
        assert f'drive {node_id}' in text
    assert not faults[0].controlled
    assert all(s in STOPPED for s in bench.states()), bench.states()
    assert not bench.master.enabled
    assert bench.master.supervisor.state is safety.State.FAULTED


def _recover(bench, clear):
    clear()
    ok, message = bench.master.reset_faults()
    assert ok, message
    assert 'call ~/enable' in message
    bench.run(60, until=lambda: all(s is State.SWITCH_ON_DISABLED for s in bench.states()))
    assert not bench.master.faults, [f.describe() for f in bench.master.faults]
    ok, message = bench.master.request_enable(True)
    assert ok, message
    bench.run(20, until=lambda: bench.master.enabled)
    assert all(s is State.OPERATION_ENABLED for s in bench.states())


def test_command_watchdog_is_a_controlled_stop_within_two_cycles(bench):
    """No command: the supervisor trips within two cycles of the timeout, keeps the drives in
    Operation Enabled and holds the carrier with its own PD; a reset blends commands in again
    without re-enabling."""
    bench.home_and_enable()
    bench.run(60)
    last = bench.clock.t
    bench.command = None
    cycles = bench.run(200, until=lambda: bool(bench.master.faults))
    limit = math.ceil(bench.settings.command_timeout / bench.period) + 2
    assert cycles <= limit
    assert bench.clock.t - last <= bench.settings.command_timeout + 2 * bench.period + 1e-9
    trip = bench.master.faults[0]
    assert trip.cause == safety.WATCHDOG and trip.controlled
    p0 = bench.emulator.position()
    bench.run(250)  # held by the supervisor's PD through the drives, which stay enabled
    assert bench.states() == [State.OPERATION_ENABLED] * 4 and bench.master.enabled
    assert bench.master.supervisor.state is safety.State.HOLDING
    assert np.linalg.norm(bench.emulator.position() - p0) < 1e-3
    bench.command = bench.hold
    ok, message = bench.master.reset_faults()
    assert ok and 'command watchdog' in message and 'call ~/enable' not in message
    bench.run(50)
    assert not bench.master.faults and bench.master.supervisor.state is safety.State.FOLLOWING


def test_statusword_fault_stops_all_within_two_cycles(bench):
    bench.home_and_enable()
    bench.run(10)
    bench.emulator.inject(3, Injection.DRIVE_FAULT)
    cycles = bench.run(10, until=lambda: all(s in STOPPED for s in bench.states()))
    assert cycles <= 2
    _assert_all_stopped(bench, 3, Cause.DRIVE_FAULT)
    quick = [d.node_id for d in bench.emulator.drives.values()
             if d.state is State.QUICK_STOP_ACTIVE]
    assert quick == [1, 2, 4]  # the other three were quick-stopped, drive 3 is in Fault
    _recover(bench, lambda: None)


def test_fault_emcy_is_named_in_the_drive_fault(bench):
    bench.home_and_enable()
    bench.run(10)
    bench.emulator.inject(2, Injection.DRIVE_FAULT)  # Fault state + EMCY 0x2310
    bench.run(10, until=lambda: all(s in STOPPED for s in bench.states()))
    _assert_all_stopped(bench, 2, Cause.DRIVE_FAULT)
    assert 'EMCY 0x2310' in bench.master.faults[0].detail
    assert 'Current' in bench.master.faults[0].detail  # canopen's description of 0x2310
    _recover(bench, lambda: None)


def test_heartbeat_loss_within_consumer_timeout_plus_one_cycle(bench):
    bench.home_and_enable()
    bench.run(30)
    drive = bench.emulator.drives[4]
    bench.emulator.inject(4, Injection.HEARTBEAT_STOP)
    last = drive.heartbeat.last_sent  # the last heartbeat it sent
    bench.run(500, until=lambda: bool(bench.master.faults))
    assert bench.clock.t - last <= bench.settings.drive_heartbeat_timeout + bench.period + 1e-9
    bench.run(2)
    _assert_all_stopped(bench, 4, Cause.HEARTBEAT)
    _recover(bench, lambda: drive.clear(Injection.HEARTBEAT_STOP))


def test_silent_drive_is_detected(bench):
    bench.home_and_enable()
    bench.emulator.inject(1, Injection.SILENCE)
    bench.run(int(bench.settings.drive_heartbeat_timeout / bench.period) + 5,
              until=lambda: bool(bench.master.faults))
    bench.run(2)
    causes = {f.cause for f in bench.master.faults}
    assert causes & {Cause.TPDO_LOST, Cause.HEARTBEAT}
    assert all(f.source == 'drive 1 (winch_1)' for f in bench.master.faults)
    assert all(s in STOPPED for s in bench.states())


@pytest.mark.parametrize('frame, words', [
    (can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)), 'bus-off'),
    (can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x10]) + bytes(6)),
     'error-passive'),
    (can.Message(arbitration_id=0x020, is_error_frame=True, data=bytes(8)), 'no acknowledge')])
def test_bus_error_stops_all(bench, frame, words):
    bench.home_and_enable()
    other = bench.new_bus()
    other.send(frame)
    bench.run(3)
    _assert_all_stopped(bench, None, Cause.BUS_ERROR)
    assert words in bench.master.faults[0].detail
    _recover(bench, lambda: None)


def test_error_warnings_are_counted_not_tripped(bench):
    bench.home_and_enable()
    other = bench.new_bus()
    # controller RX warning (error counter > 96): a warning, not a stop
    other.send(can.Message(arbitration_id=0x004, is_error_frame=True,
                           data=bytes([0, 0x04]) + bytes(6)))
    bench.run(3)
    assert not bench.master.faults and bench.master.enabled
    assert bench.master.counters.bus_errors == 1


def test_send_failure_is_a_bus_error(bench):
    bench.home_and_enable()
    bus = bench.master.bus
    real_send = bus.send
    calls = []

    def failing(msg, timeout=None):
        calls.append(msg)
        if len(calls) == 2:
            raise can.CanOperationError('Transmit buffer full [Error Code 105]')
        return real_send(msg, timeout)

    bus.send = failing
    bench.run(3)
    _assert_all_stopped(bench, None, Cause.BUS_ERROR)
    assert 'Transmit buffer full' in bench.master.faults[0].detail


def test_carrier_trip_is_a_controlled_stop(bench):
    """The supervisor checks the carrier from the drives (forward kinematics of the winch
    angles, J+ theta_dot): a controller that drives it up towards the anchor plane trips the
    braking-distance check; the drives stay enabled and the supervisor's own stop brings the
    carrier to rest inside the envelope."""
    from ccpr_ros.core.control.pd import PdController
    from ccpr_ros.core.model.kinematics import winch_rates
    from ccpr_ros.core.motion import TrapezoidalMove
    rig = bench.rig
    bench.home_and_enable()
    bench.run(60)
    start = bench.settings.home_position
    goal = start + np.array([0.0, 0.0, 0.3])  # z = 0: the anchor plane, beyond the envelope
    move = TrapezoidalMove(start, goal, rig.trajectory.max_speed,
                           rig.trajectory.max_acceleration)
    pd = PdController.from_rig(rig)
    t0 = bench.clock.t

    def command():
        p, v, _ = move.sample(bench.clock.t - t0)
        fb = bench.master.feedback
        return pd.command(winch_angles(p, rig), winch_rates(p, v, rig), fb.theta,
                          fb.theta_dot)[0]

    bench.command = command
    bench.run(1000, until=lambda: bool(bench.master.faults))
    trip = bench.master.faults[0]
    assert trip.cause == safety.BRAKING and trip.controlled, trip.describe()
    speeds, positions = [], []
    for _ in range(1000):
        bench.run(1)
        speeds.append(np.linalg.norm(bench.emulator.plant.state.velocity))
        positions.append(bench.emulator.position())
    assert bench.master.supervisor.state is safety.State.HOLDING
    assert bench.states() == [State.OPERATION_ENABLED] * 4
    # held: the carrier bounces on the elastic ropes. Near the anchor plane they are nearly
    # horizontal, so its vertical mode is soft and lightly damped, and the stop excites it: the
    # ropes' pull that was driving the carrier up goes, and it sinks about 40 mm from the trip
    # point onto its ropes (measured: 10.8 mm peak to peak just after, 7.9 mm 2 s later, in 0.2
    # to 0.4 s swings). 15 mm bounds that bounce; a carrier drifting away at 40 mm/s or more
    # (a hold that is not holding) breaks it within these 0.4 s.
    assert np.max(np.ptp(np.array(positions[-200:]), axis=0)) < 0.015
    assert max(speeds[-200:]) < max(speeds[200:400]) < 0.1
    envelope = bench.master.supervisor.envelope
    assert envelope.violation(bench.emulator.position()) is None
    assert bench.emulator.position()[2] < -rig.safety.min_depth


def test_drive_stops_itself_when_the_master_heartbeat_stops(bench):
    """0x1016 consumer and 0x6007 = 3: with the computer gone, every drive quick-stops."""
    bench.home_and_enable()
    for _ in range(int(bench.settings.drive_consumer_timeout / bench.period) + 3):
        bench.clock.t += bench.period
        bench.emulator.service()  # the master is dead: no cycle, no heartbeat
    assert bench.states() == [State.QUICK_STOP_ACTIVE] * 4
    assert all(EMCY_HEARTBEAT in d.sent_emcy for d in bench.emulator.drives.values())


def test_wrong_length_and_unknown_frames_are_ignored_and_counted(bench):
    bench.home_and_enable()
    other = bench.new_bus()
    junk = [can.Message(arbitration_id=0x181, data=b'\x01\x02\x03', is_extended_id=False),
            can.Message(arbitration_id=0x082, data=b'\x00\x10', is_extended_id=False),
            can.Message(arbitration_id=0x703, data=b'\x05\x05', is_extended_id=False),
            can.Message(arbitration_id=0x123, data=b'\xff' * 8, is_extended_id=False),
            can.Message(arbitration_id=0x181, data=b'\x00' * 8, is_extended_id=True),
            can.Message(arbitration_id=0x181, is_remote_frame=True, is_extended_id=False)]
    for k in range(5):
        for msg in junk:
            other.send(msg)
        bench.run(2)
    counters = bench.master.counters
    assert counters.malformed == 15
    assert counters.unknown == 15
    assert not bench.master.faults
    assert bench.master.enabled
