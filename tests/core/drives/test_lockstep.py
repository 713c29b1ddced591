# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Lockstep across threads: the master and the emulated drives each count time in SYNCs.

The emulator serves the bus from a thread of its own here, as ``ccpr_drive_emulator
--lockstep`` does from its own process, and is stalled on purpose for longer than every
protocol timeout: nothing trips, and the run equals the one where the emulator is stepped
synchronously inside the master's cycle, sample for sample. A dead peer on either side is
found within ``can.lockstep_timeout`` of wall time.
"""

from __future__ import annotations

import os
import time

import can
import numpy as np
import pytest

from ccpr_ros.core.drives.cia402 import State
from ccpr_ros.core.drives.emulator import EMCY_HEARTBEAT, EmulatedRig
from ccpr_ros.core.drives.master import CanMaster, Cause
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import DriveTimeoutError

STALL = 0.4  # [s] of wall time: above the heartbeat (0.15, 0.2 s) and command (0.1 s) timeouts
STALL_EVERY = 40  # SYNCs


class _Pair:
    """A lockstep master and lockstep emulated drives on one private virtual channel."""

    def __init__(self, tmp_path, name: str, threaded: bool, overrides=None,
                 emulated_ids=None) -> None:
        self.rig = load_rig()
        channel = f'ccpr_lockstep_{os.getpid()}_{name}'
        self.settings = load_can_settings(overrides={
            'can.interface': 'virtual', 'can.channel': channel,
            'can.homing.file': str(tmp_path / f'home_{name}.yaml'), **(overrides or {})})
        profile = load_profile()
        self.buses = [can.Bus(interface='virtual', channel=channel) for _ in range(2)]
        self.emulator = EmulatedRig(self.rig, self.settings, profile, self.buses[0],
                                    node_ids=emulated_ids, lockstep=True)
        self.master = CanMaster(self.rig, self.settings, profile, bus=self.buses[1],
                                lockstep=True)
        if threaded:
            self.emulator.start()
        else:
            self.master.after_sync = self.emulator.service

    def close(self) -> None:
        self.master.shutdown()
        self.emulator.close()
        self.buses[1].shutdown()


@pytest.fixture
def pairs(tmp_path):
    made = []

    def factory(*args, **kwargs) -> _Pair:
        made.append(_Pair(tmp_path, f'{len(made)}', *args, **kwargs))
        return made[-1]

    yield factory
    for pair in made:
        pair.close()


def _hold_run(pair: _Pair, cycles: int, stall: bool = False) -> np.ndarray:
    """Home, enable, hold with the plant's hold voltage; the winch angles of every cycle."""
    master, emulator = pair.master, pair.emulator
    master.boot()
    for _ in range(3):
        master.cycle()
    ok, message = master.set_home()
    assert ok, message
    ok, message = master.request_enable(True)
    assert ok, message
    serve = emulator.service
    if stall:
        def slow_service(*args, **kwargs):  # a starved drives' process
            if emulator.syncs and emulator.syncs % STALL_EVERY == 0 \
                    and emulator.syncs != slow_service.last:
                slow_service.last = emulator.syncs
                time.sleep(STALL)
            return serve(*args, **kwargs)
        slow_service.last = -1
        emulator.service = slow_service
    thetas = []
    # a step of 2 V on winch 1 after the enable, so that the run moves the carrier
    for k in range(cycles):
        u = emulator.plant.hold_voltage.copy()
        if k > 40:
            u[0] += 2.0
        master.set_voltage_command(u)
        feedback = master.cycle()
        thetas.append(feedback.theta.copy())
    emulator.service = serve
    assert master.enabled, [f.describe() for f in master.faults]
    return np.array(thetas)


def test_threaded_lockstep_equals_the_synchronous_run_through_stalls(pairs):
    cycles = 200
    reference = pairs(threaded=False)
    expected = _hold_run(reference, cycles)
    pair = pairs(threaded=True)
    start = time.monotonic()
    got = _hold_run(pair, cycles, stall=True)
    wall = time.monotonic() - start
    master, emulator = pair.master, pair.emulator
    assert wall > (cycles // STALL_EVERY) * STALL  # the stalls happened
    assert not master.faults, [f.describe() for f in master.faults]
    # one time on both sides: the SYNC count times the period
    assert master.counters.syncs == emulator.syncs
    assert master.clock() == pytest.approx(emulator.syncs * pair.rig.control.period, abs=1e-9)
    assert emulator.plant.time == pytest.approx(master.clock(), abs=1e-9)
    assert all(d.lost_tpdo == 0 and d.late_tpdo == 0 for d in master.drives)
    # the carrier moved (the 2 V step), and the run is the synchronous one, sample for sample
    assert np.ptp(expected[:, 0]) > 1e-3
    np.testing.assert_array_equal(got, expected)


def test_a_dead_drives_process_trips_within_the_lockstep_timeout(pairs):
    pair = pairs(threaded=True, overrides={'can.lockstep_timeout': 0.5})
    master = pair.master
    master.boot()
    for _ in range(5):
        master.cycle()
    assert not master.faults
    pair.emulator.stop()  # the drives' process dies
    start = time.monotonic()
    master.cycle()
    waited = time.monotonic() - start
    assert 0.5 <= waited < 0.5 + 1.0
    trips = [t for t in master.faults if t.cause == Cause.TPDO_LOST]
    assert len(trips) == 4 and not any(t.controlled for t in trips)
    assert 'can.lockstep_timeout = 0.5 s of wall time' in trips[0].detail
    # the lost drives are not waited for again: the next cycles do not block
    start = time.monotonic()
    for _ in range(5):
        master.cycle()
    assert time.monotonic() - start < 0.5


def test_a_dead_master_leaves_the_drives_to_their_fail_safe(pairs):
    pair = pairs(threaded=True, overrides={'can.lockstep_timeout': 0.5})
    master, emulator = pair.master, pair.emulator
    master.boot()
    for _ in range(3):
        master.cycle()
    assert master.set_home()[0]
    assert master.request_enable(True)[0]
    for _ in range(30):
        master.set_voltage_command(emulator.plant.hold_voltage)
        master.cycle()
    assert master.enabled
    synced = emulator.clock()
    # the master stops sending anything (its process died): simulated time stands still in the
    # drives until the lockstep timeout, then they react as to a lost heartbeat (0x6007 = 3)
    time.sleep(0.3)
    assert emulator.clock() == synced
    assert all(d.state is State.OPERATION_ENABLED for d in emulator.drives.values())
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not all(
            d.state is State.QUICK_STOP_ACTIVE for d in emulator.drives.values()):
        time.sleep(0.05)
    assert all(d.state is State.QUICK_STOP_ACTIVE for d in emulator.drives.values())
    assert all(EMCY_HEARTBEAT in d.sent_emcy for d in emulator.drives.values())
    assert not emulator.lockstep and emulator.clock() > synced


def test_keep_alive_holds_the_drives_while_the_clock_waits(pairs):
    pair = pairs(threaded=True, overrides={'can.lockstep_timeout': 0.5})
    master, emulator = pair.master, pair.emulator
    master.boot()
    for _ in range(30):
        master.cycle()
    synced = emulator.clock()
    end = time.monotonic() + 1.2  # more than twice the lockstep timeout
    while time.monotonic() < end:
        master.keep_alive()  # what can_driver's kick does while it waits for the controller
        time.sleep(0.05)
    assert emulator.lockstep and emulator.clock() == synced
    assert not any(EMCY_HEARTBEAT in d.sent_emcy for d in emulator.drives.values())
    master.cycle()
    assert not master.faults, [f.describe() for f in master.faults]


def test_boot_without_a_drive_fails_within_the_lockstep_timeout(pairs):
    pair = pairs(threaded=True, overrides={'can.lockstep_timeout': 0.5},
                 emulated_ids=(1, 2, 3))
    start = time.monotonic()
    with pytest.raises(DriveTimeoutError) as err:
        pair.master.boot()
    assert time.monotonic() - start < 3.0
    assert 'no boot-up from drive node 4 (winch_4)' in str(err.value)
    assert 'can.lockstep_timeout = 0.5 s of wall time' in str(err.value)
