# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A CiA 402 drive emulator: four emulated drives moving one simulated carrier.

Each :class:`DriveEmulator` is a ``canopen.LocalNode`` (its SDO server answers what the master
writes: PDO mapping, transmission types, modes, heartbeat times) plus what python canopen leaves
to the application: the CiA 402 power state machine, the three cyclic synchronous modes, PDOs
sent on SYNC from the mapping the master wrote, a heartbeat producer and a consumer of the
master's heartbeat (0x1016) with the reaction of 0x6007 and 0x1029, EMCY, quick-stop options
(0x605A), power cycles and fault injection.

Behaviours of real drives that the driver must cope with are options (:class:`DriveOptions`):
fixed PDO mappings, TPDOs padded to 8 bytes, warning EMCYs, local control, a mode that is
accepted but not taken, slow or lost SDO answers, no 0x1016 or 0x6007, a boot-up that comes late
after the NMT reset, fewer PDOs, no quick-stop option 6, an incremental or absolute encoder.

The motor, gear and winch of every drive are the core actuator model, and the four of them drive
one core plant (:func:`ccpr_ros.core.model.plants.make_plant`). :class:`EmulatedRig` keeps the
plant at the time of its clock: each :meth:`EmulatedRig.service` steps it on the grid of plant
steps up to now (the drives' inner loops re-evaluated once per control period), so SYNC jitter
moves the carrier as it would move a real one, and the drives keep acting when no SYNC comes (a
dead master).
A thread wakes too late for the control period on small VMs (doc/performance.md, "Threads"), so
tests and ``sim_can`` call :meth:`EmulatedRig.service` right after the master's cycle;
:meth:`EmulatedRig.start` runs the same loop in a thread for the stand-alone
``ccpr_drive_emulator``.

``lockstep=True`` (``ccpr_drive_emulator --lockstep``, for a driver in lockstep): the clock is
the SYNC count times the control period, so the plant moves exactly one control period per
SYNC, and every timeout of the drives (heartbeat producer and consumer, delayed SDO answers,
boot delay) counts that clock, however late the SYNCs come on the wall. At each SYNC, what fell
due by then (heartbeats) goes out before the TPDOs, so a master that has received the TPDOs has
everything before them. A master that sends nothing for ``can.lockstep_timeout`` of wall time
while the drives consume its heartbeat is dead: the emulator then runs on the wall clock from
its simulated time on, and the drives' heartbeat consumer reacts as with a lost master (0x6007).

Holding brake: a drive that is not in Operation Enabled (or is in Quick Stop Active) holds its
winch, modelled as a stiff position loop, so the simulated carrier hangs still as it would with
motor brakes.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import struct
import threading
import time
from typing import Callable

import can
import canopen
from canopen.emcy import EMCY_STRUCT
from canopen.sdo.exceptions import SdoAbortedError
import numpy as np

from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.cia402 import Mode, State
from ccpr_ros.core.drives.profile import (DriveProfile, PDO_NOT_VALID, pdo_count, RPDO_COM,
                                          RPDO_MAP, TPDO_COM, TPDO_MAP)
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.drives.units import DeviceUnits
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.plants import make_plant, warm_up

logger = logging.getLogger(__name__)

NMT_INITIALISING, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0, 4, 5, 127
EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
EMCY_GENERIC = 0x1000
EMCY_DRIVE_FAULT = 0x2310  # continuous over-current, a typical drive fault
EMCY_TEMPERATURE = 0x4210  # excess temperature, device (a warning here)
SW_REMOTE = 1 << 9
SW_FOLLOWS = 1 << 12
MAX_CATCH_UP = 1.0  # [s] a service later than this lets the plant time slip
_CYCLIC = (Mode.CSP, Mode.CSV, Mode.CST)


class Injection(enum.Enum):
    """Faults a test can inject into one emulated drive."""

    DRIVE_FAULT = 'drive fault'  # statusword fault bit, EMCY, Fault state
    HEARTBEAT_STOP = 'heartbeat stop'  # no more heartbeats, PDOs go on
    EMCY = 'emcy'  # an EMCY frame only, state unchanged
    WARNING = 'warning'  # temperature warning: EMCY 0x4210, statusword bit 7, stays enabled
    SILENCE = 'silence'  # nothing at all: no PDO, heartbeat, SDO answer
    POWER_CYCLE = 'power cycle'  # off and on again: factory settings, boot-up


@dataclasses.dataclass
class DriveOptions:
    """How an emulated drive differs from a well-behaved one (all off by default)."""

    fixed_tpdo: tuple[str, ...] | None = None  # TPDO1 maps these objects, read-only
    fixed_rpdo: tuple[str, ...] | None = None  # RPDO1 likewise
    pad_tpdo: bool = False  # TPDOs padded to 8 bytes (DLC 8)
    local: bool = False  # in local control: statusword bit 9 = 0, controlword ignored
    mode_not_taken: bool = False  # 0x6060 accepted, 0x6061 stays 0, targets ignored
    sdo_delay: float = 0.0  # [s] every SDO answer comes this late
    sdo_drop: int = 0  # the next N SDO requests get no answer
    no_heartbeat_consumer: bool = False  # no 0x1016
    no_abort_connection: bool = False  # no 0x6007 (a lost master changes nothing)
    quick_stop_options: tuple[int, ...] = tuple(range(9))  # 0x605A values it accepts
    boot_delay: float = 0.0  # [s] after an NMT reset or power-on, silent this long
    absolute_encoder: bool = False  # keeps its position through a power cycle
    pdo_count: int | None = None  # RPDOs and TPDOs it has (None: as the dictionary)


@dataclasses.dataclass
class _Pdo:
    cob_id: int
    trans_type: int
    fields: list[tuple[int, int, str]]  # (index, subindex, struct code)
    codec: struct.Struct
    last: bytes = b''
    syncs: int = 0


@dataclasses.dataclass
class _Heartbeats:
    """The drive's heartbeat: the one it produces (0x1017) and the master's it consumes
    (0x1016), in seconds of the emulator's clock."""

    period: float = 0.0  # producer time (0: none)
    consumer_id: int = 0  # the node whose heartbeat it watches
    consumer_timeout: float = 0.0  # (0: not watched)
    last_sent: float = -np.inf
    master_seen: float | None = None  # the master's latest, while it is watched


@dataclasses.dataclass
class _Measured:
    """The winch as the drive measures it (device units, sampled at each SYNC) and where its
    brake holds it."""

    position_counts: int = 0
    velocity_units: int = 0
    torque_permille: int = 0
    hold_angle: float | None = None  # raw winch angle the brake holds [rad]


@dataclasses.dataclass
class _LateSdo:
    """SDO answers held back by ``DriveOptions.sdo_delay``."""

    due: list[tuple[float, int, bytes]] = dataclasses.field(default_factory=list)
    asked_at: float = 0.0  # [s] when the request being answered came


class DriveEmulator:
    """One emulated CiA 402 drive on one winch (index ``winch``, 0-based)."""

    def __init__(self, node_id: int, winch: int, profile: DriveProfile,
                 actuator: ActuatorModel, options: DriveOptions | None = None) -> None:
        self.node_id = node_id
        self.winch = winch
        self.profile = profile
        self.actuator = actuator
        self.options = options or DriveOptions()
        self.node = canopen.LocalNode(node_id, self._dictionary())
        # heartbeats are produced by service(), on the caller's clock, not by a timer thread
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self._obj = {(o.index, o.subindex): o.name for o in profile.objects.values()}
        self._late_sdo = _LateSdo()
        self.nmt_state = NMT_INITIALISING
        self.state = State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = 0
        self.targets: dict[str, int] = {}
        self._pending: dict[str, int] = {}
        self.injections: set[Injection] = set()
        self.rpdos: list[_Pdo] = []
        self.tpdos: list[_Pdo] = []
        self.measured = _Measured()
        self.warning = False
        self.heartbeat = _Heartbeats()
        self.boot_at: float | None = None  # [s] a pending boot-up (boot_delay)
        self.sent_emcy: list[int] = []
        self.malformed = 0
        self.power_cycles = 0
        self._refresh_heartbeat_settings()

    def _dictionary(self):
        dictionary = self.profile.object_dictionary(self.node_id)
        o = self.options
        if o.no_heartbeat_consumer and 0x1016 in dictionary:
            del dictionary[0x1016]
        if o.no_abort_connection and 0x6007 in dictionary:
            del dictionary[0x6007]
        if o.pdo_count is not None:
            for base in (RPDO_COM, RPDO_MAP, TPDO_COM, TPDO_MAP):
                for n in range(o.pdo_count, pdo_count(dictionary, base)):
                    del dictionary[base + n]
        for names, com, mapping in ((o.fixed_tpdo, TPDO_COM, TPDO_MAP),
                                    (o.fixed_rpdo, RPDO_COM, RPDO_MAP)):
            if names is None:
                continue
            entries = [self.profile.objects[n].mapping for n in names]
            record = dictionary[mapping]
            record[0].default, record[0].access_type = len(entries), 'ro'
            for sub in range(1, 9):
                if sub in record:
                    record[sub].default = entries[sub - 1] if sub <= len(entries) else 0
                    record[sub].access_type = 'ro'
            dictionary[com][1].default &= ~PDO_NOT_VALID
        return dictionary

    # ------------------------------------------------------------------ object dictionary
    @property
    def statusword(self) -> int:
        """Statusword of the current state (bit 4 voltage, 7 warning, 9 remote, 12 follows)."""
        word = cia402.statusword_of(self.state)
        if not self.options.local:
            word |= SW_REMOTE
        if self.state in (State.SWITCHED_ON, State.OPERATION_ENABLED,
                          State.QUICK_STOP_ACTIVE):
            word |= 1 << 4
        if self.warning:
            word |= cia402.SW_WARNING
        if self.state is State.OPERATION_ENABLED and self.mode in _CYCLIC:
            word |= SW_FOLLOWS
        return word

    def _live(self, name: str) -> int | None:
        if name == 'modes_display':
            return 0 if self.options.mode_not_taken else self.mode
        m = self.measured
        return {'statusword': self.statusword, 'position_actual': m.position_counts,
                'velocity_actual': m.velocity_units, 'torque_actual': m.torque_permille,
                }.get(name)

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        return self._live(self._obj.get((index, subindex), ''))

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        name = self._obj.get((index, subindex))
        if name == 'controlword':
            self._apply_controlword(od.decode_raw(data))
        elif name == 'modes_of_operation':
            self.mode = od.decode_raw(data)
        elif name == 'quick_stop_option' and \
                od.decode_raw(data) not in self.options.quick_stop_options:
            raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
        elif index in (0x1016, 0x1017):
            self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
            self._refresh_heartbeat_settings()

    def value(self, index: int, subindex: int) -> int | None:
        """Raw value of an object as the SDO server would give it (None: no such object)."""
        dictionary = self.node.object_dictionary
        if index not in dictionary:
            return None
        obj = dictionary[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            return obj.decode_raw(self.node.get_data(index, 0))
        if subindex not in obj:
            return None
        return obj[subindex].decode_raw(self.node.get_data(index, subindex))

    @property
    def consumer_timeout(self) -> float:
        """The master heartbeat's timeout [s] (0x1016; 0: not watched)."""
        return self.heartbeat.consumer_timeout

    def _refresh_heartbeat_settings(self) -> None:
        heartbeat = self.heartbeat
        heartbeat.period = (self.value(0x1017, 0) or 0) * 1e-3
        consumer = self.value(0x1016, 1) or 0
        heartbeat.consumer_id = consumer >> 16 & 0x7F
        heartbeat.consumer_timeout = (consumer & 0xFFFF) * 1e-3

    # ------------------------------------------------------------------ SDO
    def on_sdo(self, data: bytes, now: float) -> None:
        """An SDO request; answered now, later (``sdo_delay``) or never (``sdo_drop``)."""
        if self.options.sdo_drop > 0:
            self.options.sdo_drop -= 1
            return
        self._late_sdo.asked_at = now
        self.node.sdo.on_request(0x600 + self.node_id, data, now)

    def send_sdo_response(self, data: bytes) -> None:
        """The SDO server's answer: sent now, or after ``sdo_delay``."""
        delay = self.options.sdo_delay
        if delay > 0.0:
            late = self._late_sdo
            late.due.append((late.asked_at + delay, 0x580 + self.node_id, bytes(data)))
        else:
            self._send(0x580 + self.node_id, data)

    def service_sdo(self, now: float) -> None:
        """Send the delayed SDO answers that are due."""
        due = self._late_sdo.due
        while due and due[0][0] <= now:
            _, can_id, data = due.pop(0)
            self._send(can_id, data)

    # ------------------------------------------------------------------ NMT
    def on_nmt(self, command: int, now: float) -> None:
        """NMT command addressed to this node (or broadcast)."""
        if self.nmt_state == NMT_INITIALISING and self.boot_at is not None:
            return  # still starting up
        if command in (0x81, 0x82):  # reset node / reset communication
            if command == 0x81:
                self._factory()
            self.nmt_state = NMT_INITIALISING
            self.heartbeat.master_seen = None
            self._refresh_heartbeat_settings()
            self.boot_at = now + self.options.boot_delay
            self.service_boot(now)
        elif command == 0x01:
            self.nmt_state = NMT_OPERATIONAL
            self._compile_pdos()
        elif command == 0x02:
            self.nmt_state = NMT_STOPPED
        elif command == 0x80:
            self.nmt_state = NMT_PRE_OPERATIONAL

    def _factory(self) -> None:
        """Application objects back to power-on values."""
        self.node.data_store.clear()
        self.state = State.SWITCH_ON_DISABLED
        self.mode = 0
        self.targets.clear()
        self._pending.clear()
        self.rpdos, self.tpdos = [], []

    def power_cycle(self, now: float) -> None:
        """Off and on again: factory settings, NMT initialising, boot-up after ``boot_delay``."""
        self._factory()
        self.power_cycles += 1
        self.warning = False
        self.injections.discard(Injection.DRIVE_FAULT)
        self.nmt_state = NMT_INITIALISING
        self.heartbeat.master_seen = None
        self._refresh_heartbeat_settings()
        self.boot_at = now + self.options.boot_delay
        self.service_boot(now)

    def service_boot(self, now: float) -> None:
        """Send the boot-up message once ``boot_delay`` has passed."""
        if self.boot_at is not None and now >= self.boot_at - 1e-12:
            self.boot_at = None
            self.boot(now)

    def boot(self, now: float) -> None:
        """Send the boot-up message and enter Pre-operational."""
        if Injection.SILENCE not in self.injections:
            self._send(0x700 + self.node_id, b'\x00')
        self.nmt_state = NMT_PRE_OPERATIONAL
        self.heartbeat.last_sent = now

    def _compile_pdos(self) -> None:
        """Build the PDO codecs from the mapping in the object dictionary (as written)."""
        self.rpdos, self.tpdos = [], []
        dictionary = self.node.object_dictionary
        for com, mapping, store in ((RPDO_COM, RPDO_MAP, self.rpdos),
                                    (TPDO_COM, TPDO_MAP, self.tpdos)):
            for n in range(pdo_count(dictionary, com)):
                cob = self.value(com + n, 1)
                if cob & PDO_NOT_VALID:
                    continue
                fields = []
                for sub in range(1, self.value(mapping + n, 0) + 1):
                    entry = self.value(mapping + n, sub)
                    index, subindex, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
                    name = self._obj.get((index, subindex))
                    spec = self.profile.objects[name] if name else None
                    if spec is None or spec.bits != bits:
                        code = {8: 'B', 16: 'H', 32: 'I'}[bits]
                    else:
                        code = spec.code
                    fields.append((index, subindex, code))
                codec = struct.Struct('<' + ''.join(c for _, _, c in fields))
                store.append(_Pdo(cob & 0x7FF, self.value(com + n, 2), fields, codec))

    # ------------------------------------------------------------------ CiA 402
    def _apply_controlword(self, word: int) -> None:
        if self.options.local:
            return  # commands from the bus are ignored in local control
        previous, self.controlword = self.controlword, word
        if self.state is State.FAULT and (not word & cia402.CW_FAULT_RESET
                                          or previous & cia402.CW_FAULT_RESET):
            return  # a fault reset needs a rising edge on bit 7
        before = self.state
        # a drive that did not take the mode still enables (and then ignores its targets)
        mode_ok = self.mode in _CYCLIC or self.options.mode_not_taken
        self.state = cia402.transition(self.state, word, mode_ok)
        if self.state is State.SWITCH_ON_DISABLED and before is State.FAULT:
            self.injections.discard(Injection.DRIVE_FAULT)

    def fault(self, code: int, now: float) -> None:
        """Enter Fault (through the fault reaction) and send an EMCY."""
        self.state = State.FAULT
        self.send_emcy(code)

    def send_emcy(self, code: int, register: int = 0x01) -> None:
        """Send an EMCY frame (error register bit 0: generic error)."""
        self.sent_emcy.append(code)
        if Injection.SILENCE not in self.injections:
            self._send(0x80 + self.node_id, EMCY_STRUCT.pack(code, register, b'\x00' * 5))

    def on_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        """Store a received RPDO until the next SYNC (cyclic synchronous modes)."""
        if len(data) != pdo.codec.size:
            self.malformed += 1
            return
        for (index, subindex, _), value in zip(pdo.fields, pdo.codec.unpack(data)):
            name = self._obj.get((index, subindex))
            if name is not None:
                self._pending[name] = value

    def on_sync(self) -> None:
        """Apply the RPDO values received since the last SYNC."""
        pending, self._pending = self._pending, {}
        word = pending.pop('controlword', None)
        self.targets.update(pending)
        if word is not None:
            self._apply_controlword(word)

    def quick_stop_option(self) -> int:
        """0x605A as written (the dictionary's default if never written)."""
        spec = self.profile.objects.get('quick_stop_option')
        value = self.value(spec.index, spec.subindex) if spec is not None else None
        return 2 if value is None else value

    def voltage(self, theta_raw: float, theta_dot: float, target: dict[str, float]) -> float:
        """Motor voltage this drive applies over the next control period [V].

        :param target: this drive's targets in SI (``torque`` [N m] at the drum, ``velocity``
            [rad/s], ``position`` [rad] raw encoder angle).
        """
        gains, measured = self.profile.emulator, self.measured
        if self.state is State.OPERATION_ENABLED:
            measured.hold_angle = None
            if self.options.mode_not_taken or self.mode not in _CYCLIC:
                return 0.0  # another mode with no target: no torque (the winch is free)
            if self.mode == Mode.CST:
                return float(self.actuator.voltage_for_torque(target['torque'], theta_dot))
            if self.mode == Mode.CSV:
                return float(self.actuator.L[self.winch] * target['velocity']
                             + gains.get('velocity_gain', 2.0)
                             * (target['velocity'] - theta_dot))
            return float(gains.get('position_gain', 600.0) * (target['position'] - theta_raw)
                         - gains.get('position_damping', 10.0) * theta_dot)
        if self.state is State.QUICK_STOP_ACTIVE and self.quick_stop_option() <= 4 \
                and abs(theta_dot) < 0.05:
            self.state = State.SWITCH_ON_DISABLED  # options 0-4: switch off once stopped
        if measured.hold_angle is None:
            measured.hold_angle = theta_raw
        damping = gains.get('quick_stop_damping' if self.state is State.QUICK_STOP_ACTIVE
                            else 'brake_damping', 20.0)
        # holding brake: hold where the winch was when operation stopped
        return float(gains.get('brake_gain', 2000.0) * (measured.hold_angle - theta_raw)
                     - damping * theta_dot)

    def transmit_tpdos(self) -> None:
        """Send the TPDOs due at this SYNC (synchronous types) or on change (254/255)."""
        if Injection.SILENCE in self.injections or self.nmt_state != NMT_OPERATIONAL:
            return
        for pdo in self.tpdos:
            values = [self._live(self._obj.get((i, s), '')) or 0 for i, s, _ in pdo.fields]
            data = pdo.codec.pack(*values)
            if self.options.pad_tpdo:
                data = data.ljust(8, b'\x00')
            if 1 <= pdo.trans_type <= 240:
                pdo.syncs += 1
                if pdo.syncs % pdo.trans_type:
                    continue
            elif pdo.trans_type >= 254 and data == pdo.last:
                continue
            elif pdo.trans_type == 0 and data == pdo.last:
                continue
            pdo.last = data
            self._send(pdo.cob_id, data)

    def service_heartbeat(self, now: float) -> None:
        """Produce the heartbeat (0x1017), check the master's (0x1016) and react (0x6007,
        0x1029)."""
        self.service_boot(now)
        self.service_sdo(now)
        heartbeat = self.heartbeat
        period = heartbeat.period
        if period > 0 and now - heartbeat.last_sent >= period - 1e-9 \
                and self.nmt_state != NMT_INITIALISING:
            heartbeat.last_sent = now
            if not self.injections & {Injection.SILENCE, Injection.HEARTBEAT_STOP}:
                self._send(0x700 + self.node_id, bytes([self.nmt_state]))
        timeout = heartbeat.consumer_timeout
        if timeout > 0 and heartbeat.master_seen is not None \
                and now - heartbeat.master_seen > timeout:
            heartbeat.master_seen = None  # report once; monitoring restarts on the next one
            self._master_lost(now)

    def _master_lost(self, now: float) -> None:
        """Heartbeat consumer timeout: the reactions of 0x6007 and 0x1029:1."""
        logger.warning('drive %d: master heartbeat lost', self.node_id)
        option = self.value(0x6007, 0) if not self.options.no_abort_connection else 0
        self.send_emcy(EMCY_HEARTBEAT, 0x11)  # communication error
        if self.state is State.OPERATION_ENABLED:
            if option == 1:
                self.state = State.FAULT
            elif option == 2:
                self.state = State.SWITCH_ON_DISABLED
            elif option == 3:
                self.state = State.QUICK_STOP_ACTIVE
        behaviour = self.value(0x1029, 1)
        if behaviour == 0 and self.nmt_state == NMT_OPERATIONAL:
            self.nmt_state = NMT_PRE_OPERATIONAL
        elif behaviour == 2:
            self.nmt_state = NMT_STOPPED

    def on_master_heartbeat(self, producer: int, now: float) -> None:
        """A heartbeat from ``producer``; counts if 0x1016 names it."""
        heartbeat = self.heartbeat
        if heartbeat.consumer_timeout > 0 and heartbeat.consumer_id == producer:
            heartbeat.master_seen = now

    def inject(self, what: Injection, now: float = 0.0, code: int = EMCY_GENERIC) -> None:
        """Inject a fault (see :class:`Injection`)."""
        if what is Injection.DRIVE_FAULT:
            self.injections.add(what)
            self.fault(EMCY_DRIVE_FAULT, now)
        elif what is Injection.EMCY:
            self.send_emcy(code)
        elif what is Injection.WARNING:
            self.warning = True
            self.send_emcy(EMCY_TEMPERATURE, 0x09)  # generic + temperature
        elif what is Injection.POWER_CYCLE:
            self.power_cycle(now)
        else:
            self.injections.add(what)

    def clear(self, what: Injection | None = None) -> None:
        """Remove one injected condition (or all); a drive fault still needs a fault reset."""
        if what is None:
            self.injections.clear()
            self.warning = False
        else:
            self.injections.discard(what)
            if what is Injection.WARNING:
                self.warning = False
                self.send_emcy(0x0000, 0x00)  # error reset

    def _send(self, can_id: int, data: bytes) -> None:
        self.node.network.send_message(can_id, data)


class EmulatedRig:
    """Four emulated drives on one python-can bus, moving one plant at the time of its clock.

    :param bus: the bus to use (the rig owns it and shuts it down in :meth:`close`).
    :param node_ids: drives to emulate (a subset of the configured ids makes a drive missing).
    :param clock: time source [s] (tests pass a stepped clock).
    :param options: per node id, how a drive misbehaves (:class:`DriveOptions`).
    :param lockstep: the clock is the SYNC count (module docstring); ``clock`` is then unused.
    """

    def __init__(self, rig: Rig, settings: CanSettings, profile: DriveProfile, bus: can.BusABC,
                 node_ids: tuple[int, ...] | None = None, plant_model: str | None = None,
                 start_position: np.ndarray | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 force: Callable[[float], np.ndarray] | np.ndarray | None = None,
                 options: dict[int, DriveOptions] | None = None,
                 lockstep: bool = False) -> None:
        self.rig = rig
        self.settings = settings
        self.period = rig.control.period
        self.lockstep = lockstep
        self._sim_time = 0.0  # [s] lockstep: SYNCs received times the period
        self._master_seen: float | None = None  # lockstep: wall time of the master's last frame
        self.clock = self._lockstep_time if lockstep else clock
        self.bus = bus
        self.network = canopen.Network(bus)
        self.units = DeviceUnits.from_settings(settings, rig)
        self.actuator = ActuatorModel.from_rig(rig)
        self.plant = make_plant(plant_model or rig.plant.model, rig)
        warm_up(self.plant.name, rig)  # no kernel loading or compiling inside the SYNC loop
        start = settings.home_position if start_position is None else start_position
        self.plant.reset(np.asarray(start, dtype=float))
        self.theta_zero = self.plant.state.theta.copy()  # encoders read 0 at power-on
        self.force = force
        self.u = self.plant.hold_voltage.copy()
        ids = settings.node_ids if node_ids is None else node_ids
        self.drives: dict[int, DriveEmulator] = {}
        for nid in ids:
            winch = settings.node_ids.index(nid)
            drive = DriveEmulator(nid, winch, profile, self.actuator,
                                  (options or {}).get(nid))
            self.network.add_node(drive.node)
            self.network.unsubscribe(0, drive.node.nmt.on_command)
            drive.node.sdo.send_response = drive.send_sdo_response  # sdo_delay
            self.drives[nid] = drive
        self.h = self.plant.h
        self._chunk = max(1, round(self.period / self.h))  # inner loops: once per period
        self._t0: float | None = None
        self._steps = 0
        self.slipped = 0.0  # [s] plant time lost to services later than MAX_CATCH_UP
        self.syncs = 0
        self.unknown = 0
        self._thread: threading.Thread | None = None
        self._running = False
        now = self.clock()
        for drive in self.drives.values():
            drive.boot(now)

    # ------------------------------------------------------------------ time
    def _lockstep_time(self) -> float:
        return self._sim_time

    def _lockstep_sync(self) -> float:
        """Lockstep: a SYNC is one control period later; the plant moves that period under the
        targets latched at the last SYNC, and what fell due goes out before the TPDOs."""
        self._sim_time += self.period
        now = self._sim_time
        self.advance(now)
        for drive in self.drives.values():
            drive.service_heartbeat(now)
        return now

    def _check_master(self) -> None:
        """Lockstep: a master silent for ``can.lockstep_timeout`` of wall time while a drive
        consumes its heartbeat has died: from here on the clock is the wall's."""
        if self._master_seen is None or time.monotonic() - self._master_seen \
                <= self.settings.lockstep_timeout or not any(
                    d.heartbeat.master_seen is not None and d.heartbeat.consumer_timeout > 0
                    for d in self.drives.values()):
            return
        logger.warning('no frame from the driver for %.1f s of wall time (can.lockstep_timeout): '
                       'it died or stalled; the drives run on the wall clock from here and react '
                       'to the lost heartbeat (0x6007)', time.monotonic() - self._master_seen)
        offset = time.monotonic() - self._sim_time
        self.lockstep = False
        self.clock = lambda: time.monotonic() - offset

    def advance(self, now: float) -> None:
        """Step the plant on its grid up to ``now``, the drives' inner loops once a period."""
        if self._t0 is None:
            self._t0 = now
            return
        due = int(math.floor((now - self._t0) / self.h + 1e-6)) - self._steps
        limit = int(MAX_CATCH_UP / self.h)
        if due > limit:
            self.slipped += (due - limit) * self.h
            self._steps += due - limit
            due = limit
        while due > 0:
            n = min(due, self._chunk)
            self._apply_drives()
            force = self.force(self.plant.time) if callable(self.force) else self.force
            self.plant.step(self.u, n * self.h, force)
            self._steps += n
            due -= n

    def _apply_drives(self) -> None:
        state = self.plant.state
        raw = state.theta - self.theta_zero
        targets = np.zeros((3, 4))
        for drive in self.drives.values():
            i = drive.winch
            targets[0, i] = drive.targets.get('target_torque', 0)
            targets[1, i] = drive.targets.get('target_velocity', 0)
            targets[2, i] = drive.targets.get('target_position', 0)
        tau = self.units.torque_from_dev(targets[0])
        velocity = self.units.velocity_from_dev(targets[1])
        position = self.units.position_from_dev(targets[2])
        u = self.plant.hold_voltage.copy()
        for drive in self.drives.values():
            i = drive.winch
            u[i] = drive.voltage(raw[i], state.theta_dot[i], {
                'torque': tau[i], 'velocity': velocity[i], 'position': position[i]})
        self.u, _ = self.actuator.saturate(u, state.theta_dot)

    # ------------------------------------------------------------------ frames
    def service(self, now: float | None = None, timeout: float = 0.0) -> int:
        """Handle every frame waiting on the bus, then the heartbeats. Returns frames handled.

        :param timeout: wait this long for the first frame (0: do not block).
        """
        count = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            t = self.clock() if now is None else now
            self.advance(t)
            self._dispatch(msg, t)
            count += 1
            msg = self.bus.recv(0.0)
        t = self.clock() if now is None else now
        self.advance(t)
        for drive in self.drives.values():
            drive.service_heartbeat(t)
        if self.lockstep:
            self._check_master()
        return count

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        cid, data = msg.arbitration_id, bytes(msg.data)
        if cid == 0x080 and not data:
            if self.lockstep:
                self._master_seen = time.monotonic()
                now = self._lockstep_sync()
            self._on_sync(now)
            return
        if cid == 0 and len(data) == 2:
            for nid, drive in self.drives.items():
                if data[1] in (0, nid) and Injection.SILENCE not in drive.injections:
                    drive.on_nmt(data[0], now)
            return
        if 0x701 <= cid <= 0x77F and len(data) == 1:
            producer = cid - 0x700
            for drive in self.drives.values():
                drive.on_master_heartbeat(producer, now)
            if self.lockstep and producer not in self.drives:  # not an echo of our own
                self._master_seen = time.monotonic()
            return
        nid = cid & 0x7F
        drive = self.drives.get(nid)
        if drive is not None and cid == 0x600 + nid:
            if Injection.SILENCE not in drive.injections and len(data) == 8 \
                    and drive.nmt_state != NMT_INITIALISING:
                drive.on_sdo(data, now)
            return
        for drive in self.drives.values():
            if drive.nmt_state != NMT_OPERATIONAL:
                continue
            for pdo in drive.rpdos:
                if pdo.cob_id == cid:
                    drive.on_rpdo(pdo, data)
                    return
        self.unknown += 1

    def _on_sync(self, now: float) -> None:
        """SYNC: latch targets, sample the winches at this instant, send the TPDOs."""
        self.syncs += 1
        state = self.plant.state
        lag = max(now - self._t0 - self._steps * self.h, 0.0) if self._t0 is not None else 0.0
        theta = state.theta + state.theta_dot * lag  # between two plant steps
        raw = theta - self.theta_zero
        torque = self.actuator.winch_torque(self.u, state.theta_dot)
        counts = self.units.position_to_dev(raw)
        speed = self.units.velocity_to_dev(state.theta_dot)
        permille = self.units.torque_to_dev(torque)
        for drive in self.drives.values():
            i = drive.winch
            if drive.nmt_state == NMT_OPERATIONAL:
                drive.on_sync()
            measured = drive.measured
            measured.position_counts = int(counts[i])
            measured.velocity_units = int(speed[i])
            measured.torque_permille = int(permille[i])
            drive.transmit_tpdos()

    # ------------------------------------------------------------------ thread mode
    def start(self) -> None:
        """Serve the bus from a background thread (the stand-alone emulator)."""
        if self._thread is not None:
            return
        self._running = True
        self._thread = threading.Thread(target=self._loop, name='ccpr-drive-emulator',
                                        daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._running:
            try:
                self.service(timeout=0.001)
            except can.CanError as exc:
                logger.error('drive emulator bus error: %s', exc)
                time.sleep(0.01)

    def stop(self) -> None:
        """Stop the background thread (the caller then steps :meth:`service` itself)."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop and release the bus."""
        self.stop()
        self.bus.shutdown()

    def inject(self, node_id: int, what: Injection, code: int = EMCY_GENERIC) -> None:
        """Inject a fault into drive ``node_id``."""
        drive = self.drives[node_id]
        if what is Injection.POWER_CYCLE and not drive.options.absolute_encoder:
            # an incremental encoder counts from 0 again where the winch is now
            self.theta_zero[drive.winch] = self.plant.state.theta[drive.winch]
        drive.inject(what, self.clock(), code)

    def position(self) -> np.ndarray:
        """True carrier position [m]."""
        return self.plant.state.position
