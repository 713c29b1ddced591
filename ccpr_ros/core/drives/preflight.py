# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Preflight: are the drives on the bus the ones the configuration expects? Read-only.

For each configured node id (``can.node_ids``) the drive's object dictionary is read by SDO
upload (canopen's blocking SDO client): device type (0x1000), identity (0x1018: vendor id,
product code, revision, serial number), supported drive modes (0x6502), heartbeat producer
time (0x1017) and the drive-side fail-safe objects the driver would set, heartbeat consumer
(0x1016:1) and abort connection option (0x6007). Nothing is written and no NMT command is sent:
the drives stay in the NMT state and the CiA 402 state they are in, so preflight can run next
to a rig that is powered but not in use (never next to a running driver: both would talk SDO
to the same drives).

Each drive's answers are then judged as :mod:`.configure` will judge them at boot: the device
type must be of the profile's CiA profile (``device_profile``), the configured ``can.mode``
must be among the supported modes, and without 0x1016 or 0x6007 the driver refuses to enable
the drive unless ``can.failsafe.external_watchdog`` is set. With an EDS in the drive profile
(``eds``), the identity and the device type are compared with the EDS's ``[DeviceInfo]`` and
its 0x1000 default. Besides, every node heard on the bus meanwhile that is not configured is
listed (a drive with a wrong node id).
"""

from __future__ import annotations

import dataclasses
import struct
import time
from typing import Any

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from ccpr_ros.core.drives.cia402 import Mode, SUPPORTED_MODE_BIT
from ccpr_ros.core.drives.profile import DriveProfile
from ccpr_ros.core.drives.sdo import abort_meaning, MISSING
from ccpr_ros.core.drives.settings import CanSettings

#: (key, what, index, subindex, struct code) read from every drive, in this order; the CiA 402
#: objects take their index from the drive profile where it names them
IDENTITY = (('vendor', 'vendor id', 0x1018, 1, 'I'), ('product', 'product code', 0x1018, 2, 'I'),
            ('revision', 'revision number', 0x1018, 3, 'I'),
            ('serial', 'serial number', 0x1018, 4, 'I'))
PROFILE_OBJECTS = (('device_type', 'device type'), ('supported_modes', 'supported modes'),
                   ('heartbeat_producer', 'heartbeat producer time'),
                   ('heartbeat_consumer', 'heartbeat consumer time'),
                   ('abort_connection_option', 'abort connection option'))
DEFAULT_INDEX = {'device_type': (0x1000, 0, 'I'), 'supported_modes': (0x6502, 0, 'I'),
                 'heartbeat_producer': (0x1017, 0, 'H'), 'heartbeat_consumer': (0x1016, 1, 'I'),
                 'abort_connection_option': (0x6007, 0, 'h')}
ABORT_CONNECTION = {0: 'no action', 1: 'fault', 2: 'disable voltage', 3: 'quick stop'}
_STRUCT = {'B': 1, 'b': 1, 'H': 2, 'h': 2, 'I': 4, 'i': 4}


@dataclasses.dataclass
class DriveReport:
    """What one configured node id answered, and the verdicts."""

    node_id: int
    joint: str
    present: bool = False
    values: dict[str, int] = dataclasses.field(default_factory=dict)
    #: per object key, why it has no value (``no such object``, an abort's meaning, no answer)
    missing: dict[str, str] = dataclasses.field(default_factory=dict)
    #: what will stop the driver from booting or enabling this drive
    problems: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    mode_accepted: bool = False
    eds: str = 'no EDS configured'

    @property
    def ok(self) -> bool:
        return self.present and not self.problems

    def modes(self) -> list[str]:
        """The cyclic modes of 0x6502 (csp, csv, cst)."""
        bits = self.values.get('supported_modes')
        if bits is None:
            return []
        return [mode.name.lower() for mode, bit in sorted(SUPPORTED_MODE_BIT.items(),
                                                           key=lambda kv: kv[1])
                if bits >> bit & 1]


@dataclasses.dataclass
class PreflightReport:
    """The whole bus: a report per configured drive and the unexpected nodes heard."""

    settings: CanSettings
    drives: list[DriveReport]
    others: list[int]  # node ids heard on the bus that are not configured
    syncs: int = 0  # SYNC frames heard meanwhile: a master is running on this bus

    @property
    def ok(self) -> bool:
        return all(drive.ok for drive in self.drives)


class _Uploads:
    """The SDO uploads of one node (canopen's client), each object's answer or why not."""

    def __init__(self, network: canopen.Network, node_id: int, timeout: float,
                 retries: int) -> None:
        self.node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = timeout
        self.node.sdo.MAX_RETRIES = retries + 1  # canopen counts the first request too
        # canopen aborts a timed-out transfer with a frame to the node; a silent node needs none
        # and a slow one may yet answer: preflight sends nothing but upload requests
        self.node.sdo.abort = lambda abort_code=0: None

    def read(self, index: int, subindex: int, code: str) -> tuple[int | None, str]:
        """``(value, '')``, or ``(None, why)``: ``'no answer'`` when the node is silent."""
        try:
            data = self.node.sdo.upload(index, subindex)
        except SdoAbortedError as exc:
            code_ = exc.code
            if code_ in MISSING:
                return None, 'no such object'
            return None, f'abort 0x{code_:08X} ({abort_meaning(code_)})'
        except SdoCommunicationError:
            return None, 'no answer'
        size = _STRUCT[code]
        if len(data) < size:
            return None, f'{len(data)} bytes, expected {size}'
        return struct.unpack_from('<' + code, data)[0], ''


def _objects(profile: DriveProfile) -> list[tuple[str, str, int, int, str]]:
    out = []
    for key, what in PROFILE_OBJECTS:
        spec = profile.objects.get(key)
        index, sub, code = (spec.index, spec.subindex, spec.code) if spec is not None \
            else DEFAULT_INDEX[key]
        out.append((key, what, index, sub, code))
    return out[:1] + list(IDENTITY) + out[1:]


def _eds_expectation(profile: DriveProfile, node_id: int) -> dict[str, int] | None:
    """Identity and device type the EDS declares (``None``: no EDS in the profile)."""
    if not profile.eds:
        return None
    dictionary = profile.object_dictionary(node_id)  # raises ConfigError for a bad file
    info = dictionary.device_information
    expected = {'vendor': info.vendor_number, 'product': info.product_number,
                'revision': info.revision_number}
    if 0x1000 in dictionary:
        expected['device_type'] = dictionary[0x1000].default
    return {key: value for key, value in expected.items() if value is not None}


def judge(report: DriveReport, settings: CanSettings, profile: DriveProfile,
          eds: dict[str, int] | None) -> None:
    """The verdicts of one drive, as :mod:`.configure` will reach them at boot."""
    v = report.values
    mode: Mode = settings.mode
    name = mode.name.lower()
    device = v.get('device_type')
    if device is None:
        report.problems.append(f'device type 0x1000: {report.missing.get("device_type")}')
        profile_ok = False
    else:
        profile_ok = device & 0xFFFF == profile.device_profile
        if not profile_ok:
            report.problems.append(f'device type 0x{device:08X} is profile {device & 0xFFFF}, '
                                   f'not CiA {profile.device_profile}')
    bits = v.get('supported_modes')
    if bits is None:
        report.problems.append(f'supported modes 0x6502: {report.missing.get("supported_modes")}'
                               f': mode {name} cannot be checked')
        supported = False
    else:
        supported = bool(bits >> SUPPORTED_MODE_BIT[mode] & 1)
        if not supported:
            report.problems.append(f'can.mode {name} is not supported (0x6502 = 0x{bits:08X}; '
                                   f'cyclic modes offered: {", ".join(report.modes()) or "none"})')
    report.mode_accepted = profile_ok and supported
    failsafe = [what for key, what in (('heartbeat_consumer', 'heartbeat consumer 0x1016'),
                                       ('abort_connection_option',
                                        'abort connection option 0x6007'))
                if key not in v]
    if failsafe:
        text = f'no {" and no ".join(failsafe)}'
        if settings.external_watchdog:
            report.notes.append(f'{text}: enable allowed by can.failsafe.external_watchdog')
        else:
            report.problems.append(f'{text}: the driver will refuse to enable it (set '
                                   f'can.failsafe.external_watchdog if another watchdog stops '
                                   f'the drives)')
    missing_identity = [what for key, what, *_ in IDENTITY if key not in v]
    if missing_identity:
        report.notes.append(f'identity 0x1018 incomplete: no {", ".join(missing_identity)}')
    if eds is not None:
        wrong = [f'{key} 0x{v[key]:08X} (EDS 0x{value:08X})' for key, value in eds.items()
                 if key in v and v[key] != value]
        unknown = [key for key in eds if key not in v]
        if wrong:
            report.eds = 'mismatch'
            report.problems.append(f'not the drive of the EDS {profile.eds}: '
                                   + ', '.join(wrong))
        elif unknown:
            report.eds = 'unchecked'
            report.notes.append(f'EDS match unchecked: the drive gave no {", ".join(unknown)}')
        else:
            report.eds = 'match'


def scan(bus: can.BusABC, settings: CanSettings, profile: DriveProfile,
         listen: float = 0.2) -> PreflightReport:
    """Read every configured drive (SDO uploads only) and judge it; see the module docstring.

    :param bus: an open python-can bus (the caller owns it).
    :param listen: [s] to keep listening afterwards for nodes that are not configured.
    :raises ccpr_ros.core.rig.errors.ConfigError: if the profile's EDS cannot be read.
    """
    network = canopen.Network(bus)
    syncs = _SyncCounter()
    network.listeners.append(syncs)
    network.connect()
    try:
        drives = []
        for winch, node_id in enumerate(settings.node_ids):
            eds = _eds_expectation(profile, node_id)
            report = DriveReport(node_id, f'winch_{winch + 1}')
            uploads = _Uploads(network, node_id, settings.sdo_timeout, settings.sdo_retries)
            for key, what, index, sub, code in _objects(profile):
                value, why = uploads.read(index, sub, code)
                if why == 'no answer' and not report.present:
                    report.missing[key] = why
                    break  # a silent node: the first object tells
                report.present = True
                if value is None:
                    report.missing[key] = why
                else:
                    report.values[key] = value
            if report.present:
                judge(report, settings, profile, eds)
            else:
                report.problems.append(f'no answer from node {node_id} (SDO 0x1000 within '
                                       f'{settings.sdo_timeout:g} s, {settings.sdo_retries} '
                                       f'retries): not on the bus, not powered or another id')
            drives.append(report)
        deadline = time.monotonic() + listen
        while time.monotonic() < deadline:
            time.sleep(0.02)
        others = sorted(set(network.scanner.nodes) - set(settings.node_ids)
                        - {settings.master_node_id})
        return PreflightReport(settings, drives, others, syncs.count)
    finally:
        _stop_notifier(network)


class _SyncCounter(can.Listener):
    """Counts SYNC frames (0x080, no data)."""

    def __init__(self) -> None:
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x080 and not msg.is_error_frame and msg.dlc == 0:
            self.count += 1


def _stop_notifier(network: canopen.Network) -> None:
    """Stop canopen's notifier but leave the caller's bus open."""
    if network.notifier is not None:
        network.notifier.stop()
        network.notifier = None


def describe_value(key: str, report: DriveReport) -> str:
    """One value as the table prints it (``-`` with the reason where there is none)."""
    v = report.values
    if key not in v:
        why = report.missing.get(key, '')
        return 'none' if why == 'no such object' else (why or '?')
    value = v[key]
    if key == 'device_type':
        return f'0x{value:08X} (CiA {value & 0xFFFF})'
    if key == 'supported_modes':
        return ' '.join(report.modes()) or f'none (0x{value:08X})'
    if key == 'heartbeat_producer':
        return f'{value} ms' if value else 'off'
    if key == 'heartbeat_consumer':
        if value & 0xFFFF == 0:
            return 'off'
        return f'node {value >> 16 & 0x7F}, {value & 0xFFFF} ms'
    if key == 'abort_connection_option':
        return f'{value} ({ABORT_CONNECTION.get(value, "vendor specific")})'
    if key == 'serial':
        return str(value)
    return f'0x{value:08X}'


def table(report: PreflightReport) -> str:
    """The report as text: a block per drive, then the problems and the unexpected nodes."""
    s = report.settings
    lines = [f'bus {s.interface}:{s.channel}, configured mode {s.mode.name.lower()}, drives '
             f'{", ".join(map(str, s.node_ids))} (read only: SDO uploads, no NMT, no write)']
    rows = (('identity', None), ('device type', 'device_type'),
            ('modes', 'supported_modes'), ('heartbeat', 'heartbeat_producer'),
            ('0x1016', 'heartbeat_consumer'), ('0x6007', 'abort_connection_option'))
    for drive in report.drives:
        lines.append('')
        if not drive.present:
            lines.append(f'node {drive.node_id} ({drive.joint}): MISSING')
            lines += [f'  problem: {text}' for text in drive.problems]
            continue
        verdict = 'OK' if drive.ok else 'PROBLEM'
        lines.append(f'node {drive.node_id} ({drive.joint}): {verdict}')
        for label, key in rows:
            if key is None and not any(k in drive.values for k, *_ in IDENTITY):
                text = f'none ({drive.missing.get("vendor", "?")} 0x1018)'
            elif key is None:
                text = ', '.join(f'{what} {describe_value(k, drive)}'
                                 for k, what, *_ in IDENTITY)
            else:
                text = describe_value(key, drive)
            lines.append(f'  {label:<12} {text}')
        lines.append(f'  {"EDS":<12} {drive.eds}')
        accepted = 'accepted' if drive.mode_accepted else 'NOT accepted'
        lines.append(f'  {"mode " + s.mode.name.lower():<12} {accepted}')
        lines += [f'  problem: {text}' for text in drive.problems]
        lines += [f'  note: {text}' for text in drive.notes]
    lines.append('')
    if report.syncs:
        lines.append(f'warning: {report.syncs} SYNC frames heard: a driver or master is running '
                     f'on this bus; stop it before trusting this preflight')
    if report.others:
        lines.append(f'also heard on the bus, not configured: node '
                     f'{", ".join(map(str, report.others))} (a drive with another id?)')
    bad = [d.node_id for d in report.drives if not d.ok]
    lines.append('all configured drives answer and take the configured mode' if not bad
                 else f'{len(bad)} of {len(report.drives)} drives need attention: node '
                 f'{", ".join(map(str, bad))}')
    return '\n'.join(lines)


def report_dict(report: PreflightReport) -> dict[str, Any]:
    """The report as plain data (``ccpr_preflight --json``)."""
    return {'interface': report.settings.interface, 'channel': report.settings.channel,
            'mode': report.settings.mode.name.lower(), 'ok': report.ok,
            'others': report.others, 'syncs': report.syncs,
            'drives': [{'node_id': d.node_id, 'joint': d.joint, 'present': d.present,
                        'values': d.values, 'missing': d.missing, 'modes': d.modes(),
                        'mode_accepted': d.mode_accepted, 'eds': d.eds,
                        'problems': d.problems, 'notes': d.notes} for d in report.drives]}
