# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Enable sequence, the safety layer (each fault quick-stops all four drives), recovery."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from ccpr_ros.core.can.cia402 import State
from ccpr_ros.core.can.emulator import EMCY_HEARTBEAT, Injection
from ccpr_ros.core.can.master import Cause
from ccpr_ros.core.can.safety import winch_limits
from ccpr_ros.core.kinematics import winch_angles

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
    ok, message = bench.master.request_enable(True)
    assert ok, message
    seen = []
    for _ in range(10):
        bench.run(1)
        seen.append([d.targets.get('target_torque', 0) for d in bench.emulator.drives.values()])
    assert all(s is State.OPERATION_ENABLED for s in bench.states())
    assert bench.master.enabled
    assert all(t == 0 for row in seen for t in row)  # zero torque until a fresh command
    # fresh commands go through, converted by the motor model: tau = k_t N (u - k_e N w) / R_a
    bench.command = bench.hold
    bench.run(4)
    speed = bench.master.feedback.theta_dot  # what the next cycle converts with
    bench.run(1)
    act = bench.emulator.actuator
    want = bench.master.units.torque_to_dev(act.winch_torque(bench.hold(), speed))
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
    position, residual = bench.master.carrier_position()
    np.testing.assert_allclose(position, bench.emulator.position(), atol=1e-3)


def _assert_all_stopped(bench, node_id, cause):
    faults = [f for f in bench.master.faults if f.cause is cause]
    assert faults, [f.describe() for f in bench.master.faults]
    assert faults[0].node_id == node_id
    text = faults[0].describe()
    assert cause.value in text
    if node_id is not None:
        assert f'drive {node_id}' in text
    assert all(s in STOPPED for s in bench.states()), bench.states()
    assert not bench.master.enabled


def _recover(bench, clear):
    clear()
    ok, message = bench.master.reset_faults()
    assert ok, message
    bench.run(60, until=lambda: all(s is State.SWITCH_ON_DISABLED for s in bench.states()))
    assert not bench.master.faults, [f.describe() for f in bench.master.faults]
    ok, message = bench.master.request_enable(True)
    assert ok, message
    bench.run(20, until=lambda: bench.master.enabled)
    assert all(s is State.OPERATION_ENABLED for s in bench.states())


def test_command_watchdog_within_two_cycles_of_the_timeout(bench):
    bench.home_and_enable()
    bench.run(10)
    last = bench.clock.t
    bench.command = None
    cycles = bench.run(200, until=lambda: bool(bench.master.faults))
    limit = math.ceil(bench.settings.command_timeout / bench.period) + 2
    assert cycles <= limit
    assert bench.clock.t - last <= bench.settings.command_timeout + 2 * bench.period + 1e-9
    _assert_all_stopped(bench, None, Cause.WATCHDOG)
    bench.command = bench.hold
    _recover(bench, lambda: None)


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


def test_emcy_stops_all(bench):
    bench.home_and_enable()
    bench.run(10)
    bench.emulator.inject(2, Injection.EMCY, code=0x4310)  # excess temperature, drive
    cycles = bench.run(10, until=lambda: all(s in STOPPED for s in bench.states()))
    assert cycles <= 2
    _assert_all_stopped(bench, 2, Cause.EMCY)
    assert '0x4310' in bench.master.faults[0].detail
    assert 'Temperature' in bench.master.faults[0].detail
    _recover(bench, lambda: None)


def test_heartbeat_loss_within_consumer_timeout_plus_one_cycle(bench):
    bench.home_and_enable()
    bench.run(30)
    drive = bench.emulator.drives[4]
    bench.emulator.inject(4, Injection.HEARTBEAT_STOP)
    last = drive.last_heartbeat  # the last heartbeat it sent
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
    assert all(f.node_id == 1 for f in bench.master.faults)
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


def test_winch_speed_limit_stops_all(make_bench):
    # the motor's no-load speed at U_max (u / L_v, about 7 rad/s) is below the default limit,
    # so lower the limit to reach it
    bench = make_bench(overrides={'can.limits.speed_factor': 0.3})
    bench.boot()
    bench.home_and_enable()
    bench.command = lambda: bench.hold() + np.array([0.0, 22.0, 0.0, 0.0])  # full voltage
    bench.run(500, until=lambda: bool(bench.master.faults))
    speed = abs(bench.master.feedback.theta_dot[1])
    bench.run(2)
    _assert_all_stopped(bench, 2, Cause.LIMIT)
    limit = bench.master.limits.speed[1]
    assert limit < speed < 1.2 * limit


def test_winch_limits_come_from_the_workspace():
    from ccpr_ros.core.config import load_rig
    from ccpr_ros.core.kinematics import in_workspace, rope_lengths
    rig = load_rig()
    limits = winch_limits(rig, 0.05, 2.0)
    # every workspace point is inside the limits, and the farthest corner reaches the top
    rng = np.random.default_rng(1)
    points = rng.uniform([0, 0, -rig.box[2]], [rig.box[0], rig.box[1], 0], size=(20000, 3))
    points = points[in_workspace(points, rig)]
    theta = rope_lengths(points, rig.anchors) / rig.winch_radius
    assert np.all(theta <= limits.theta_max) and np.all(theta >= limits.theta_min)
    far = np.linalg.norm(rig.box - rig.workspace_margin)  # anchor 4 to the far corner
    assert limits.theta_max[3] == pytest.approx((far + 0.05) / rig.winch_radius)
    assert limits.violation(winch_angles(np.array([1.8, 0.3, -0.3]), rig), np.zeros(4)) is None
    high = limits.theta_max + 0.1
    index, reason = limits.violation(high, np.zeros(4))
    assert index == 0 and 'outside' in reason
    assert limits.speed[0] == pytest.approx(2.0 * rig.trajectory.max_speed / rig.winch_radius)
    assert limits.violation(None, np.array([0, 0, -limits.speed[2] * 1.01, 0]))[0] == 2


def test_drive_stops_itself_when_the_master_heartbeat_stops(bench):
    """0x1016 consumer: with the computer gone, every drive faults on its own."""
    bench.home_and_enable()
    for _ in range(int(bench.settings.drive_consumer_timeout / bench.period) + 3):
        bench.clock.t += bench.period
        bench.emulator.service()  # the master is dead: no cycle, no heartbeat
    assert bench.states() == [State.FAULT] * 4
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
