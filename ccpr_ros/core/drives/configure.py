# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Configuring one drive by SDO: checks, mode, PDOs, heartbeats and the drive-side fail-safe.

:func:`configure_drive` is a plan of SDO requests (a generator run by
:class:`~ccpr_ros.core.drives.sdo.SdoJob`, at boot and again after the drive power-cycled):

1. device type (0x1000, low 16 bits = the profile's CiA profile) and supported modes (0x6502);
2. quick-stop option (0x605A) where the drive supports the profile's value; otherwise the
   drive's own value is read and the consequence logged;
3. mode of operation (0x6060), confirmed on 0x6061;
4. PDOs: every RPDO and TPDO the drive has (the count comes from its EDS or from the drive)
   is read first and written only where it differs: RPDO1 and TPDO1.. carry the profile's
   layout on every SYNC, the others are disabled. A fixed (read-only) mapping is accepted when
   it already is the wanted one and refused otherwise, naming the drive, object and sub-index;
5. heartbeat producer (0x1017) and consumer of the driver's heartbeat (0x1016);
6. the drive-side fail-safe: what the drive does when that heartbeat stops, 0x6007 abort
   connection option (``can.failsafe.abort_connection_option``: quick stop by default) and,
   where present, 0x1029:1 error behaviour. Every value written is read back.

A drive without 0x1016 or 0x6007 is configured but marked (:attr:`DriveConfig.failsafe_missing`):
the master refuses to enable it unless ``can.failsafe.external_watchdog`` is true.
"""

from __future__ import annotations

import dataclasses

from canopen import objectdictionary as od

from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.cia402 import Mode
from ccpr_ros.core.drives.profile import (DriveProfile, MAX_PDO, PDO_NOT_VALID, pdo_count,
                                          RPDO_COM, RPDO_MAP, SYNCHRONOUS, TPDO_COM, TPDO_MAP)
from ccpr_ros.core.drives.sdo import optional, Plan, read, SdoAbort, write, ABORT_READ_ONLY
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.rig.errors import DriveError

ABORT_CONNECTION_OPTIONS = {0: 'no action (it keeps its last target)', 1: 'fault',
                            2: 'disable voltage', 3: 'quick stop'}
QUICK_STOP_OPTIONS = {
    0: 'disable the drive function (coast, brakes)', 1: 'slow down on the slow-down ramp, then '
    'switch off', 2: 'slow down on the quick-stop ramp, then switch off (brakes)',
    3: 'slow down on the current limit, then switch off', 4: 'slow down on the voltage limit, '
    'then switch off', 5: 'slow down on the slow-down ramp and stay in Quick Stop Active',
    6: 'slow down on the quick-stop ramp and stay in Quick Stop Active',
    7: 'slow down on the current limit and stay in Quick Stop Active',
    8: 'slow down on the voltage limit and stay in Quick Stop Active'}
MODE_CONFIRM_READS = 5  # reads of 0x6061 before the mode counts as not taken


@dataclasses.dataclass
class DriveConfig:
    """What configuring one drive found."""

    quick_stop_option: int | None = None  # the drive's 0x605A after configuration
    failsafe_missing: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)  # logged as warnings
    writes: int = 0  # SDO writes it took (0 for a drive already configured)


@dataclasses.dataclass(frozen=True)
class PdoPlan:
    """The wanted state of one PDO: ``layout`` None = disabled."""

    kind: str  # 'RPDO' or 'TPDO'
    number: int  # 1-based
    com: int
    mapping: int
    cob_id: int
    entries: tuple[int, ...] | None


def _has(dictionary: od.ObjectDictionary | None, index: int, subindex: int) -> bool:
    if dictionary is None:
        return True
    if index not in dictionary:
        return False
    obj = dictionary[index]
    return isinstance(obj, od.ODVariable) or subindex in obj


def pdo_plans(profile: DriveProfile, mode: Mode, node_id: int,
              dictionary: od.ObjectDictionary | None) -> list[PdoPlan]:
    """The wanted PDOs: RPDO1 and TPDO1.. with the profile's layouts, every other one
    disabled. ``dictionary`` (an EDS) gives the PDO counts; without it the drive is asked."""
    plans = []
    for kind, com, mapping, layouts, base in (
            ('RPDO', RPDO_COM, RPDO_MAP, (profile.rpdo[mode],), 0x200),
            ('TPDO', TPDO_COM, TPDO_MAP, profile.tpdo[mode], 0x180)):
        count = pdo_count(dictionary, com) if dictionary is not None else MAX_PDO // 2
        for n in range(max(count, len(layouts))):
            layout = layouts[n] if n < len(layouts) else None
            cob = base + 0x100 * n + node_id if n < 4 else 0
            plans.append(PdoPlan(kind, n + 1, com + n, mapping + n, cob,
                                 layout.mapping if layout is not None else None))
    return plans


def configure_drive(who: str, node_id: int, profile: DriveProfile, settings: CanSettings,
                    dictionary: od.ObjectDictionary | None = None) -> Plan:
    """The SDO plan of the module docstring; returns a :class:`DriveConfig`.

    :param dictionary: the drive's EDS dictionary, if the profile has one (objects it lacks are
        not asked for; the PDO counts are its).
    :raises DriveError: naming the drive and the object (from the running job).
    """
    mode = settings.mode
    obj = profile.objects
    config = DriveConfig()

    def named(name: str, value: int | None = None):
        spec = obj[name]
        op = read if value is None else write
        args = (spec.name.replace('_', ' '), spec.index, spec.subindex, spec.code)
        return op(*args) if value is None else op(*args, value)

    dev = yield named('device_type')
    if dev & 0xFFFF != profile.device_profile:
        raise DriveError(f'{who}: device type 0x{dev:08X} is profile {dev & 0xFFFF}, not CiA '
                         f'{profile.device_profile}')
    modes = yield named('supported_modes')
    if not modes >> cia402.SUPPORTED_MODE_BIT[mode] & 1:
        have = [m.name for m, b in cia402.SUPPORTED_MODE_BIT.items() if modes >> b & 1]
        raise DriveError(f'{who}: mode {mode.name} is not supported (0x6502 = 0x{modes:08X}; '
                         f'cyclic modes offered: {have or "none"}); choose can.mode from those')

    # quick-stop option: only where the drive takes the profile's value
    wanted = profile.quick_stop_option
    spec = obj.get('quick_stop_option')
    if wanted is not None and spec is not None and _has(dictionary, spec.index, spec.subindex):
        current = yield from optional(named('quick_stop_option'))
        if current is None:
            config.notes.append(f'{who}: no quick-stop option code 0x605A: on a quick stop it '
                                f'does what its firmware does; make sure the brakes hold')
        elif current != wanted:
            try:
                yield named('quick_stop_option', wanted)
                config.writes += 1
                current = yield named('quick_stop_option')
            except SdoAbort as exc:
                config.notes.append(
                    f'{who}: refuses quick-stop option {wanted} (0x{exc.code:08X}); it keeps '
                    f'{current}: on a quick stop it will '
                    f'{QUICK_STOP_OPTIONS.get(current, "do what its firmware does")}')
        config.quick_stop_option = current

    # mode of operation, confirmed on 0x6061
    yield named('modes_of_operation', int(mode))
    config.writes += 1
    shown = None
    for _ in range(MODE_CONFIRM_READS):
        shown = yield named('modes_display')
        if shown == int(mode):
            break
    else:
        raise DriveError(f'{who}: accepted 0x6060 = {int(mode)} ({mode.name}) but 0x6061 '
                         f'shows mode {shown}: it would ignore its {mode.name} targets; check '
                         f'that the drive allows the mode in this state and firmware')

    ended = set()  # kinds of PDO the drive has no more of
    for plan in pdo_plans(profile, mode, node_id, dictionary):
        if plan.kind not in ended and not (yield from _configure_pdo(who, plan, config)):
            ended.add(plan.kind)

    producer_ms = round(settings.drive_heartbeat_period * 1e3)
    yield from _write_checked(who, named('heartbeat_producer'), producer_ms, config)
    consumer = settings.master_node_id << 16 | round(settings.drive_consumer_timeout * 1e3)
    spec = obj['heartbeat_consumer']
    if not _has(dictionary, spec.index, spec.subindex) or not (
            yield from _write_optional(who, named('heartbeat_consumer'), consumer, config)):
        config.failsafe_missing.append('heartbeat consumer 0x1016 (the drive cannot notice that '
                                       'the driver is gone)')
    spec = obj.get('abort_connection_option')
    option = settings.abort_connection_option
    if spec is None or not _has(dictionary, spec.index, spec.subindex) or not (
            yield from _write_optional(who, named('abort_connection_option'), option, config)):
        config.failsafe_missing.append('abort connection option 0x6007 (on a lost heartbeat it '
                                       'would keep its last torque)')
    spec = obj.get('error_behaviour')
    if spec is not None and _has(dictionary, spec.index, spec.subindex):
        yield from _write_optional(who, named('error_behaviour'), settings.communication_error,
                                   config)
    return config


def _write_checked(who: str, op, value: int, config: DriveConfig) -> Plan:
    """Read; write where different; read back."""
    current = yield op
    if current != value:
        yield dataclasses.replace(op, value=value)
        config.writes += 1
        current = yield op
        if current != value:
            raise DriveError(f'{who}: {op.name} reads back {current}, wrote {value}')


def _write_optional(who: str, op, value: int, config: DriveConfig) -> Plan:
    """:func:`_write_checked` for an object the drive may lack; returns whether it has it."""
    try:
        yield from _write_checked(who, op, value, config)
    except SdoAbort as exc:
        if exc.missing:
            return False
        raise
    return True


def _configure_pdo(who: str, plan: PdoPlan, config: DriveConfig) -> Plan:
    """Read one PDO, write what differs, read it back; ``False`` if the drive lacks it."""
    name = f'{plan.kind}{plan.number}'
    cob_op = read(f'{name} COB-ID', plan.com, 1, 'I')
    try:
        cob = yield cob_op
    except SdoAbort as exc:
        if exc.missing and plan.entries is None:
            return False
        raise
    if plan.entries is None:  # not used: disabled
        if not cob & PDO_NOT_VALID:
            try:
                yield dataclasses.replace(cob_op, value=cob | PDO_NOT_VALID)
            except SdoAbort as exc:
                raise DriveError(f'{who}: cannot disable {name} ({exc.op.name}, abort '
                                 f'0x{exc.code:08X}); the driver needs it off') from None
            config.writes += 1
            if not (yield cob_op) & PDO_NOT_VALID:
                raise DriveError(f'{who}: {name} is still enabled after it was disabled')
        return True
    trans_op = read(f'{name} transmission type', plan.com, 2, 'B')
    count_op = read(f'{name} mapping count', plan.mapping, 0, 'B')
    trans = yield trans_op
    count = yield count_op
    entries = []
    for sub in range(1, count + 1):
        entries.append((yield read(f'{name} mapping', plan.mapping, sub, 'I')))
    want = plan.entries
    if cob & PDO_NOT_VALID == 0 and cob & 0x7FF == plan.cob_id and trans == SYNCHRONOUS \
            and tuple(entries) == want:
        return True  # already what the driver needs: nothing written
    have = f'{[hex(e) for e in entries]}'
    try:
        if not cob & PDO_NOT_VALID:
            yield dataclasses.replace(cob_op, value=cob | PDO_NOT_VALID)
            config.writes += 1
        if tuple(entries) != want:
            yield dataclasses.replace(count_op, value=0)
            for sub, entry in enumerate(want, start=1):
                yield write(f'{name} mapping', plan.mapping, sub, 'I', entry)
            yield dataclasses.replace(count_op, value=len(want))
            config.writes += 2 + len(want)
        if trans != SYNCHRONOUS:
            yield dataclasses.replace(trans_op, value=SYNCHRONOUS)
            config.writes += 1
        yield dataclasses.replace(cob_op, value=plan.cob_id)
        config.writes += 1
    except SdoAbort as exc:
        fixed = ' (a fixed mapping)' if exc.code == ABORT_READ_ONLY else ''
        raise DriveError(f'{who}: {name} cannot be configured{fixed}: {exc.op.name} refused '
                         f'0x{exc.code:08X}; it maps {have}, the driver needs '
                         f'{[hex(e) for e in want]} (pdo in drive_profile.yaml) with '
                         f'COB-ID 0x{plan.cob_id:X}, transmission type {SYNCHRONOUS}') from None
    got_cob = yield cob_op
    got_trans = yield trans_op
    got_count = yield count_op
    got_entries = []
    for sub in range(1, got_count + 1):
        got_entries.append((yield read(f'{name} mapping', plan.mapping, sub, 'I')))
    if (got_cob & (PDO_NOT_VALID | 0x7FF), got_trans, tuple(got_entries)) != \
            (plan.cob_id, SYNCHRONOUS, want):
        raise DriveError(f'{who}: {name} reads back COB-ID 0x{got_cob:X}, type {got_trans}, '
                         f'mapping {[hex(e) for e in got_entries]}; wrote COB-ID '
                         f'0x{plan.cob_id:X}, type {SYNCHRONOUS}, mapping '
                         f'{[hex(e) for e in want]}')
    return True
