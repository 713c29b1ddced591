# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Who sends SYNC (the kernel on SocketCAN, the driver loop elsewhere), and the per-drive
counts of late cycles and late RPDOs."""

from __future__ import annotations

import os
from pathlib import Path
import time
from types import SimpleNamespace

import can
from can.interfaces.socketcan import SocketcanBus
from can.interfaces.virtual import VirtualBus
import numpy as np
import pytest

from ccpr_ros.core.drives.cia402 import Mode
from ccpr_ros.core.drives.emulator import EmulatedRig
from ccpr_ros.core.drives.frames import DriveStatus, FrameDecoder, SYNC_ID
from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.drives.sync import KERNEL, LOOP, SyncProducer, has_periodic_service
from ccpr_ros.core.rig.config import load_rig

PERIOD = 0.002


class _ServiceBus(VirtualBus):
    """A virtual bus whose ``send_periodic`` counts as the interface's own service (as
    SocketCAN's broadcast manager does), here python-can's thread under another name."""

    def _send_periodic_internal(self, msgs, period, duration=None, autostart=True,
                                modifier_callback=None):
        return can.BusABC._send_periodic_internal(self, msgs, period, duration, autostart,
                                                  modifier_callback)


def _fake_master(bus, lockstep=False, after_sync=None):
    decoder = SimpleNamespace(sync_no=0, kernel_sync=False, on_sync=None)
    out = SimpleNamespace(sync=can.Message(arbitration_id=SYNC_ID, data=b'',
                                           is_extended_id=False),
                          sync_times=np.full(64, np.nan), last_sync_send=None)
    return SimpleNamespace(bus=bus, lockstep=lockstep, after_sync=after_sync, decoder=decoder,
                           out=out, clock=time.monotonic)


def test_only_an_interface_service_counts_not_pythons_thread():
    # the virtual bus's send_periodic is python-can's software thread: not a service
    assert not has_periodic_service(can.Bus(interface='virtual', channel='sync_choice'))
    assert has_periodic_service(SocketcanBus.__new__(SocketcanBus))  # the kernel's BCM
    producer = SyncProducer(PERIOD)
    master = _fake_master(can.Bus(interface='virtual', channel='sync_choice'))
    assert producer.in_cycle(master)
    assert producer.kind == LOOP and 'VirtualBus has no periodic-send service' in \
        producer.describe()
    assert not master.decoder.kernel_sync


def test_lockstep_and_in_process_drives_keep_sync_in_the_cycle():
    for kwargs in ({'lockstep': True}, {'after_sync': lambda: None}):
        bus = _ServiceBus(channel='sync_lockstep')
        producer = SyncProducer(PERIOD)
        assert producer.in_cycle(_fake_master(bus, **kwargs))
        assert 'SYNC is the clock' in producer.describe()
        bus.shutdown()


def test_a_bus_with_a_service_sends_sync_itself_and_the_decoder_counts_it():
    bus = _ServiceBus(channel='sync_service')
    listener = can.Bus(interface='virtual', channel='sync_service')
    producer = SyncProducer(PERIOD * 10)
    master = _fake_master(bus)
    try:
        assert not producer.in_cycle(master)  # the cycle's frames leave SYNC out
        assert producer.kind == KERNEL and master.decoder.kernel_sync
        assert 'every 20 ms' in producer.describe()
        time.sleep(0.5)
        syncs = 0
        while (msg := listener.recv(0.0)) is not None:
            syncs += msg.arbitration_id == SYNC_ID
        print(f'periodic SYNCs in 0.5 s at 20 ms: {syncs}')
        assert 15 <= syncs <= 30
    finally:
        producer.stop()
        assert not master.decoder.kernel_sync and producer.kind is None
        bus.shutdown()
        listener.shutdown()


def test_kernel_syncs_received_count_the_cycle_and_never_trip():
    faults = []
    profile = load_profile()
    drives = [DriveStatus(1, 'winch_1')]
    decoder = FrameDecoder(drives, profile.tpdo[Mode.CST], Mode.CST, {SYNC_ID, 0x201},
                           lambda *a: faults.append(a), lambda *a: None, lambda *a: None)
    sync = can.Message(arbitration_id=SYNC_ID, data=b'', is_extended_id=False)
    decoder.kernel_sync = True
    seen = []
    decoder.on_sync = lambda: seen.append(decoder.sync_no)
    for _ in range(3):
        decoder.handle(sync, 0.0)
    assert decoder.sync_no == 3 and seen == [1, 2, 3] and not faults
    decoder.kernel_sync = False  # the loop sends SYNC: one from the bus is another master's
    decoder.handle(sync, 0.0, '127.0.0.1:5000')
    assert decoder.foreign == 1 and faults[0][1] == 'foreign frame'
    assert 'SYNC (0x080, data -) from 127.0.0.1:5000' in faults[0][2]


def test_late_cycles_and_late_rpdos_are_counted_per_drive():
    drives = [DriveStatus(n, f'winch_{n}') for n in (1, 2)]
    loop = SyncProducer(PERIOD)
    loop.kind = LOOP
    # sends at 0, 1, 2, 4, 5, 8 periods: two late cycles (the gaps of 2 and 3 periods)
    for k, t in enumerate((0, 1, 2, 4, 5, 8)):
        loop.rpdos_sent(t * PERIOD, k, drives)
    assert [(d.late_cycles, d.late_rpdo) for d in drives] == [(2, 0), (2, 0)]
    kernel = SyncProducer(PERIOD)
    kernel.kind = KERNEL
    drives = [DriveStatus(1, 'winch_1')]
    # the kernel's SYNC count at each send: 1, 2, 4 (one SYNC found the old RPDO), 7 (two)
    for t, sync_no in ((1, 1), (2, 2), (4, 4), (7, 7)):
        kernel.rpdos_sent(t * PERIOD, sync_no, drives)
    assert drives[0].late_rpdo == 3 and drives[0].late_cycles == 2


@pytest.mark.skipif(not Path('/sys/class/net/vcan0').exists(),
                    reason='no vcan0 on this machine (this kernel has no vcan module); '
                    'sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && '
                    'sudo ip link set up vcan0')
def test_kernel_sync_on_vcan0_runs_through_a_stalled_loop(tmp_path):  # pragma: no cover
    rig = load_rig()
    settings = load_can_settings(overrides={
        'can.interface': 'socketcan', 'can.channel': 'vcan0',
        'can.homing.file': str(tmp_path / f'h{os.getpid()}.yaml'),
        'can.max_lost_tpdo': 1000, 'can.heartbeat.drive_timeout': 1.0})
    emulator = EmulatedRig(rig, settings, load_profile(),
                           can.Bus(interface='socketcan', channel='vcan0'))
    emulator.start()
    master = CanMaster(rig, settings)
    try:
        master.boot()
        master.cycle()
        assert master.sync.kind == KERNEL, master.sync.describe()
        before = master.counters.syncs
        time.sleep(0.2)  # the loop stalls; the kernel keeps sending SYNC
        master.cycle()
        stalled = master.counters.syncs - before
        print(f'kernel SYNCs during a 0.2 s stall of the loop: {stalled}')
        assert stalled >= 0.15 / rig.control.period
        assert all(d.late_cycles == 1 and d.late_rpdo >= stalled - 2 for d in master.drives)
    finally:
        master.shutdown()
        emulator.close()
