# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What real CiA 402 drives trip on (issue 9's numbered findings), each reproduced by an emulator
option on the virtual bus, and the driver's correct behaviour asserted with numbers. Plus the
CAN-side rows of issue 8: ``~/reset_faults`` with nothing latched, ``~/set_home`` far from home.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccpr_ros.core.safety import supervisor as safety
from ccpr_ros.core.drives.cia402 import Mode, State
from ccpr_ros.core.drives.emulator import (DriveOptions, EMCY_HEARTBEAT, EMCY_TEMPERATURE,
                                           Injection, NMT_STOPPED)
from ccpr_ros.core.drives.master import Cause
from ccpr_ros.core.drives.profile import load_profile, profile_from_dict, default_profile_path
from ccpr_ros.core.rig.errors import DriveError
from ccpr_ros.core.model.kinematics import winch_angles


def _kill_master(bench, seconds):
    """The computer is gone: only the drives run (no cycle, no heartbeat, no RPDO)."""
    speeds = []
    for _ in range(round(seconds / bench.period)):
        bench.clock.t += bench.period
        bench.emulator.service()
        speeds.append(np.abs(bench.emulator.plant.state.theta_dot).max())
    return speeds


# -- 1: the drive-side fail-safe --------------------------------------------------------------

def test_1_a_lost_master_quick_stops_the_drive_by_its_own_fail_safe(make_bench):
    """The emulated drives ship with 0x6007 = 0 (no action, the iPOS default). The driver writes
    quick stop (3) and 0x1029:1 and reads both back; a 0.5 s master stop then ends with every
    winch at rest in Quick Stop Active. With 0x6007 left at 0 the same stop leaves the drives in
    Operation Enabled under the last torque, accelerating."""
    runaway = np.array([3.0, 0.0, 0.0, 0.0])  # [V] on top of the holding voltages
    speeds = {}
    for failsafe in (True, False):
        bench = make_bench()
        drive = bench.emulator.drives[1]
        assert drive.value(0x6007, 0) == 0
        bench.boot()
        assert [d.value(0x6007, 0) for d in bench.emulator.drives.values()] == [3] * 4
        assert all(d.value(0x1029, 1) == 0 for d in bench.emulator.drives.values())
        if not failsafe:  # what the old driver left: no action
            for d in bench.emulator.drives.values():
                d.node.data_store[0x6007] = {0: (0).to_bytes(2, 'little')}
        bench.home_and_enable()
        bench.command = lambda: bench.hold() + runaway
        bench.run(round(bench.rig.safety.enable_ramp / bench.period) + 5)
        speeds[failsafe] = _kill_master(bench, 0.5)
        states = bench.states()
        if failsafe:
            assert states == [State.QUICK_STOP_ACTIVE] * 4
            assert all(EMCY_HEARTBEAT in d.sent_emcy for d in bench.emulator.drives.values())
        else:
            assert states == [State.OPERATION_ENABLED] * 4
    # [rad/s] the quick stop brakes the winch to rest (< 0.05 rad/s after 0.5 s); without it
    # the winch runs on under the last torque (measured 2-4 rad/s)
    assert speeds[True][-1] < 0.05
    assert speeds[False][-1] > 20 * speeds[True][-1]
    assert speeds[False][-1] > 1.0


def test_1_b_a_drive_without_consumer_or_abort_option_is_refused_at_enable(make_bench):
    bench = make_bench(options={2: DriveOptions(no_heartbeat_consumer=True),
                                3: DriveOptions(no_abort_connection=True)})
    bench.boot()  # boot works: what is missing is known, nothing moved yet
    configs = bench.master.nodes.configs
    assert configs[2].failsafe_missing[0].startswith('heartbeat consumer 0x1016')
    assert configs[3].failsafe_missing[0].startswith('abort connection option')
    bench.run(3)
    assert bench.master.set_home()[0]
    ok, message = bench.master.request_enable(True)
    assert not ok
    assert 'drive 2 (winch_2) lacks heartbeat consumer 0x1016' in message
    assert 'drive 3 (winch_3) lacks abort connection option 0x6007' in message
    assert 'keep its last target' in message and 'can.failsafe.external_watchdog' in message
    bench.run(20)
    assert bench.states() == [State.SWITCH_ON_DISABLED] * 4
    # a rig with another watchdog says so explicitly, and may enable
    master = bench.new_master(bench.settings.replace({'can.failsafe.external_watchdog': True}))
    bench.master.shutdown()
    bench.master = master
    bench.boot()
    bench.home_and_enable()


# -- 2: warnings do not stop the rig ------------------------------------------------------------

def test_2_a_warning_emcy_is_reported_and_nothing_stops(bench):
    bench.home_and_enable()
    bench.run(10)
    bench.emulator.inject(2, Injection.WARNING)  # EMCY 0x4210, statusword bit 7, stays enabled
    bench.run(20)
    assert not bench.master.faults and bench.master.enabled
    assert bench.states() == [State.OPERATION_ENABLED] * 4
    drive = bench.master.drives[1]
    assert f'emcy 0x{EMCY_TEMPERATURE:04X}' in drive.warnings
    assert 'a warning' in drive.warnings['emcy 0x4210'] and 'warning bit' in drive.warnings
    assert not any(d.warnings for d in bench.master.drives if d is not drive)
    bench.emulator.drives[2].clear(Injection.WARNING)  # EMCY 0x0000 error reset, bit 7 clear
    bench.run(5)
    assert not drive.warnings


# -- 3: PDOs of every kind of drive -------------------------------------------------------------

def test_3_a_fixed_mapping_is_accepted_when_it_is_the_wanted_one(make_bench):
    cst = load_profile().tpdo[Mode.CST][0].names
    bench = make_bench(options={1: DriveOptions(fixed_tpdo=cst)})
    bench.boot()
    emulated = bench.emulator.drives[1]
    assert emulated.node.object_dictionary[0x1A00][1].access_type == 'ro'
    # read first, written only where different: drive 1 needed fewer writes than the others
    writes = {nid: c.writes for nid, c in bench.master.nodes.configs.items()}
    assert writes[1] < writes[2] == writes[3] == writes[4]
    bench.home_and_enable()
    bench.run(50)
    assert not bench.master.faults


def test_3_b_fixed_mapping_that_differs_is_refused_naming_object_and_subindex(make_bench):
    bench = make_bench(options={3: DriveOptions(fixed_tpdo=('statusword', 'position_actual'))})
    with pytest.raises(DriveError) as info:
        bench.boot()
    text = str(info.value)
    assert text.startswith('drive 3 (winch_3): TPDO1 cannot be configured (a fixed mapping)')
    assert '0x1A02:' in text or '0x1A00:' in text
    assert '0x06010002' in text and '0x60770010' in text  # refused; torque actual wanted


def test_3_c_pdo_count_comes_from_the_drive(make_bench):
    bench = make_bench(options={nid: DriveOptions(pdo_count=2) for nid in (1, 2, 3, 4)})
    assert len(bench.emulator.drives[1].node.object_dictionary[0x1A00].names) > 0
    assert 0x1A02 not in bench.emulator.drives[1].node.object_dictionary
    bench.boot()  # asks for RPDO/TPDO 3, is told there is none, stops there
    bench.home_and_enable()
    bench.run(20)
    assert not bench.master.faults


def test_3_d_tpdos_padded_to_dlc_8_are_used_and_noted_once(make_bench, caplog):
    bench = make_bench(overrides={'can.mode': 'csv'},  # 6-byte TPDO
                       options={nid: DriveOptions(pad_tpdo=True) for nid in (1, 2, 3, 4)})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    bench.run(200)
    assert not bench.master.faults
    assert bench.master.counters.malformed == 0
    assert all(d.tpdos >= 200 and d.padded_length == 8 for d in bench.master.drives)
    notes = [r for r in caplog.records if 'TPDOs are 8 bytes long, 6 mapped' in r.getMessage()]
    assert len(notes) == 4  # once per drive


def test_3_e_short_tpdos_are_named_when_the_drive_counts_as_lost(bench):
    bench.home_and_enable()
    other = bench.new_bus()
    import can
    bench.emulator.inject(1, Injection.SILENCE)
    for _ in range(10):
        other.send(can.Message(arbitration_id=0x181, data=b'\x27\x02\x00', is_extended_id=False))
        bench.run(1)
    trip = next(f for f in bench.master.faults if f.cause == Cause.TPDO_LOST)
    assert 'frames were shorter than the 8 bytes mapped' in trip.detail


# -- 4: the mode, the remote bit, the quick-stop option -----------------------------------------

def test_4_a_a_mode_accepted_but_not_taken_is_refused_at_boot(make_bench):
    bench = make_bench(options={2: DriveOptions(mode_not_taken=True)})
    with pytest.raises(DriveError, match=r'drive 2 \(winch_2\): accepted 0x6060 = 10 \(CST\) but '
                                         r'0x6061 shows mode 0: it would ignore its CST'):
        bench.boot()


def test_4_b_the_mode_is_confirmed_again_before_enable(bench):
    bench.run(3)
    assert bench.master.set_home()[0]
    bench.emulator.drives[4].options.mode_not_taken = True  # fell out of the mode since boot
    ok, message = bench.master.request_enable(True)
    assert ok and '0x6061' in message
    bench.run(20)
    trip = bench.master.faults[0]
    assert trip.cause == Cause.ENABLE and trip.source == 'drive 4 (winch_4)'
    assert 'shows mode 0 on 0x6061, not 10 (CST)' in trip.detail
    assert State.OPERATION_ENABLED not in bench.states()


def test_4_c_a_drive_in_local_control_is_named(make_bench):
    bench = make_bench(options={4: DriveOptions(local=True)})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    ok, message = bench.master.request_enable(True)
    assert not ok and 'drive 4 (winch_4) is in local control' in message
    assert 'bit 9 = 0' in message


def test_4_d_quick_stop_option_6_only_where_supported(make_bench, caplog):
    bench = make_bench(options={2: DriveOptions(quick_stop_options=(0, 1, 2, 3, 4, 5))})
    bench.boot()
    assert bench.master.nodes.configs[1].quick_stop_option == 6
    assert bench.master.nodes.configs[2].quick_stop_option == 2  # the drive's own value
    note = next(r.getMessage() for r in caplog.records if 'refuses quick-stop option 6'
                in r.getMessage())
    assert 'drive 2 (winch_2)' in note and '0x06090030' in note
    assert 'quick-stop ramp, then switch off (brakes)' in note
    bench.home_and_enable()
    bench.emulator.inject(1, Injection.DRIVE_FAULT)
    bench.run(50)
    # option 2 switches off once stopped (its brake holds); option 6 stays in Quick Stop Active
    states = bench.states()
    assert states[1] is State.SWITCH_ON_DISABLED and states[2] is State.QUICK_STOP_ACTIVE


# -- 5: bumpless enable in csp and csv ----------------------------------------------------------

@pytest.mark.parametrize('mode', ['csp', 'csv'])
def test_5_setpoints_ramp_in_from_the_winches(make_bench, mode):
    """A set-point 0.15 rad from winch 2 (below can.max_setpoint_jump = 0.2) used to be sent in
    one SYNC (csp: 9779 counts, 75 rad/s asked); now it ramps within the winch limits."""
    bench = make_bench(overrides={'can.mode': mode})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    target = bench.master.feedback.theta + np.array([0.0, 0.15, 0.0, 0.0])
    bench.command = lambda: (bench.master.set_setpoint(target, np.zeros(4), bench.clock.t),
                             bench.hold())[1]
    assert bench.master.request_enable(True)[0]
    bench.run(20, until=lambda: bench.master.enabled)
    rig = bench.rig
    limit = rig.limits.max_speed / rig.winch_radius  # [rad/s] a rope is never faster
    speeds = []
    for _ in range(600):
        bench.run(1)
        speeds.append(abs(bench.master.feedback.theta_dot[1]))
    assert not bench.master.faults, [f.describe() for f in bench.master.faults]
    assert max(speeds) <= 1.2 * limit  # 20 %: the drive's own loop overshoots a little
    assert abs(bench.master.feedback.theta[1] - target[1]) < 2e-3


def test_5_csp_position_targets_never_step_more_than_the_winch_limit(make_bench):
    bench = make_bench(overrides={'can.mode': 'csp'})
    bench.boot()
    bench.run(3)
    assert bench.master.set_home()[0]
    target = bench.master.feedback.theta + np.array([0.0, 0.15, 0.0, 0.0])
    bench.command = lambda: (bench.master.set_setpoint(target, np.zeros(4), bench.clock.t),
                             bench.hold())[1]
    assert bench.master.request_enable(True)[0]
    targets = []
    for _ in range(400):
        bench.run(1)
        targets.append(bench.emulator.drives[2].targets.get('target_position', 0))
    rig = bench.rig
    per_sync = rig.limits.max_speed / rig.winch_radius * bench.period  # [rad]
    counts = per_sync / bench.master.commands.units.rad_per_count
    steps = np.abs(np.diff(targets[5:]))
    assert steps.max() <= counts + 1  # old driver: 9779 counts in one SYNC
    assert steps.max() < 0.05 * 0.15 / bench.master.commands.units.rad_per_count


# -- 6: velocity over the measured SYNC-to-SYNC time --------------------------------------------

def test_6_sync_jitter_does_not_go_into_theta_dot(make_bench):
    """SYNC periods jittered like the measured loaded host (1.0-4.9 ms around 2 ms): speeds from
    positions over the measured time match the drum; over the nominal period they did not."""
    bench = make_bench()
    bench.boot()
    bench.home_and_enable()
    rng = np.random.default_rng(6)
    bench.command = lambda: bench.hold() + np.array([1.5, 0.0, 0.0, -1.5])  # a slow drift
    bench.run(100)
    errors_new, errors_old = [], []
    previous = bench.master.feedback.theta.copy()
    for _ in range(300):
        dt = float(np.clip(rng.normal(bench.period, 0.0008), 0.001, 0.0049))
        bench.clock.t += dt - bench.period  # run() adds the period
        bench.run(1)
        fb = bench.master.feedback
        true = bench.emulator.plant.state.theta_dot
        errors_new.append(np.abs(fb.theta_dot - true).max())
        errors_old.append(np.abs((fb.theta - previous) / bench.period - true).max())
        previous = fb.theta.copy()
    new, old = np.percentile(errors_new, 99), np.percentile(errors_old, 99)
    assert new < 0.2 * old, (new, old)


def test_6_velocity_actual_is_used_when_mapped(make_bench, tmp_path):
    import yaml
    document = yaml.safe_load(default_profile_path().read_text())
    document['pdo']['csv']['tpdo'] = [['statusword', 'position_actual'], ['velocity_actual']]
    profile = profile_from_dict(document, 'test')
    bench = make_bench(profile=profile, overrides={'can.mode': 'csv', 'can.max_bus_load': 0.8})
    bench.boot()
    assert bench.master.decoder.has_velocity
    bench.run(3)
    assert bench.master.set_home()[0]
    theta = bench.master.feedback.theta
    bench.command = lambda: (bench.master.set_setpoint(
        theta + 0.05 * math.sin(2 * bench.clock.t), np.zeros(4), bench.clock.t), bench.hold())[1]
    assert bench.master.request_enable(True)[0]
    bench.run(300)
    fb = bench.master.feedback
    true = bench.emulator.plant.state.theta_dot
    resolution = bench.master.commands.units.velocity_from_dev(np.ones(4))[0]
    assert np.abs(fb.theta_dot - true).max() <= resolution + 1e-9  # the drive's own value


# -- 7: a clean exit ----------------------------------------------------------------------------

def test_7_a_clean_shutdown_leaves_the_drives_disabled_quiet_and_stopped(bench):
    bench.home_and_enable()
    bench.run(50)
    p0 = bench.emulator.position()
    sent = {nid: len(d.sent_emcy) for nid, d in bench.emulator.drives.items()}
    bench.master.shutdown()
    _kill_master(bench, 1.0)  # the drives go on; the driver is gone
    drives = bench.emulator.drives.values()
    assert all(d.state is State.SWITCH_ON_DISABLED for d in drives)  # brakes hold
    assert all(d.nmt_state == NMT_STOPPED for d in drives)
    assert all(d.value(0x1016, 1) == 0 for d in drives)  # consumer cleared first
    assert {nid: len(d.sent_emcy) for nid, d in bench.emulator.drives.items()} == sent
    assert np.linalg.norm(bench.emulator.position() - p0) < 2e-3


# -- 9: a drive that power-cycles while running --------------------------------------------------

def test_9_a_rebooted_drive_is_configured_again_on_reset(make_bench):
    bench = make_bench()
    bench.boot()
    bench.home_and_enable()
    bench.run(20)
    bench.emulator.inject(3, Injection.POWER_CYCLE)
    bench.run(10)
    trip = next(f for f in bench.master.faults if f.cause == Cause.REBOOT)
    assert trip.source == 'drive 3 (winch_3)' and not trip.controlled
    assert 'incremental encoder' in trip.detail and 'home again' in trip.detail
    assert bench.master.home.offsets is None and not bench.settings.home_file.exists()
    assert all(s in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED) for s in bench.states())
    ok, message = bench.master.reset_faults()
    assert ok and 'configuring drive 3 (winch_3) again' in message
    bench.run(200, until=lambda: not bench.master.faults)
    assert not bench.master.faults
    drive = bench.emulator.drives[3]
    assert drive.nmt_state == 5 and drive.value(0x6007, 0) == 3 and drive.tpdos
    ok, message = bench.master.request_enable(True)
    assert not ok and 'home again' in message  # its position was lost
    assert bench.master.set_home()[0]
    assert bench.master.request_enable(True)[0]
    bench.run(20, until=lambda: bench.master.enabled)
    assert bench.master.enabled


def test_9_b_an_absolute_encoder_keeps_the_home_through_a_power_cycle(make_bench):
    bench = make_bench(overrides={'can.homing.encoder': 'absolute'},
                       options={3: DriveOptions(absolute_encoder=True)})
    bench.boot()
    bench.home_and_enable()
    bench.run(20)
    before = bench.master.feedback.theta.copy()
    bench.emulator.inject(3, Injection.POWER_CYCLE)
    bench.run(10)
    assert bench.master.home.offsets is not None
    assert bench.master.reset_faults()[0]
    bench.run(200, until=lambda: not bench.master.faults)
    assert not bench.master.faults
    np.testing.assert_allclose(bench.master.feedback.theta, before, atol=2e-3)
    assert bench.master.request_enable(True)[0]
    bench.run(20, until=lambda: bench.master.enabled)
    assert bench.master.enabled


# -- 10: SDO errors and retries -----------------------------------------------------------------

def test_10_a_lost_sdo_answer_is_retried(make_bench):
    bench = make_bench(options={2: DriveOptions(sdo_drop=2)})
    bench.boot()
    assert bench.master.counters.sdo_retries == 1  # one request, sent 3 times
    bench.home_and_enable()


def test_10_b_a_slow_answer_past_the_timeout_is_retried_not_failed(make_bench):
    bench = make_bench(options={4: DriveOptions(sdo_delay=0.4)})  # > can.sdo_timeout = 0.3
    bench.boot()
    assert bench.master.counters.sdo_retries > 0
    assert bench.master.nodes.configs[4].writes > 0


def test_10_c_a_drive_that_never_answers_is_named_with_the_object(make_bench):
    bench = make_bench(options={1: DriveOptions(sdo_drop=10_000)})
    with pytest.raises(DriveError) as info:
        bench.boot()
    assert str(info.value) == ('drive 1 (winch_1): no SDO answer for device type 0x1000:0 within '
                               'can.sdo_timeout = 0.3 s (3 tries)')


# -- 11: stale boot-ups -------------------------------------------------------------------------

def test_11_a_boot_up_from_before_the_reset_does_not_count(make_bench):
    """Drive 2 powers on as the driver starts: its boot-up is on the bus before the NMT reset,
    which puts it back into initialisation for 50 ms. The driver waits for the boot-up after its
    reset instead of querying a drive that is starting up."""
    bench = make_bench(options={2: DriveOptions(boot_delay=0.05)})
    bench.emulator.drives[2].power_cycle(bench.clock())  # its boot-up now waits on the bus
    bench.boot()
    assert bench.master.counters.sdo_retries == 0  # never asked while it re-initialised
    bench.home_and_enable()


def test_11_b_a_boot_up_on_its_way_as_the_reset_goes_out_does_not_latch_a_reboot(make_bench):
    """Drive 2's power-on boot-up is still on its way when the NMT reset goes out (the drives
    process started with the driver): the driver sees two boot-ups from it during the boot. It is
    configured again from the last one, and is not taken for a drive that rebooted while
    running: it is supervised like the others (its lost TPDOs trip)."""
    bench = make_bench()
    master, emulator = bench.master, bench.emulator
    serve = master.after_sync
    late = [True]

    def power_on_boot_up_in_flight():
        if late[0]:  # before the drives see the reset: drive 2's power-on boot-up
            late[0] = False
            emulator.drives[2].boot(bench.clock())
        serve()

    master.after_sync = power_on_boot_up_in_flight
    bench.boot()
    master.after_sync = serve
    assert sum(i == 1 for i, _ in master.decoder.bootups) == 2  # drive 2 booted twice
    assert not any(d.rebooted for d in master.drives)
    bench.home_and_enable()
    emulator.drives[2].inject(Injection.SILENCE)
    bench.run(master.settings.max_lost_tpdo + 2)
    who = master.drives[1].who
    assert [t.cause for t in master.faults if t.source == who][:1] == [Cause.TPDO_LOST]


# -- issue 8: reset with nothing latched, set_home far from home --------------------------------

def test_reset_with_nothing_latched_changes_nothing_during_a_move(bench):
    bench.home_and_enable()
    bench.command = lambda: bench.hold() + np.array([0.5, 0.0, 0.0, -0.5])
    bench.run(100)
    ok, message = bench.master.reset_faults()
    assert ok and message == 'no faults latched'
    bench.run(50)
    assert bench.master.enabled and bench.states() == [State.OPERATION_ENABLED] * 4
    assert bench.master.supervisor.state is safety.State.FOLLOWING


def test_set_home_refuses_a_carrier_far_from_the_homing_position(bench):
    bench.run(3)
    assert bench.master.set_home()[0]
    # the carrier stands 0.5 m from the homing position (the encoders say so)
    home = bench.settings.home_position
    elsewhere = home + np.array([-0.5, 0.0, 0.0])
    bench.emulator.theta_zero -= winch_angles(elsewhere, bench.rig) - winch_angles(home,
                                                                                   bench.rig)
    bench.run(3)
    ok, message = bench.master.set_home()
    assert not ok
    assert 'the saved home puts the carrier at [1.3, 0.3, -0.3] m, 0.500 m from' in message
    assert str(bench.settings.home_file) in message and 'delete' in message
    assert np.linalg.norm(bench.carrier_position()[0] - elsewhere) < 1e-3  # unchanged
    bench.settings.home_file.unlink()  # how to force a new home
    assert bench.master.set_home()[0]
    assert np.linalg.norm(bench.carrier_position()[0] - home) < 1e-6
