# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""udp_multicast on loopback only, and the master's own frames told from another process's.

The bus joins its group on ``lo`` only (``/proc/net/igmp``), sends on ``lo`` with a hop limit
of 0, drops its own echoes and names the sender of every other frame; a second process that
sends RPDOs and SYNC on the same channel is named by the master, which quick-stops the drives in
the cycle that receives the frame (lockstep: the frames wait in the socket, so the bound is
exact), and the emulated drives, which follow one master on this bus, ignore it. All traffic
here stays on loopback.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time

import can
from can.interfaces.udp_multicast.utils import pack_message
import numpy as np
import pytest

from ccpr_ros.core.drives.bus import (ECHOES, LoopbackMulticastBus, frame_origin,
                                      multicast_devices, open_bus, parse_udp_channel)
from ccpr_ros.core.drives.cia402 import State
from ccpr_ros.core.drives.emulator import EmulatedRig
from ccpr_ros.core.drives.frames import FOREIGN
from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.model.readout import rope_tensions
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import DriveError

pytest.importorskip('msgpack', reason="python-can's udp_multicast interface needs msgpack")

PORT = 20000 + os.getpid() % 20000


def _group(k: int) -> str:
    """A group of this test process alone (others on this host use python-can's default)."""
    return f'239.201.{os.getpid() % 250}.{k}'


def test_the_group_is_joined_on_lo_only_and_frames_go_out_on_lo():
    group = _group(1)
    settings = load_can_settings(overrides={'can.interface': 'udp_multicast',
                                            'can.channel': f'{group}:{PORT}'})
    bus = open_bus(settings)
    try:
        assert isinstance(bus, LoopbackMulticastBus)
        assert multicast_devices(group) == {'lo'}
        assert bus.bound_to_lo  # SO_BINDTODEVICE is permitted here
        tx = bus._multicast._tx
        assert socket.inet_ntoa(tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                              4)) == '127.0.0.1'
        assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert bus.own_address[0] == '127.0.0.1' and bus.own_address[1] != PORT
    finally:
        bus.shutdown()
    assert multicast_devices(group) == set()  # left with the socket


def test_channels_that_cannot_stay_on_loopback_are_refused():
    assert parse_udp_channel('239.74.163.2') == ('239.74.163.2', 43113)
    assert parse_udp_channel('239.74.163.2:30001') == ('239.74.163.2', 30001)
    with pytest.raises(DriveError, match=r"IPv6 group: .*lo has no IPv6 multicast route"):
        parse_udp_channel('ff15:7079:7468:6f6e:6465:6d6f:6d63:6173')
    with pytest.raises(DriveError, match=r'10\.0\.0\.1 is not a multicast address'):
        parse_udp_channel('10.0.0.1:4000')
    with pytest.raises(DriveError, match=r"port '99999' is not in 1\.\.65535"):
        parse_udp_channel('239.1.2.3:99999')
    with pytest.raises(DriveError, match=r"'vcan0' is not a multicast group"):
        open_bus(load_can_settings(overrides={'can.interface': 'udp_multicast',
                                              'can.channel': 'vcan0'}))


def test_own_echoes_are_dropped_and_every_other_frame_names_its_sender():
    group = _group(2)
    a, b = LoopbackMulticastBus(group, PORT), LoopbackMulticastBus(group, PORT)
    try:
        a.send(can.Message(arbitration_id=0x080, data=b'', is_extended_id=False))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x080
        assert frame_origin(b) == f'127.0.0.1:{a.own_address[1]}'
        assert a.recv(0.2) is None and a.own_echoes == 1
    finally:
        a.shutdown()
        b.shutdown()
    assert frame_origin(can.Bus(interface='virtual', channel='trust_x')) is None
    assert frame_origin(can.Bus(interface='virtual', channel='trust_x',
                                receive_own_messages=True)) == ECHOES


def test_a_datagram_from_a_non_loopback_address_is_refused(monkeypatch, caplog):
    bus = LoopbackMulticastBus(_group(3), PORT)
    frame = pack_message(can.Message(arbitration_id=0x201, data=b'\x0f\x00',
                                               is_extended_id=False))
    datagrams = [(frame, ('192.0.2.7', 43113), 0.0), None]
    monkeypatch.setattr(bus._multicast, 'recv', lambda timeout: datagrams.pop(0))
    try:
        assert bus.recv(0.0) is None
        assert bus.refused == 1 and bus.refused_from == '192.0.2.7'
        assert 'refused a datagram from 192.0.2.7: loopback only' in caplog.text
    finally:
        bus.shutdown()


_INTRUDER = textwrap.dedent('''
    import struct, sys
    import can
    from ccpr_ros.core.drives.bus import LoopbackMulticastBus
    bus = LoopbackMulticastBus(sys.argv[1], int(sys.argv[2]))
    print(bus.own_address[1], flush=True)
    torque = struct.pack('<Hh', 0x000F, 1000)  # enable operation, +100 % rated torque
    bus.send(can.Message(arbitration_id=0x201, data=torque, is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x080, data=b'', is_extended_id=False))
    bus.shutdown()
''')


class _UdpPair:
    """A lockstep master and lockstep emulated drives (served by a thread) on two loopback
    buses of one channel, as ``ccpr_drive_emulator --lockstep`` and can_driver would be."""

    def __init__(self, tmp_path, group: str) -> None:
        self.rig = load_rig()
        self.settings = load_can_settings(overrides={
            'can.interface': 'udp_multicast', 'can.channel': f'{group}:{PORT}',
            'can.homing.file': str(tmp_path / 'home.yaml')})
        profile = load_profile()
        drives_bus = open_bus(self.settings)
        drives_bus.follow_one_master(self.settings.node_ids)  # as ccpr_drive_emulator does
        self.emulator = EmulatedRig(self.rig, self.settings, profile, drives_bus,
                                    lockstep=True)
        self.master = CanMaster(self.rig, self.settings, profile, lockstep=True)
        self.emulator.start()

    def close(self) -> None:
        self.master.shutdown()
        self.emulator.close()


def test_an_intruder_process_is_named_and_trips_the_master_in_the_cycle_it_arrives(tmp_path):
    group = _group(4)
    pair = _UdpPair(tmp_path, group)
    master, emulator = pair.master, pair.emulator
    try:
        master.boot()
        for _ in range(3):
            master.cycle()
        assert master.set_home()[0]
        assert master.request_enable(True)[0]
        for _ in range(300):  # 0.6 s of simulated time, enabled: the echoes never trip it
            master.set_voltage_command(emulator.plant.hold_voltage)
            master.cycle()
        assert master.enabled and not master.faults, [t.describe() for t in master.faults]
        assert master.bus.own_echoes > 1000 and master.decoder.foreign == 0
        cycles_before = master.counters.cycles
        intruder = subprocess.run([sys.executable, '-c', _INTRUDER, group, str(PORT)],
                                  capture_output=True, text=True, timeout=60)
        assert intruder.returncode == 0, intruder.stderr
        port = int(intruder.stdout.split()[0])
        master.set_voltage_command(emulator.plant.hold_voltage)
        master.cycle()  # the intruder's frames wait in the socket: this cycle takes them
        trips = [t for t in master.faults if t.cause == FOREIGN]
        print(f'intruder 127.0.0.1:{port}: {len(trips)} trips within '
              f'{master.counters.cycles - cycles_before} cycle: '
              + '; '.join(t.describe() for t in trips))
        assert master.counters.cycles - cycles_before == 1
        assert {t.source for t in trips} >= {'drive 1 (winch_1)', 'CAN bus'}
        assert all(f'from 127.0.0.1:{port}' in t.detail for t in trips)
        assert any('RPDO1 of drive 1 (winch_1)' in t.detail for t in trips)
        assert any(t.detail.startswith('SYNC') for t in trips)
        assert master.decoder.foreign_senders == {f'127.0.0.1:{port}': 2}
        assert not master.enabled
        for _ in range(20):
            master.cycle()
        assert {d.state for d in emulator.drives.values()} <= {
            State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED}
    finally:
        pair.close()


def test_the_emulator_tool_opens_its_bus_on_lo(tmp_path):
    group = _group(5)
    channel = f'{group}:{PORT}'
    proc = subprocess.Popen([sys.executable, '-m', 'ccpr_ros.tools.drive_emulator',
                             '--interface', 'udp_multicast', '--channel', channel,
                             '--seconds', '30'], stdout=subprocess.PIPE, text=True)
    try:
        assert 'emulating drives' in proc.stdout.readline()
        assert multicast_devices(group) == {'lo'}
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_the_emulated_drives_follow_one_master_until_it_stops_them_or_goes_silent():
    group = _group(6)
    master, intruder, drives = (LoopbackMulticastBus(group, PORT) for _ in range(3))
    drives.follow_one_master((1, 2, 3, 4), release_after=2.0)
    sync = can.Message(arbitration_id=0x080, data=b'', is_extended_id=False)
    tpdo = can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=False)

    def heard(sender, msg, wait=0.05):  # short: a wait is the master's silence too
        sender.send(msg)
        got = drives.recv(wait)
        return got is not None and frame_origin(drives) == f'127.0.0.1:{sender.own_address[1]}'

    try:
        assert heard(master, sync)
        assert not heard(intruder, sync) and not heard(intruder, can.Message(
            arbitration_id=0x201, data=b'\x0f\x00\xe8\x03', is_extended_id=False))
        assert heard(intruder, tpdo)  # what drives send is not a master's
        assert drives.ignored == {f'127.0.0.1:{intruder.own_address[1]}': 2}
        assert heard(master, can.Message(arbitration_id=0x000, data=b'\x02\x00',
                                         is_extended_id=False))  # NMT stop all: released
        assert heard(intruder, sync)  # the next master (a restarted driver)
        assert not heard(master, sync)
        time.sleep(2.1)  # the new master silent longer than release_after
        assert heard(master, sync)
    finally:
        for bus in (master, intruder, drives):
            bus.shutdown()


_FLOOD = textwrap.dedent('''
    import struct, sys, time
    import can
    from ccpr_ros.core.drives.bus import LoopbackMulticastBus
    bus = LoopbackMulticastBus(sys.argv[1], int(sys.argv[2]))
    print(bus.own_address[1], flush=True)
    end = time.monotonic() + float(sys.argv[3])
    k = 0
    while time.monotonic() < end:  # enable operation and +-100 % torque on every drive, SYNC
        torque = 1000 if (k // 50) % 2 == 0 else -1000
        for nid in (1, 2, 3, 4):
            bus.send(can.Message(arbitration_id=0x200 + nid,
                                 data=struct.pack('<Hh', 0x000F, torque), is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x080, data=b'', is_extended_id=False))
        k += 1
        time.sleep(0.002)
    bus.shutdown()
    print(k, flush=True)
''')


def test_a_flooding_intruder_neither_moves_the_rig_nor_goes_unnamed(tmp_path):
    """The attack of the issue: another process sends enable and +-100 % torque to every drive
    and SYNC at 500 Hz for 1.5 s while the rig is enabled and held."""
    group = _group(7)
    pair = _UdpPair(tmp_path, group)
    master, emulator = pair.master, pair.emulator
    plant = emulator.plant
    try:
        master.boot()
        for _ in range(3):
            master.cycle()
        assert master.set_home()[0] and master.request_enable(True)[0]
        for _ in range(100):
            master.set_voltage_command(plant.hold_voltage)
            master.cycle()
        assert master.enabled and not master.faults
        start = plant.state.position.copy()
        flood = subprocess.Popen([sys.executable, '-c', _FLOOD, group, str(PORT), '1.5'],
                                 stdout=subprocess.PIPE, text=True)
        port = int(flood.stdout.readline())
        tensions, cycles, tripped_at = [], 0, None
        while flood.poll() is None or cycles < 50:
            master.set_voltage_command(plant.hold_voltage)
            master.cycle()
            cycles += 1
            tensions.append(rope_tensions(plant.state, plant.name).max())
            if tripped_at is None and master.faults:
                tripped_at = cycles
        sent = int(flood.stdout.read().split()[0])
        moved = np.linalg.norm(plant.state.position - start)
        sender = f'127.0.0.1:{port}'
        print(f'intruder sent {sent} rounds (4 RPDOs + SYNC); master tripped in cycle '
              f'{tripped_at}; drives ignored {emulator.bus.ignored.get(sender, 0)} frames; '
              f'max tension {max(tensions):.1f} N; carrier moved {1e3 * moved:.2f} mm')
        assert sent > 50
        assert tripped_at == 1
        assert master.faults[0].cause == FOREIGN and sender in master.faults[0].detail
        assert emulator.bus.ignored[sender] >= sent  # nothing of it reached the drives
        assert max(tensions) < pair.rig.rope.tension_max
        assert moved < 0.005
    finally:
        pair.close()
