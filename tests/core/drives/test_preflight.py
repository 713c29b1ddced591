# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Preflight (core/drives/preflight.py, ccpr_preflight) against emulated drives on python-can's
virtual bus: the values printed are the drives', a missing drive and a mode the drive does not
support are reported, the EDS comparison, and not one write or NMT command goes on the bus."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import struct

import can
import canopen
import pytest

from ccpr_ros.core.drives import preflight
from ccpr_ros.core.drives.emulator import DriveOptions, EmulatedRig
from ccpr_ros.core.drives.profile import load_profile, standard_dictionary
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.tools import preflight as preflight_tool

_channels = itertools.count()
VENDOR, PRODUCT, REVISION = 0x000000AB, 0x00001234, 0x00010002
CSP_ONLY = 1 << 7


class Frames(can.Listener):
    """Every frame on the channel, as a third party sees it."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface='virtual', channel=channel)
        self.frames: list[can.Message] = []
        self.notifier = can.Notifier(self.bus, [self])

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()

    def sdo_requests(self) -> list[can.Message]:
        return [m for m in self.frames if 0x601 <= m.arbitration_id <= 0x67F]

    def writes(self) -> list[can.Message]:
        """SDO downloads (initiate: command specifier 1, segment: 0) and NMT commands."""
        return [m for m in self.frames if m.arbitration_id == 0
                or (m in self.sdo_requests() and m.data[0] >> 5 in (0, 1))]


def _add_identity(drive, serial: int, vendor: int = VENDOR) -> None:
    """The 0x1018 record of a real drive (the built-in dictionary has none)."""
    record = canopen.objectdictionary.ODRecord('identity object', 0x1018)
    for sub, name, value in ((0, 'highest sub-index', 4), (1, 'vendor id', vendor),
                             (2, 'product code', PRODUCT), (3, 'revision number', REVISION),
                             (4, 'serial number', serial)):
        var = canopen.objectdictionary.ODVariable(name, 0x1018, sub)
        var.data_type = canopen.objectdictionary.UNSIGNED8 if sub == 0 \
            else canopen.objectdictionary.UNSIGNED32
        var.access_type = 'ro'
        var.default = value
        record.add_member(var)
    drive.node.object_dictionary.add_object(record)


@pytest.fixture
def drives():
    """Drives 1, 2 and 4 of the configured 1-4 (3 is missing); 2 offers csp only (the
    configured mode is cst); 4 has no heartbeat consumer 0x1016."""
    channel = f'ccpr_preflight_{os.getpid()}_{next(_channels)}'
    settings = load_can_settings(overrides={'can.interface': 'virtual', 'can.channel': channel,
                                            'can.sdo_timeout': 0.1, 'can.sdo_retries': 1})
    profile = load_profile()
    frames = Frames(channel)
    rig = EmulatedRig(load_rig(), settings, profile, can.Bus(interface='virtual',
                                                             channel=channel),
                      node_ids=(1, 2, 4), options={4: DriveOptions(no_heartbeat_consumer=True)})
    for node_id, drive in rig.drives.items():
        _add_identity(drive, serial=1000 + node_id)
    rig.drives[2].node.set_data(0x6502, 0, struct.pack('<I', CSP_ONLY))
    rig.start()
    try:
        yield settings, profile, frames, rig
    finally:
        rig.close()
        frames.close()


def test_scan_reports_each_drive_a_missing_one_and_a_mode_it_does_not_take(drives):
    settings, profile, frames, _ = drives
    bus = can.Bus(interface='virtual', channel=settings.channel)
    try:
        report = preflight.scan(bus, settings, profile, listen=0.05)
    finally:
        bus.shutdown()
    one, two, three, four = report.drives
    assert [d.node_id for d in report.drives] == [1, 2, 3, 4]
    assert one.present and one.ok and one.mode_accepted
    assert one.values['vendor'] == VENDOR and one.values['product'] == PRODUCT
    assert one.values['revision'] == REVISION and one.values['serial'] == 1001
    assert one.values['device_type'] == 0x00020192 and one.modes() == ['csp', 'csv', 'cst']
    assert one.values['heartbeat_producer'] == 0 and 'heartbeat_consumer' in one.values
    assert one.values['abort_connection_option'] == 0
    assert two.present and not two.mode_accepted and two.modes() == ['csp']
    assert any('can.mode cst is not supported (0x6502 = 0x00000080; cyclic modes offered: csp)'
               in p for p in two.problems), two.problems
    assert not three.present and three.missing == {'device_type': 'no answer'}
    assert 'no answer from node 3' in three.problems[0]
    assert four.mode_accepted and 'heartbeat_consumer' not in four.values
    assert four.missing['heartbeat_consumer'] == 'no such object'
    assert any('no heartbeat consumer 0x1016: the driver will refuse to enable it' in p
               for p in four.problems)
    assert not report.ok and report.others == [] and report.syncs == 0
    text = preflight.table(report)
    print(text)
    assert 'node 1 (winch_1): OK' in text
    assert ('vendor id 0x000000AB, product code 0x00001234, revision number 0x00010002, '
            'serial number 1001') in text
    assert 'device type  0x00020192 (CiA 402)' in text and 'modes        csp csv cst' in text
    assert 'node 2 (winch_2): PROBLEM' in text and 'mode cst     NOT accepted' in text
    assert 'node 3 (winch_3): MISSING' in text
    assert '3 of 4 drives need attention: node 2, 3, 4' in text
    # read only: uploads (command specifier 2) and nothing else
    requests = frames.sdo_requests()
    assert requests and all(m.data[0] >> 5 == 2 for m in requests), requests
    assert frames.writes() == []
    assert {m.arbitration_id for m in requests} == {0x601, 0x602, 0x603, 0x604}


def test_identity_and_device_type_against_the_eds(drives, tmp_path):
    settings, profile, frames, rig = drives
    dictionary = standard_dictionary(profile, 1)
    dictionary.device_information.vendor_number = VENDOR
    dictionary.device_information.product_number = PRODUCT
    dictionary.device_information.revision_number = REVISION
    eds = tmp_path / 'drive.eds'
    canopen.export_od(dictionary, str(eds), 'eds')
    _add_identity(rig.drives[4], serial=1004, vendor=0xBAD)  # replaces drive 4's record
    bus = can.Bus(interface='virtual', channel=settings.channel)
    try:
        report = preflight.scan(bus, settings, dataclasses.replace(profile, eds=str(eds)),
                                listen=0.0)
    finally:
        bus.shutdown()
    assert [d.eds for d in report.drives] == ['match', 'match', 'no EDS configured', 'mismatch']
    assert any('vendor 0x00000BAD (EDS 0x000000AB)' in p for p in report.drives[3].problems)
    assert frames.writes() == []


def test_the_console_script_prints_the_table_and_json_with_exit_codes(drives, capsys):
    settings, *_ = drives
    argv = ['--interface', 'virtual', '--channel', settings.channel, '--timeout', '0.1',
            '--listen', '0']
    assert preflight_tool.main(argv) == preflight_tool.EXIT_PROBLEM
    out = capsys.readouterr().out
    assert 'node 3 (winch_3): MISSING' in out and 'node 1 (winch_1): OK' in out
    assert preflight_tool.main([*argv, '--json']) == preflight_tool.EXIT_PROBLEM
    document = json.loads(capsys.readouterr().out)
    assert document['mode'] == 'cst' and document['ok'] is False
    assert [d['present'] for d in document['drives']] == [True, True, False, True]
    assert document['drives'][0]['values']['serial'] == 1001
    assert preflight_tool.main(['--interface', 'socketcan', '--channel', 'nosuchcan9',
                                '--listen', '0']) == preflight_tool.EXIT_NO_BUS
    assert "CAN interface 'nosuchcan9' does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        preflight_tool.parse_args(['--eds', '/nonexistent.eds'])
    assert stop.value.code == 2


def test_all_drives_present_is_exit_0(capsys):
    channel = f'ccpr_preflight_{os.getpid()}_{next(_channels)}'
    settings = load_can_settings(overrides={'can.interface': 'virtual', 'can.channel': channel})
    rig = EmulatedRig(load_rig(), settings, load_profile(),
                      can.Bus(interface='virtual', channel=channel))
    rig.start()
    try:
        code = preflight_tool.main(['--interface', 'virtual', '--channel', channel,
                                    '--listen', '0'])
    finally:
        rig.close()
    out = capsys.readouterr().out
    assert code == 0, out
    assert 'all configured drives answer and take the configured mode' in out
