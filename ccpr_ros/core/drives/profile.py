# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The drive profile: which CANopen objects the driver uses, the PDO layout per mode, and the
object dictionary (built from the standard CiA 301/402 objects, or read from the drive's EDS).

Read from ``config/drive_profile.yaml``. The same object dictionary serves the master's
``canopen.RemoteNode`` (SDO client, PDO configuration) and the emulator's ``canopen.LocalNode``
(SDO server), so both ends agree on types by construction.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path
import struct
from typing import Any, Mapping

import canopen
from canopen import objectdictionary as od

from ccpr_ros.core.drives.cia402 import Mode, MODE_BY_NAME
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.rig.files import load_yaml_file, MAX_EDS_BYTES, read_text_file

#: type name in drive_profile.yaml -> (canopen data type, bits, struct code)
TYPES = {
    'u8': (od.UNSIGNED8, 8, 'B'), 'i8': (od.INTEGER8, 8, 'b'),
    'u16': (od.UNSIGNED16, 16, 'H'), 'i16': (od.INTEGER16, 16, 'h'),
    'u32': (od.UNSIGNED32, 32, 'I'), 'i32': (od.INTEGER32, 32, 'i'),
}
#: objects every profile must name (the EDS check asks only for those a mode and option use)
REQUIRED_OBJECTS = (
    'device_type', 'heartbeat_consumer', 'heartbeat_producer', 'controlword', 'statusword',
    'modes_of_operation', 'modes_display', 'position_actual', 'target_torque', 'target_position',
    'target_velocity', 'supported_modes')
#: objects the driver reads or writes in every mode (the PDO layout's come on top)
CORE_OBJECTS = ('device_type', 'heartbeat_producer', 'controlword', 'statusword',
                'modes_of_operation', 'modes_display', 'supported_modes')
#: objects the driver uses where the drive has them (missing ones are reported, see configure)
OPTIONAL_OBJECTS = ('heartbeat_consumer', 'abort_connection_option', 'error_behaviour',
                    'quick_stop_option')
TARGET_OF_MODE = {Mode.CST: 'target_torque', Mode.CSV: 'target_velocity',
                  Mode.CSP: 'target_position'}
PDO_NOT_VALID = 1 << 31
RPDO_COM, RPDO_MAP, TPDO_COM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
N_PDO = 4  # PDOs of the built-in dictionary (RPDO/TPDO 1..4 of the predefined connection set)
MAX_PDO = 512  # CiA 301: RPDO 0x1400-0x15FF, TPDO 0x1800-0x19FF
SYNCHRONOUS = 1  # PDO transmission type: on every SYNC


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One CANopen object the driver reads or writes."""

    name: str
    index: int
    subindex: int
    type: str

    @property
    def bits(self) -> int:
        """Size [bit]."""
        return TYPES[self.type][1]

    @property
    def code(self) -> str:
        """``struct`` format character."""
        return TYPES[self.type][2]

    @property
    def mapping(self) -> int:
        """PDO mapping entry: index << 16 | subindex << 8 | bits."""
        return self.index << 16 | self.subindex << 8 | self.bits


@dataclasses.dataclass(frozen=True)
class PdoLayout:
    """The objects of one PDO, in order, and their packed form."""

    objects: tuple[ObjectSpec, ...]

    @property
    def struct(self) -> struct.Struct:
        """Little-endian packing of the objects (CANopen is little-endian)."""
        return struct.Struct('<' + ''.join(o.code for o in self.objects))

    @property
    def size(self) -> int:
        """Payload [byte]."""
        return self.struct.size

    @property
    def names(self) -> tuple[str, ...]:
        """Object names in order."""
        return tuple(o.name for o in self.objects)

    @property
    def mapping(self) -> tuple[int, ...]:
        """Mapping entries as written to 0x16xx/0x1Axx."""
        return tuple(o.mapping for o in self.objects)


@dataclasses.dataclass(frozen=True)
class DriveProfile:
    """Objects, PDO layouts and emulator settings of the drive (``drive_profile.yaml``).

    :ivar tpdo: per mode, the TPDOs the driver maps (TPDO1, TPDO2, ...); the first starts with
        the statusword and every drive answers each SYNC with all of them.
    """

    objects: Mapping[str, ObjectSpec]
    rpdo: Mapping[Mode, PdoLayout]
    tpdo: Mapping[Mode, tuple[PdoLayout, ...]]
    device_profile: int
    quick_stop_option: int | None
    eds: str
    emulator: Mapping[str, float]
    path: str

    def used_objects(self, mode: Mode) -> tuple[str, ...]:
        """Names of the objects the driver needs from a drive in ``mode``."""
        names = list(CORE_OBJECTS) + list(self.rpdo[mode].names)
        for layout in self.tpdo[mode]:
            names += layout.names
        return tuple(dict.fromkeys(n for n in names if n in self.objects))

    def missing_in(self, dictionary: od.ObjectDictionary) -> dict[str, list[str]]:
        """Per mode (``'cst'``, ...), the objects it needs that ``dictionary`` lacks."""
        out = {}
        for name, mode in MODE_BY_NAME.items():
            specs = [self.objects[n] for n in self.used_objects(mode)]
            out[name] = [f'{o.name} 0x{o.index:04X}:{o.subindex}' for o in specs
                         if not _has(dictionary, o.index, o.subindex)]
            for index in (RPDO_COM, RPDO_MAP, TPDO_COM, TPDO_MAP):
                if index not in dictionary:
                    out[name].append(f'PDO object 0x{index:04X}')
        return out

    def object_dictionary(self, node_id: int, mode: Mode | None = None) -> od.ObjectDictionary:
        """A fresh object dictionary for one node (EDS if configured, else standard objects).

        :param mode: with an EDS, require the objects this mode uses (None: no check).
        :raises ConfigError: if the EDS cannot be read or lacks an object ``mode`` uses (the
            message lists what each mode lacks).
        """
        if not self.eds:
            return standard_dictionary(self, node_id)
        # EDS files are INI text (CiA 306); vendors write ASCII or Latin-1.
        text = read_text_file(self.eds, 'EDS file', MAX_EDS_BYTES, ('utf-8', 'latin-1'))
        try:
            stream = io.StringIO(text)
            stream.name = str(self.eds)  # canopen picks the format by the file suffix
            dictionary = canopen.import_od(stream, node_id)
        except Exception as exc:  # canopen raises many kinds for a bad file
            raise ConfigError(f'cannot read EDS {self.eds!r}: {exc}') from exc
        if mode is not None:
            missing = self.missing_in(dictionary)
            chosen = next(k for k, m in MODE_BY_NAME.items() if m is mode)
            if missing[chosen]:
                per_mode = '; '.join(f'{k}: {", ".join(v) or "nothing"}'
                                     for k, v in missing.items())
                raise ConfigError(f'EDS {self.eds!r} lacks objects that mode {chosen} uses: '
                                  f'{", ".join(missing[chosen])} (missing per mode: '
                                  f'{per_mode})')
        return dictionary


def pdo_count(dictionary: od.ObjectDictionary, com: int) -> int:
    """How many PDOs of a kind the dictionary declares (consecutive from ``com``)."""
    n = 0
    while n < MAX_PDO // 2 and com + n in dictionary:
        n += 1
    return n


def _has(dictionary: od.ObjectDictionary, index: int, subindex: int) -> bool:
    if index not in dictionary:
        return False
    obj = dictionary[index]
    return isinstance(obj, od.ODVariable) or subindex in obj


def _variable(name: str, index: int, subindex: int, data_type: int, access: str = 'rw',
              default: int | None = None, mappable: bool = False) -> od.ODVariable:
    var = od.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    var.pdo_mappable = mappable
    return var


def standard_dictionary(profile: DriveProfile, node_id: int) -> od.ObjectDictionary:
    """Standard CiA 301 communication objects and the profile's CiA 402 objects.

    The factory PDO setting (what the driver must overwrite at boot): RPDO1 = controlword,
    RPDO2 = controlword + target position, TPDO1 = statusword on change (type 255),
    TPDO2 = position + velocity on every SYNC; 3 and 4 disabled.
    """
    dictionary = od.ObjectDictionary()
    dictionary.node_id = node_id
    for spec in profile.objects.values():
        if spec.index in (0x1016, 0x1029):
            continue
        data_type = TYPES[spec.type][0]
        access = 'ro' if spec.name in ('statusword', 'position_actual', 'velocity_actual',
                                       'torque_actual', 'modes_display', 'device_type',
                                       'supported_modes', 'error_register') else 'rw'
        default = {'device_type': 0x00020192, 'supported_modes': 0x0000_0380,
                   'heartbeat_producer': 0, 'quick_stop_option': 2, 'max_torque': 3000,
                   'rated_torque': 500, 'abort_connection_option': 0}.get(spec.name, 0)
        dictionary.add_object(_variable(spec.name, spec.index, spec.subindex, data_type,
                                        access, default, mappable=spec.index >= 0x6000))
    consumer = od.ODArray('heartbeat consumer time', 0x1016)
    consumer.add_member(_variable('number of entries', 0x1016, 0, od.UNSIGNED8, 'ro', 1))
    consumer.add_member(_variable('consumer 1', 0x1016, 1, od.UNSIGNED32, 'rw', 0))
    dictionary.add_object(consumer)
    behaviour = od.ODArray('error behaviour', 0x1029)
    behaviour.add_member(_variable('number of entries', 0x1029, 0, od.UNSIGNED8, 'ro', 1))
    behaviour.add_member(_variable('communication error', 0x1029, 1, od.UNSIGNED8, 'rw', 0))
    dictionary.add_object(behaviour)
    factory_r = {1: ['controlword'], 2: ['controlword', 'target_position']}
    factory_t = {1: ['statusword'], 2: ['position_actual', 'velocity_actual']}
    for n in range(N_PDO):
        for com, mapping, base, factory, trans in (
                (RPDO_COM, RPDO_MAP, 0x200, factory_r, 255),
                (TPDO_COM, TPDO_MAP, 0x180, factory_t, 1 if n == 1 else 255)):
            cob = base + 0x100 * n + node_id
            names = factory.get(n + 1, [])
            record = od.ODRecord(f'PDO communication {com + n:04X}', com + n)
            record.add_member(_variable('highest sub-index', com + n, 0, od.UNSIGNED8, 'ro', 5))
            record.add_member(_variable('COB-ID', com + n, 1, od.UNSIGNED32, 'rw',
                                        cob if names else cob | PDO_NOT_VALID))
            record.add_member(_variable('transmission type', com + n, 2, od.UNSIGNED8, 'rw',
                                        trans))
            record.add_member(_variable('inhibit time', com + n, 3, od.UNSIGNED16, 'rw', 0))
            record.add_member(_variable('event timer', com + n, 5, od.UNSIGNED16, 'rw', 0))
            dictionary.add_object(record)
            array = od.ODRecord(f'PDO mapping {mapping + n:04X}', mapping + n)
            array.add_member(_variable('number of entries', mapping + n, 0, od.UNSIGNED8, 'rw',
                                       len(names)))
            for sub in range(1, 9):
                value = profile.objects[names[sub - 1]].mapping if sub <= len(names) else 0
                array.add_member(_variable(f'entry {sub}', mapping + n, sub, od.UNSIGNED32,
                                           'rw', value))
            dictionary.add_object(array)
    return dictionary


def _layout(names: Any, objects: Mapping[str, ObjectSpec], where: str) -> PdoLayout:
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ConfigError(f'{where} must be a list of objects (or, for tpdo, a list of such '
                          f'lists), got {names!r}')
    unknown = [n for n in names if n not in objects]
    if unknown:
        raise ConfigError(f'{where} names unknown objects {unknown}; known: {sorted(objects)}')
    layout = PdoLayout(tuple(objects[n] for n in names))
    if layout.size > 8:
        raise ConfigError(f'{where} is {layout.size} bytes; a classical CAN frame carries at '
                          f'most 8')
    return layout


def default_profile_path() -> Path:
    """The shipped ``drive_profile.yaml``."""
    from ccpr_ros.core.rig.config import default_config_dir
    return default_config_dir() / 'drive_profile.yaml'


def load_profile(path: str | Path | None = None) -> DriveProfile:
    """Read and check a drive profile file (default: the shipped one).

    :raises ConfigError: naming the bad entry and what is valid.
    """
    path = Path(path) if path else default_profile_path()
    document = load_yaml_file(path, 'drive profile')
    if not isinstance(document, dict):
        raise ConfigError(f'drive profile {path} must be a mapping')
    return profile_from_dict(document, str(path))


def profile_from_dict(document: Mapping[str, Any], path: str = '<dict>') -> DriveProfile:
    """Build a :class:`DriveProfile` from the parsed YAML document."""
    objects: dict[str, ObjectSpec] = {}
    for name, entry in (document.get('objects') or {}).items():
        if not (isinstance(entry, (list, tuple)) and len(entry) == 3
                and isinstance(entry[0], int) and isinstance(entry[1], int)
                and entry[2] in TYPES):
            raise ConfigError(f'{path}: objects.{name} must be [index, subindex, type] with '
                              f'type one of {sorted(TYPES)}, got {entry!r}')
        objects[name] = ObjectSpec(name, int(entry[0]), int(entry[1]), entry[2])
    missing = [n for n in REQUIRED_OBJECTS if n not in objects]
    if missing:
        raise ConfigError(f'{path}: objects lacks {", ".join(missing)}')
    rpdo: dict[Mode, PdoLayout] = {}
    tpdo: dict[Mode, tuple[PdoLayout, ...]] = {}
    for mode_name, mode in MODE_BY_NAME.items():
        entry = (document.get('pdo') or {}).get(mode_name)
        if not isinstance(entry, dict):
            raise ConfigError(f'{path}: pdo.{mode_name} must give rpdo and tpdo lists')
        where = f'{path}: pdo.{mode_name}'
        rpdo[mode] = _layout(entry.get('rpdo'), objects, f'{where}.rpdo')
        names = entry.get('tpdo')
        lists = names if isinstance(names, list) and names and all(
            isinstance(n, list) for n in names) else [names]
        tpdo[mode] = tuple(_layout(n, objects, f'{where}.tpdo[{k}]' if len(lists) > 1
                                   else f'{where}.tpdo') for k, n in enumerate(lists))
        need = TARGET_OF_MODE[mode]
        if rpdo[mode].names[:1] != ('controlword',) or need not in rpdo[mode].names:
            raise ConfigError(f'{where}.rpdo must start with controlword and hold {need}, got '
                              f'{list(rpdo[mode].names)}')
        mapped = [n for layout in tpdo[mode] for n in layout.names]
        if tpdo[mode][0].names[:1] != ('statusword',) or 'position_actual' not in mapped:
            raise ConfigError(f'{where}.tpdo must start with statusword and hold '
                              f'position_actual, got {[list(t.names) for t in tpdo[mode]]}')
        if len(mapped) != len(set(mapped)):
            raise ConfigError(f'{where}.tpdo maps an object twice: {mapped}')
    qso = document.get('quick_stop_option', None)
    if qso is not None and (not isinstance(qso, int) or not -32768 <= qso <= 32767):
        raise ConfigError(f'{path}: quick_stop_option must be an integer or null, got {qso!r}')
    eds = document.get('eds') or ''
    if eds and not Path(eds).is_file():
        raise ConfigError(f'{path}: eds = {eds!r} is not a file')
    emulator = {k: float(v) for k, v in (document.get('emulator') or {}).items()}
    return DriveProfile(objects=objects, rpdo=rpdo, tpdo=tpdo,
                        device_profile=int(document.get('device_profile', 402)),
                        quick_stop_option=qso, eds=str(eds), emulator=emulator, path=path)
