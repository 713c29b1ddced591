# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CANopen master for the four winch drives: boot, PDO set-up, SYNC cycle, CiA 402, safety.

Built on ``canopen.Network`` and ``canopen.RemoteNode`` (NMT, SDO client, PDO mapping by SDO),
with what python canopen lacks added here:

* boot that waits for every drive's boot-up with a deadline and names the missing node;
* heartbeats both ways: the master produces one that every drive consumes (0x1016), so a drive
  stops itself when the computer or the bus dies, and the master times out each drive's;
* a CiA 402 state machine advanced one transition per cycle (:mod:`.cia402`), never blocking;
* a safety layer: command watchdog, lost heartbeat, EMCY, statusword fault, bus error,
  winch angle and speed limits from the workspace. Any of them quick-stops ALL drives (a cable
  robot cannot run on three ropes) and latches until :meth:`CanMaster.reset_faults`.

Threads: boot runs with canopen's notifier thread (SDO needs it); afterwards the master reads
the bus itself in :meth:`CanMaster.cycle`, which the node's timer calls once per control period.
One cycle: read every waiting frame, check, advance the state machines, send one RPDO per drive,
then SYNC (drives latch the RPDO on it and answer with one TPDO each).
"""

from __future__ import annotations

import dataclasses
import enum
import logging
from pathlib import Path
import struct
import time
from typing import Callable

import can
import canopen
from canopen.emcy import EmcyError
import numpy as np

from ccpr_ros.core import kinematics
from ccpr_ros.core.actuator import ActuatorModel
from ccpr_ros.core.can import cia402
from ccpr_ros.core.can.busload import BusLoad, cyclic_bus_load
from ccpr_ros.core.can.cia402 import Goal, Mode, State
from ccpr_ros.core.can.profile import (DriveProfile, load_profile, PDO_NOT_VALID, RPDO_COM,
                                       RPDO_MAP, SYNCHRONOUS, TARGET_OF_MODE, TPDO_COM,
                                       TPDO_MAP, N_PDO)
from ccpr_ros.core.can.safety import home_offsets, load_home, save_home, winch_limits
from ccpr_ros.core.can.settings import CanSettings
from ccpr_ros.core.can.units import DeviceUnits
from ccpr_ros.core.config import Rig
from ccpr_ros.core.errors import (CcprError, ConfigError, DriveError, DriveFaultError,
                                  DriveTimeoutError)

logger = logging.getLogger(__name__)

SYNC_ID = 0x080
ENABLE_TIMEOUT = 1.0  # [s] all drives must reach Operation Enabled this soon after ~/enable
FAULT_RESET_CYCLES = 50  # cycles to keep trying a fault reset before giving up
MAX_FRAMES_PER_CYCLE = 1000  # bound on one drain, so a babbling node cannot stall the loop
# SocketCAN error classes (linux/can/error.h): these stop the rig; warnings are only counted
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_CRTL = 0x004
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL_SERIOUS = 0x33  # data[1]: RX/TX overflow (0x01, 0x02), error-passive (0x10, 0x20)
_EMCY = struct.Struct('<HB5s')


class Cause(enum.Enum):
    """Why the master quick-stopped the rig."""

    WATCHDOG = 'command watchdog'
    HEARTBEAT = 'drive heartbeat lost'
    EMCY = 'EMCY'
    DRIVE_FAULT = 'drive fault'
    BUS_ERROR = 'CAN bus error'
    LIMIT = 'winch limit'
    TPDO_LOST = 'no TPDO'
    NMT = 'drive left Operational'
    ENABLE = 'enable failed'


@dataclasses.dataclass(frozen=True)
class Fault:
    """One latched fault: which drive (``None`` = the bus), why, when [s of the master clock]."""

    node_id: int | None
    joint: str
    cause: Cause
    detail: str
    time: float

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        who = f'drive {self.node_id} ({self.joint})' if self.node_id is not None else 'CAN bus'
        return f'{self.cause.value}: {who}: {self.detail}'


@dataclasses.dataclass
class DriveStatus:
    """What the master knows about one drive."""

    node_id: int
    joint: str
    statusword: int = 0
    state: State | None = None
    nmt_state: int | None = None
    last_heartbeat: float | None = None
    tpdos: int = 0
    lost_tpdo: int = 0
    late_tpdo: int = 0
    consecutive_lost: int = 0
    emcy: list[tuple[int, str]] = dataclasses.field(default_factory=list)
    counts: int = 0
    torque_dev: int = 0
    fresh: bool = False
    sync_of_sample: int = -1


@dataclasses.dataclass(frozen=True)
class Feedback:
    """Winch state from the latest TPDOs, in SI.

    :ivar theta: winch angles [rad] (absolute after homing, else encoder angles from power-on).
    :ivar theta_dot: winch speeds [rad/s] from successive positions one SYNC apart.
    :ivar torque: drum torque [N m]: measured (torque actual, if mapped) else NaN.
    :ivar homed: whether ``theta`` is absolute.
    :ivar sync: number of the SYNC the newest sample belongs to.
    """

    theta: np.ndarray
    theta_dot: np.ndarray
    torque: np.ndarray
    homed: bool
    sync: int


@dataclasses.dataclass(frozen=True)
class Counters:
    """Frames the master ignored, and cycle bookkeeping."""

    cycles: int
    syncs: int
    frames_in: int
    frames_out: int
    malformed: int
    unknown: int
    bus_errors: int


def open_bus(settings: CanSettings) -> can.BusABC:
    """Open the configured python-can bus, saying clearly what is wrong if it cannot be used.

    :raises DriveError: if the interface is missing, down or cannot be opened.
    """
    ch, rate = settings.channel, settings.bitrate
    up_hint = f'sudo ip link set {ch} up type can bitrate {rate}'
    if settings.interface == 'socketcan':
        sysfs = Path('/sys/class/net') / ch
        if not sysfs.exists():
            raise DriveError(f'CAN interface {ch!r} does not exist (ip link show {ch}): plug in '
                             f'the adapter or load its kernel module, then run: {up_hint}')
        try:
            flags = int((sysfs / 'flags').read_text().strip(), 16)
        except (OSError, ValueError):
            flags = 1
        if not flags & 0x1:  # IFF_UP
            raise DriveError(f'CAN interface {ch!r} is down: run {up_hint}')
    try:
        return can.Bus(interface=settings.interface, channel=ch, bitrate=rate)
    except (can.CanError, OSError, ImportError, ValueError, NotImplementedError) as exc:
        hint = f'; run {up_hint}' if settings.interface == 'socketcan' else ''
        raise DriveError(f'cannot open CAN interface {settings.interface!r} channel {ch!r}: '
                         f'{exc}{hint}') from exc


class CanMaster:
    """The driver's protocol logic; the ``can_driver`` node calls it and converts messages.

    :param bus: an open python-can bus (default: :func:`open_bus` from the settings).
    :param clock: monotonic time source [s]; tests pass a stepped clock.
    :param after_sync: the in-process emulator's ``service``: called at the start of each cycle
        and right after each SYNC is sent; the master then reads the answers within the same
        cycle.
    """

    def __init__(self, rig: Rig, settings: CanSettings, profile: DriveProfile | None = None,
                 bus: can.BusABC | None = None, clock: Callable[[], float] = time.monotonic,
                 after_sync: Callable[[], object] | None = None) -> None:
        self.rig = rig
        self.settings = settings
        self.profile = profile if profile is not None else load_profile(
            settings.drive_profile or None)
        self.mode: Mode = settings.mode
        self.rpdo_layout = self.profile.rpdo[self.mode]
        self.tpdo_layout = self.profile.tpdo[self.mode]
        heartbeats = 1.0 / settings.master_heartbeat_period + \
            len(settings.node_ids) / settings.drive_heartbeat_period
        self.bus_load: BusLoad = cyclic_bus_load(rig.control.rate_hz, settings.bitrate,
                                                 len(settings.node_ids),
                                                 self.rpdo_layout.size, self.tpdo_layout.size,
                                                 heartbeats)
        if self.bus_load.worst_case > settings.max_bus_load:
            raise ConfigError(f'{self.bus_load.describe()} exceeds can.max_bus_load = '
                              f'{settings.max_bus_load:g}; lower control.rate_hz, raise '
                              f'can.bitrate or shorten the PDOs in {self.profile.path}')
        self.period = rig.control.period
        self.clock = clock
        self.after_sync = after_sync
        self.units = DeviceUnits.from_settings(settings, rig)
        self.actuator = ActuatorModel.from_rig(rig)
        self.limits = winch_limits(rig, settings.length_margin, settings.speed_factor)
        self.node_ids = tuple(settings.node_ids)
        n = len(self.node_ids)
        self.drives = [DriveStatus(nid, rig.joints[i]) for i, nid in enumerate(self.node_ids)]
        self._index = {nid: i for i, nid in enumerate(self.node_ids)}
        self._rpdo_codec = self.rpdo_layout.struct
        self._tpdo_codec = self.tpdo_layout.struct
        self._target_slot = self.rpdo_layout.names.index(TARGET_OF_MODE[self.mode])
        names = self.tpdo_layout.names
        self._torque_slot = names.index('torque_actual') if 'torque_actual' in names else None
        self._pos_slot = names.index('position_actual')
        self._rx: dict[int, tuple[str, int]] = {}
        for i, nid in enumerate(self.node_ids):
            self._rx[0x180 + nid] = ('tpdo', i)
            self._rx[0x080 + nid] = ('emcy', i)
            self._rx[0x700 + nid] = ('heartbeat', i)
            self._rx[0x580 + nid] = ('sdo', i)
        self._rpdo_ids = [0x200 + nid for nid in self.node_ids]
        self._rpdo_values = [0] * len(self.rpdo_layout.objects)
        self._rpdo_msgs = [can.Message(arbitration_id=cob, data=bytes(self.rpdo_layout.size),
                                       is_extended_id=False) for cob in self._rpdo_ids]
        self._sync_msg = can.Message(arbitration_id=SYNC_ID, data=b'', is_extended_id=False)
        self._heartbeat_msg = can.Message(arbitration_id=0x700 + settings.master_node_id,
                                          data=b'\x05', is_extended_id=False)  # operational
        self._bus = bus
        self._owns_bus = bus is None
        self.network: canopen.Network | None = None
        self.booted = False
        self.boot_error: str | None = None
        self.goal = Goal.DISABLED
        self.faults: list[Fault] = []
        self.last_trip: float | None = None
        self._enable_started: float | None = None
        self._active = False  # all drives in Operation Enabled: commands go through
        self._reset_cycles = 0  # cycles left in which drives in Fault get the reset edge
        self._reset_tried = False
        self._command: np.ndarray | None = None  # cst: voltages [V]
        self._setpoint: tuple[np.ndarray, np.ndarray] | None = None  # csp/csv: theta, theta_dot
        self._command_time: float | None = None
        self._enable_time: float | None = None
        self._sync_no = 0
        self._cycles = 0
        self._frames_in = 0
        self._frames_out = 0
        self._malformed = 0
        self._unknown = 0
        self._bus_errors = 0
        self._last_master_heartbeat = -np.inf
        # unit conversions are linear: their per-drive scale, from units.py, as plain floats
        self._count_scale = self.units.position_from_dev(np.ones(n)).tolist()
        self._torque_scale = self.units.torque_from_dev(np.ones(n)).tolist()
        self._raw = [0.0] * n
        self._rate = [0.0] * n
        self._prev_sync = [-1] * n
        self._theta_raw = np.zeros(n)
        self._theta_dot = np.zeros(n)
        self._fk_guess = settings.home_position.copy()
        self._fk_cache: tuple[Feedback, tuple[np.ndarray, float]] | None = None
        self.home_message = ''
        self.offsets: np.ndarray | None = None
        try:
            self.offsets = load_home(settings.home_file, self.node_ids)
        except ConfigError as exc:
            self.home_message = str(exc)
        self._feedback: Feedback | None = None
        self._monitoring = False
        self._new_sample = False
        self.last_rpdo_send: float | None = None  # time.monotonic() of the last RPDO sent
        self.last_sync_send: float | None = None  # time.monotonic() of the last SYNC sent
        self.last_rpdo_command_time: float | None = None  # command time the last RPDOs carry

    # ------------------------------------------------------------------ boot
    @property
    def bus(self) -> can.BusABC:
        """The python-can bus (opened on first use)."""
        if self._bus is None:
            self._bus = open_bus(self.settings)
        return self._bus

    def boot(self) -> None:
        """Reset, check and configure every drive, then start them (blocking; not a callback).

        NMT reset node; wait for all boot-ups (``can.boot_timeout``); per drive: device type
        (0x1000) must be CiA 402, the chosen mode must be in 0x6502; write quick-stop option,
        mode, the PDO mapping and transmission types, heartbeat producer and consumer, and read
        every one back; NMT start.

        :raises DriveTimeoutError: naming every drive that sent no boot-up.
        :raises DriveError: naming the drive and object that failed a check or an SDO.
        """
        self.booted = False
        try:
            self._boot()
        except CcprError as exc:
            self.boot_error = str(exc)
            raise
        finally:
            if self.network is not None and self.network.notifier is not None:
                self.network.notifier.stop(1.0)
                self.network.notifier = None
        self.boot_error = None
        self.booted = True
        logger.info('CAN boot complete: %s', self.bus_load.describe())

    def _boot(self) -> None:
        network = canopen.Network(self.bus)
        network.NOTIFIER_CYCLE = 0.01  # the notifier thread must stop quickly after boot
        self.network = network
        nodes = {}
        for nid in self.node_ids:
            node = canopen.RemoteNode(nid, self.profile.object_dictionary(nid))
            node.sdo.RESPONSE_TIMEOUT = self.settings.sdo_timeout
            network.add_node(node)
            nodes[nid] = node
        booted: dict[int, float] = {}

        def on_bootup(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) == 1 and data[0] == 0:
                booted[can_id - 0x700] = timestamp

        for nid in self.node_ids:
            network.subscribe(0x700 + nid, on_bootup)
        network.connect()
        network.nmt.send_command(0x81)  # reset node, broadcast
        deadline = time.monotonic() + self.settings.boot_timeout
        while len(booted) < len(self.node_ids) and time.monotonic() < deadline:
            time.sleep(0.002)
        missing = [nid for nid in self.node_ids if nid not in booted]
        for nid in self.node_ids:
            network.unsubscribe(0x700 + nid, on_bootup)
        if missing:
            names = ', '.join(f'node {nid} ({self.rig.joints[self._index[nid]]})'
                              for nid in missing)
            raise DriveTimeoutError(
                f'no boot-up from drive {names} within can.boot_timeout = '
                f'{self.settings.boot_timeout:g} s after NMT reset on '
                f'{self.settings.interface}:{self.settings.channel}; check power, wiring, '
                f'termination and the node id (can.node_ids = {list(self.node_ids)}). '
                f'No drive was enabled.')
        for nid in self.node_ids:
            self._configure(nodes[nid])
        network.nmt.send_command(0x01)  # start remote node, broadcast
        for drive in self.drives:
            drive.nmt_state = 5

    def _sdo(self, node: canopen.RemoteNode, what: str, index: int, subindex: int,
             fmt: str, value: int | None = None) -> int:
        """One SDO read (``value`` None) or write, with an error naming drive and object."""
        codec = struct.Struct('<' + fmt)
        try:
            if value is None:
                data = node.sdo.upload(index, subindex)
                return codec.unpack(data[:codec.size].ljust(codec.size, b'\x00'))[0]
            node.sdo.download(index, subindex, codec.pack(value))
            return value
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError, struct.error) as exc:
            verb = 'read' if value is None else f'write {value} to'
            raise DriveError(f'drive {node.id} ({self.rig.joints[self._index[node.id]]}): '
                             f'cannot {verb} {what} 0x{index:04X}:{subindex}: {exc}') from exc

    def _configure(self, node: canopen.RemoteNode) -> None:
        nid = node.id
        joint = self.rig.joints[self._index[nid]]
        obj = self.profile.objects
        dev = self._sdo(node, 'device type', obj['device_type'].index,
                        obj['device_type'].subindex, 'I')
        if dev & 0xFFFF != self.profile.device_profile:
            raise DriveError(f'drive {nid} ({joint}): device type 0x{dev:08X} is profile '
                             f'{dev & 0xFFFF}, not CiA {self.profile.device_profile}')
        modes = self._sdo(node, 'supported drive modes', obj['supported_modes'].index,
                          obj['supported_modes'].subindex, 'I')
        bit = cia402.SUPPORTED_MODE_BIT[self.mode]
        if not modes >> bit & 1:
            have = [m.name for m, b in cia402.SUPPORTED_MODE_BIT.items() if modes >> b & 1]
            raise DriveError(f'drive {nid} ({joint}): mode {self.mode.name} is not supported '
                             f'(0x6502 = 0x{modes:08X}; cyclic modes offered: {have or "none"}); '
                             f'choose can.mode from those')
        if self.profile.quick_stop_option is not None:
            spec = obj.get('quick_stop_option')
            if spec is not None:
                self._sdo(node, 'quick stop option code', spec.index, spec.subindex, 'h',
                          self.profile.quick_stop_option)
        spec = obj['modes_of_operation']
        self._sdo(node, 'modes of operation', spec.index, spec.subindex, 'b', int(self.mode))
        self._write_pdos(node)
        self._verify_pdos(node)
        hb_ms = round(self.settings.drive_heartbeat_period * 1e3)
        consumer = self.settings.master_node_id << 16 | round(
            self.settings.drive_consumer_timeout * 1e3)
        spec_p, spec_c = obj['heartbeat_producer'], obj['heartbeat_consumer']
        self._sdo(node, 'heartbeat producer time', spec_p.index, spec_p.subindex, 'H', hb_ms)
        self._sdo(node, 'heartbeat consumer time', spec_c.index, spec_c.subindex, 'I', consumer)
        for spec, fmt, want in ((spec_p, 'H', hb_ms), (spec_c, 'I', consumer)):
            got = self._sdo(node, spec.name, spec.index, spec.subindex, fmt)
            if got != want:
                raise DriveError(f'drive {nid} ({joint}): {spec.name} 0x{spec.index:04X} reads '
                                 f'back {got}, wrote {want}')

    def _write_pdos(self, node: canopen.RemoteNode) -> None:
        """One RPDO and one TPDO, synchronous; every other PDO disabled (via canopen PdoMap)."""
        try:
            for maps, layout, base in ((node.rpdo, self.rpdo_layout, 0x200),
                                       (node.tpdo, self.tpdo_layout, 0x180)):
                for n in range(1, N_PDO + 1):
                    pdo = maps[n]
                    pdo.cob_id = base + 0x100 * (n - 1) + node.id
                    pdo.trans_type = SYNCHRONOUS
                    pdo.clear()
                    pdo.enabled = n == 1
                    if n == 1:
                        for spec in layout.objects:
                            pdo.add_variable(spec.index, spec.subindex, spec.bits)
                    pdo.save()
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DriveError(f'drive {node.id} ({self.rig.joints[self._index[node.id]]}): '
                             f'PDO configuration failed: {exc}') from exc
        # canopen subscribed its own PdoMap handlers; the master decodes the cyclic frames
        for n in range(1, N_PDO + 1):
            for pdo in (node.tpdo[n], node.rpdo[n]):
                if pdo.cob_id in self.network.subscribers:
                    self.network.unsubscribe(pdo.cob_id)

    def read_pdo_config(self, node_id: int) -> dict[str, tuple[int, int, tuple[int, ...]]]:
        """Read the PDO configuration back by SDO: ``{'rpdo1': (cob_id, type, mapping), ...}``.

        Boot calls it to verify; tests call it too (needs the notifier: use before
        :meth:`cycle` starts, or while boot runs).
        """
        node = self.network[node_id]
        out = {}
        for kind, com, mapping in (('rpdo', RPDO_COM, RPDO_MAP), ('tpdo', TPDO_COM, TPDO_MAP)):
            for n in range(N_PDO):
                cob = self._sdo(node, f'{kind}{n + 1} COB-ID', com + n, 1, 'I')
                trans = self._sdo(node, f'{kind}{n + 1} transmission type', com + n, 2, 'B')
                count = self._sdo(node, f'{kind}{n + 1} mapping count', mapping + n, 0, 'B')
                entries = tuple(self._sdo(node, f'{kind}{n + 1} mapping', mapping + n, s, 'I')
                                for s in range(1, count + 1))
                out[f'{kind}{n + 1}'] = (cob, trans, entries)
        return out

    def _verify_pdos(self, node: canopen.RemoteNode) -> None:
        config = self.read_pdo_config(node.id)
        joint = self.rig.joints[self._index[node.id]]
        for kind, layout, base in (('rpdo', self.rpdo_layout, 0x200),
                                   ('tpdo', self.tpdo_layout, 0x180)):
            cob, trans, entries = config[f'{kind}1']
            want = (base + node.id, SYNCHRONOUS, layout.mapping)
            if (cob & 0x7FF, trans, entries) != want or cob & PDO_NOT_VALID:
                raise DriveError(
                    f'drive {node.id} ({joint}): {kind.upper()}1 reads back COB-ID 0x{cob:X}, '
                    f'type {trans}, mapping {[hex(e) for e in entries]}; wrote COB-ID '
                    f'0x{want[0]:X}, type {want[1]}, mapping {[hex(e) for e in want[2]]}')
            for n in range(2, N_PDO + 1):
                if not config[f'{kind}{n}'][0] & PDO_NOT_VALID:
                    raise DriveError(f'drive {node.id} ({joint}): {kind.upper()}{n} is still '
                                     f'enabled after it was disabled')

    # ------------------------------------------------------------------ commands
    def set_voltage_command(self, u: np.ndarray, now: float | None = None) -> None:
        """Latest PD voltages [V] (4,) from ``motor_commands`` (cst)."""
        self._command = np.asarray(u, dtype=float).reshape(len(self.node_ids))
        if self.mode is Mode.CST:  # in csp and csv the watchdog guards winch_setpoint
            self._command_time = self.clock() if now is None else now

    def set_setpoint(self, theta: np.ndarray, theta_dot: np.ndarray,
                     now: float | None = None) -> None:
        """Latest winch set-point [rad], [rad/s] (4,) from ``winch_setpoint`` (csp, csv)."""
        self._setpoint = (np.asarray(theta, dtype=float).reshape(len(self.node_ids)),
                          np.asarray(theta_dot, dtype=float).reshape(len(self.node_ids)))
        if self.mode is not Mode.CST:
            self._command_time = self.clock() if now is None else now

    def command_age(self, now: float | None = None) -> float:
        """Seconds since the last command of the mode's stream (inf if none came yet)."""
        if self._command_time is None:
            return float('inf')
        return (self.clock() if now is None else now) - self._command_time

    @property
    def uses_setpoint(self) -> bool:
        """Whether the mode takes ``winch_setpoint`` (csp, csv) instead of voltages (cst)."""
        return self.mode is not Mode.CST

    def request_enable(self, enable: bool) -> tuple[bool, str]:
        """Start enabling (switch on, enable operation) or disabling (quick stop, disable).

        Returns at once; :meth:`cycle` walks the drives through the transitions.
        """
        if not enable:
            self.goal = Goal.QUICK_STOP if self.faults else Goal.DISABLED
            self._active = False
            self._enable_started = None
            return True, 'disabling: quick stop, then disable voltage'
        if not self.booted:
            return False, f'cannot enable: the drives did not boot: {self.boot_error}'
        if self.faults:
            return False, ('cannot enable: faults latched (call ~/reset_faults): '
                           + '; '.join(f.describe() for f in self.faults))
        if self.offsets is None:
            where = [round(float(v), 4) for v in self.settings.home_position]
            extra = f' ({self.home_message})' if self.home_message else ''
            return False, (f'cannot enable: winches not homed{extra}; place the carrier at '
                           f'{where} m (can.homing.position) and call ~/set_home')
        stale = [d.node_id for d in self.drives if d.sync_of_sample < 0]
        if stale:
            return False, f'cannot enable: no TPDO yet from drive(s) {stale}'
        if self.goal is Goal.ENABLED:
            return True, 'already enabled' if self._active else 'already enabling'
        self.goal = Goal.ENABLED
        self._active = False
        self._enable_started = self.clock()
        return True, 'enabling: the drives switch on over the next cycles'

    def reset_faults(self) -> tuple[bool, str]:
        """Clear latched faults and send the fault-reset edge to drives in Fault."""
        cleared = [f.describe() for f in self.faults]
        self.faults.clear()
        for drive in self.drives:
            drive.consecutive_lost = 0
        if self._monitoring:
            now = self.clock()
            for drive in self.drives:  # a heartbeat must arrive within a fresh timeout
                drive.last_heartbeat = max(drive.last_heartbeat or now, now)
        self.goal = Goal.DISABLED
        self._active = False
        self._enable_started = None
        self._reset_cycles = FAULT_RESET_CYCLES
        self._reset_tried = True
        if not cleared:
            return True, 'no faults latched'
        return True, 'cleared: ' + '; '.join(cleared)

    def set_home(self) -> tuple[bool, str]:
        """Record winch offsets with the carrier at ``can.homing.position`` and save them."""
        if self.goal is Goal.ENABLED:
            return False, 'cannot set home while enabled: disable first'
        stale = [d.node_id for d in self.drives if d.sync_of_sample < 0]
        if stale:
            return False, f'cannot set home: no position yet from drive(s) {stale}'
        try:
            offsets = home_offsets(self._theta_raw, self.settings.home_position, self.rig)
            save_home(self.settings.home_file, offsets, self.settings.home_position,
                      self.node_ids)
        except (CcprError, OSError) as exc:
            return False, f'cannot set home: {exc}'
        self.offsets = offsets
        self.home_message = ''
        self._fk_guess = self.settings.home_position.copy()
        self._feedback = None  # republish at once in absolute angles
        self._update_feedback()
        return True, (f'home set at {self.settings.home_position.tolist()} m; offsets '
                      f'{np.round(offsets, 4).tolist()} rad saved to {self.settings.home_file}')

    # ------------------------------------------------------------------ the cycle
    def cycle(self, now: float | None = None) -> Feedback | None:
        """One control period: read, check, advance, send RPDOs and SYNC. Never blocks.

        :returns: the latest feedback (``None`` until every drive has sent a TPDO).
        """
        now = self.clock() if now is None else now
        self._cycles += 1
        if not self.booted:
            return None
        if not self._monitoring:
            self._monitoring = True
            for drive in self.drives:
                drive.last_heartbeat = now
        if self.after_sync is not None:
            # an in-process emulator runs only when called: let it send what fell due since
            # the last cycle (heartbeats), as real drives would have while this process slept
            self.after_sync()
        self._drain(now)
        self._check(now)
        self._send_cycle(now)
        if self.after_sync is not None:
            self.after_sync()
            self._drain(now)
            self._check(now)
        return self._feedback

    def _drain(self, now: float) -> None:
        bus = self.bus
        for _ in range(MAX_FRAMES_PER_CYCLE):
            try:
                msg = bus.recv(0.0)
            except (can.CanError, OSError) as exc:
                self._bus_errors += 1
                self._trip(None, Cause.BUS_ERROR, f'receive failed: {exc}', now)
                return
            if msg is None:
                break
            self._frames_in += 1
            self._handle(msg, now)
        if self._new_sample:
            self._new_sample = False
            self._update_feedback()

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            self._bus_errors += 1
            cls = msg.arbitration_id
            ctrl = msg.data[1] if len(msg.data) > 1 else 0
            if cls & CAN_ERR_BUSOFF:
                what = 'bus-off'
            elif cls & CAN_ERR_CRTL and ctrl & CAN_ERR_CRTL_SERIOUS:
                what = 'controller error-passive or overflow'
            elif cls & (CAN_ERR_ACK | CAN_ERR_TX_TIMEOUT):
                what = 'no acknowledge (no drive listening?)' if cls & CAN_ERR_ACK \
                    else 'transmit timeout'
            else:
                return  # warnings, single bit errors, lost arbitration: counted only
            self._trip(None, Cause.BUS_ERROR, f'{what} (error class 0x{cls:X}, data '
                       f'{bytes(msg.data).hex()})', now)
            return
        entry = self._rx.get(msg.arbitration_id)
        if entry is None or msg.is_remote_frame or msg.is_extended_id:
            self._unknown += 1
            return
        kind, i = entry
        data = msg.data
        drive = self.drives[i]
        if kind == 'tpdo':
            if len(data) != self._tpdo_codec.size:
                self._malformed += 1
                return
            values = self._tpdo_codec.unpack(data)
            drive.statusword = values[0]
            drive.state = cia402.state_of(values[0])
            drive.counts = values[self._pos_slot]
            if self._torque_slot is not None:
                drive.torque_dev = values[self._torque_slot]
            drive.tpdos += 1
            if drive.fresh:
                drive.late_tpdo += 1  # two in one SYNC: the previous one came late
            drive.fresh = True
            drive.sync_of_sample = self._sync_no
            self._new_sample = True
        elif kind == 'emcy':
            if len(data) != 8:
                self._malformed += 1
                return
            code, register, _ = _EMCY.unpack(data)
            if code & 0xFF00 == 0:
                return  # error reset / no error
            text = EmcyError(code, register, b'', now).get_desc()
            drive.emcy.append((code, text))
            self._trip(drive.node_id, Cause.EMCY, f'EMCY 0x{code:04X} ({text or "unknown"}), '
                       f'error register 0x{register:02X}', now)
        elif kind == 'heartbeat':
            if len(data) != 1:
                self._malformed += 1
                return
            state = data[0] & 0x7F
            drive.last_heartbeat = now
            drive.nmt_state = state
            if state != 5:
                what = 'sent boot-up (it was reset or power-cycled)' if state == 0 else \
                    f'reports NMT state {canopen.nmt.NMT_STATES.get(state, state)}'
                self._trip(drive.node_id, Cause.NMT, f'{what}; restart the driver to '
                           f'configure it again', now)
        # 'sdo': a late SDO answer after boot is harmless

    def _update_feedback(self) -> None:
        """Feedback from the newest TPDO of each drive (plain floats: this runs every cycle)."""
        drives = self.drives
        if any(d.sync_of_sample < 0 for d in drives):
            return
        raw, rate, prev = self._raw, self._rate, self._prev_sync
        changed = self._feedback is None
        for i, drive in enumerate(drives):
            sync = drive.sync_of_sample
            if sync == prev[i]:
                continue  # nothing newer from this drive
            theta = drive.counts * self._count_scale[i]
            if prev[i] >= 0:
                rate[i] = (theta - raw[i]) / ((sync - prev[i]) * self.period)
            raw[i], prev[i] = theta, sync
            changed = True
        if not changed:
            return
        self._theta_raw = np.array(raw)
        self._theta_dot = np.array(rate)
        if self._torque_slot is not None:
            torque = np.array([d.torque_dev * k for d, k in zip(drives, self._torque_scale)])
        else:
            torque = np.full(len(drives), np.nan)
        homed = self.offsets is not None
        theta = self._theta_raw + self.offsets if homed else self._theta_raw.copy()
        self._feedback = Feedback(theta=theta, theta_dot=self._theta_dot.copy(), torque=torque,
                                  homed=homed, sync=max(prev))

    def carrier_position(self) -> tuple[np.ndarray, float] | None:
        """Carrier position [m] by forward kinematics of the latest winch angles, and the RMS
        rope-length mismatch [m]; ``None`` before homing. Warm-started, about 0.1 ms."""
        fb = self._feedback
        if fb is None or not fb.homed:
            return None
        if self._fk_cache is not None and self._fk_cache[0] is fb:
            return self._fk_cache[1]
        fk = kinematics.forward_kinematics(fb.theta, self.rig, guess=self._fk_guess, tol=1e-9,
                                           max_iterations=10)
        if np.all(np.isfinite(fk.position)):
            self._fk_guess = fk.position
        result = (fk.position, float(fk.residual))
        self._fk_cache = (fb, result)
        return result

    def _check(self, now: float) -> None:
        """Every safety condition; each trips all drives."""
        timeout = self.settings.drive_heartbeat_timeout
        for drive in self.drives:
            if drive.last_heartbeat is not None and now - drive.last_heartbeat > timeout:
                self._trip(drive.node_id, Cause.HEARTBEAT,
                           f'no heartbeat for {now - drive.last_heartbeat:.3f} s '
                           f'(timeout {timeout:g} s)', now)
            if drive.statusword & cia402.SW_FAULT:
                if self._reset_cycles == 0:
                    self._trip(drive.node_id, Cause.DRIVE_FAULT,
                               f'statusword 0x{drive.statusword:04X} has the fault bit set'
                               + (' after a fault reset' if self._reset_tried else ''), now)
            elif self._reset_cycles == 0:
                self._reset_tried = False
            if drive.consecutive_lost >= self.settings.max_lost_tpdo:
                self._trip(drive.node_id, Cause.TPDO_LOST,
                           f'no TPDO for {drive.consecutive_lost} SYNC cycles', now)
        if self.goal is Goal.ENABLED:
            age = np.inf if self._command_time is None else now - self._command_time
            started = self._enable_started if self._enable_started is not None else now
            if self._active and age > self.settings.command_timeout and \
                    now - started > self.settings.command_timeout:
                stream = 'winch_setpoint' if self.uses_setpoint else 'motor_commands'
                self._trip(None, Cause.WATCHDOG, f'no {stream} for '
                           f'{age if np.isfinite(age) else now - started:.3f} s (timeout '
                           f'{self.settings.command_timeout:g} s)', now)
            elif not self._active and now - started > ENABLE_TIMEOUT:
                stuck = [f'{d.node_id}: {d.state.value if d.state else "unknown"}'
                         for d in self.drives if d.state is not State.OPERATION_ENABLED]
                self._trip(None, Cause.ENABLE, f'not all drives reached Operation Enabled '
                           f'within {ENABLE_TIMEOUT:g} s ({", ".join(stuck)})', now)
        fb = self._feedback
        if fb is not None:
            bad = self.limits.violation(fb.theta if fb.homed else None, fb.theta_dot)
            if bad is not None:
                i, reason = bad
                self._trip(self.node_ids[i], Cause.LIMIT, reason, now)

    def _trip(self, node_id: int | None, cause: Cause, detail: str, now: float) -> None:
        """Latch a fault and quick-stop every drive."""
        for fault in self.faults:
            if fault.node_id == node_id and fault.cause is cause:
                return
        joint = self.rig.joints[self._index[node_id]] if node_id in self._index else ''
        fault = Fault(node_id, joint, cause, detail, now)
        self.faults.append(fault)
        self.last_trip = now
        self.goal = Goal.QUICK_STOP
        self._active = False
        self._enable_started = None
        logger.error('quick stop of all drives: %s', fault.describe())

    def _targets(self) -> np.ndarray:
        """Device-unit targets; hold values (current position, zero speed or torque) unless
        every drive is enabled and a command fresher than the enable request exists."""
        n = len(self.drives)
        fresh = self._active and self._command_time is not None and \
            self._enable_time is not None and self._command_time >= self._enable_time
        if self.mode is Mode.CST:
            if not fresh or self._command is None:
                return np.zeros(n, dtype=np.int64)
            u, _ = self.actuator.saturate(self._command, self._theta_dot)
            return self.units.torque_to_dev(self.actuator.winch_torque(u, self._theta_dot))
        hold_raw = self._theta_raw
        if not fresh or self._setpoint is None:
            if self.mode is Mode.CSP:
                return self.units.position_to_dev(hold_raw)
            return np.zeros(n, dtype=np.int64)
        theta_ref, dtheta_ref = self._setpoint
        offsets = self.offsets if self.offsets is not None else np.zeros(n)
        if self.mode is Mode.CSP:
            return self.units.position_to_dev(theta_ref - offsets)
        error = theta_ref - offsets - self._theta_raw
        return self.units.velocity_to_dev(dtheta_ref + self.settings.csv_position_gain * error)

    def _send_cycle(self, now: float) -> None:
        """Lost-TPDO bookkeeping, controlwords and targets, RPDOs, SYNC, master heartbeat."""
        for drive in self.drives:
            if self._sync_no > 0 and not drive.fresh and drive.nmt_state == 5:
                drive.lost_tpdo += 1
                drive.consecutive_lost += 1
            elif drive.fresh:
                drive.consecutive_lost = 0
            drive.fresh = False
        if self.goal is Goal.ENABLED and not self._active and all(
                d.state is State.OPERATION_ENABLED for d in self.drives):
            self._active = True
            self._enable_time = now
            self._check_setpoint_jump(now)
        reset = self._reset_cycles > 0
        if reset:
            self._reset_cycles -= 1
        targets = self._targets()
        frames = []
        for i, drive in enumerate(self.drives):
            if reset and drive.state is State.FAULT:
                # rising edge on bit 7: 0 on even cycles, fault reset on odd ones
                word = cia402.CW_FAULT_RESET if self._reset_cycles % 2 == 0 else 0
            else:
                word = cia402.next_controlword(drive.state, self.goal)
            values = self._rpdo_values
            values[0] = word
            values[self._target_slot] = int(targets[i])
            msg = self._rpdo_msgs[i]  # reused: every interface copies or packs it on send
            msg.data = bytearray(self._rpdo_codec.pack(*values))
            frames.append(msg)
        frames.append(self._sync_msg)
        if now - self._last_master_heartbeat >= self.settings.master_heartbeat_period - 1e-9:
            self._last_master_heartbeat = now
            frames.append(self._heartbeat_msg)
        bus = self.bus
        for k, msg in enumerate(frames):
            try:
                bus.send(msg)
            except (can.CanError, OSError) as exc:
                self._bus_errors += 1
                self._trip(None, Cause.BUS_ERROR, f'send of 0x{msg.arbitration_id:03X} '
                           f'failed: {exc}', now)
                continue
            self._frames_out += 1
            if k == 0:
                self.last_rpdo_send = time.monotonic()
                self.last_rpdo_command_time = self._command_time if self._active else None
            if msg.arbitration_id == SYNC_ID:
                self._sync_no += 1
                self.last_sync_send = time.monotonic()

    def _check_setpoint_jump(self, now: float) -> None:
        if self.mode is Mode.CST or self._setpoint is None or self.offsets is None:
            return
        gap = np.abs(self._setpoint[0] - self.offsets - self._theta_raw)
        i = int(np.argmax(gap))
        if gap[i] > self.settings.max_setpoint_jump:
            self._trip(self.node_ids[i], Cause.ENABLE,
                       f'winch_setpoint is {gap[i]:.3f} rad from the winch (more than '
                       f'can.max_setpoint_jump = {self.settings.max_setpoint_jump:g} rad)', now)

    # ------------------------------------------------------------------ status
    @property
    def enabled(self) -> bool:
        """All drives in Operation Enabled and commands flowing."""
        return self._active

    @property
    def feedback(self) -> Feedback | None:
        """Latest feedback (see :meth:`cycle`)."""
        return self._feedback

    @property
    def counters(self) -> Counters:
        """Frame counters."""
        return Counters(cycles=self._cycles, syncs=self._sync_no, frames_in=self._frames_in,
                        frames_out=self._frames_out, malformed=self._malformed,
                        unknown=self._unknown, bus_errors=self._bus_errors)

    def shutdown(self) -> None:
        """Quick-stop and disable the drives (best effort), stop, release the bus."""
        if self.booted and self._bus is not None:
            try:
                for i, drive in enumerate(self.drives):
                    word = cia402.CW_QUICK_STOP if drive.state is State.OPERATION_ENABLED \
                        else cia402.CW_DISABLE_VOLTAGE
                    values = [0] * len(self.rpdo_layout.objects)
                    values[0] = word
                    values[self._target_slot] = 0 if self.mode is not Mode.CSP else int(
                        self.units.position_to_dev(self._theta_raw)[i])
                    self._bus.send(can.Message(arbitration_id=self._rpdo_ids[i],
                                               data=self._rpdo_codec.pack(*values),
                                               is_extended_id=False))
                self._bus.send(can.Message(arbitration_id=SYNC_ID, data=b'',
                                           is_extended_id=False))
            except (can.CanError, OSError) as exc:
                logger.warning('could not quick-stop the drives on shutdown: %s', exc)
        self.booted = False
        if self.network is not None and self.network.notifier is not None:
            self.network.notifier.stop(1.0)
            self.network.notifier = None
        if self._owns_bus and self._bus is not None:
            self._bus.shutdown()
        self._bus = None


def cable_estimate(feedback: Feedback, rig: Rig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths [m], rates [m/s], tensions [N])`` of the ropes from the winch feedback.

    Lengths and rates are ``R theta`` and ``R theta_dot`` (theta = l / R after homing). The
    tension is the static estimate ``-tau / R`` from the drum torque (the drive holds the rope
    with a winding torque; drum inertia and friction are neglected); NaN where no torque is
    measured (csp, csv).
    """
    r = rig.winch_radius
    return r * feedback.theta, r * feedback.theta_dot, -feedback.torque / r


def raise_for(master: CanMaster) -> None:
    """Raise :class:`DriveFaultError` listing the latched faults (for scripts)."""
    if master.faults:
        raise DriveFaultError('; '.join(f.describe() for f in master.faults))


__all__ = ['cable_estimate', 'CanMaster', 'Cause', 'Counters', 'DriveStatus', 'Fault',
           'Feedback', 'open_bus', 'raise_for']
