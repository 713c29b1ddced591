# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A CiA 402 drive emulator: four emulated drives moving one simulated carrier.

Each :class:`DriveEmulator` is a ``canopen.LocalNode`` (its SDO server answers what the master
writes: PDO mapping, transmission types, modes, heartbeat times) plus what python canopen leaves
to the application: the CiA 402 power state machine, the three cyclic synchronous modes, PDOs
sent on SYNC from the mapping the master wrote, a heartbeat producer and a consumer of the
master's heartbeat (0x1016), EMCY, and fault injection.

The motor, gear and winch of every drive are the core actuator model, and the four of them
drive one core plant (:func:`ccpr_ros.core.plants.make_plant`): :class:`EmulatedRig` steps the
plant by one SYNC period on each SYNC, synchronously in the caller's thread. Thread wake-ups
cost 0.3-3 ms on small VMs (doc/performance.md, "Threads"), so tests and ``sim_can`` call
:meth:`EmulatedRig.service` right after the master's cycle; :meth:`EmulatedRig.start` runs the
same loop in a thread for boot (blocking SDO) and for the stand-alone ``ccpr_drive_emulator``.

Holding brake: a drive that is not in Operation Enabled (or is in Quick Stop Active) holds its
winch, modelled as a stiff position loop, so the simulated carrier hangs still as it would with
motor brakes.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import struct
import threading
import time
from typing import Callable

import can
import canopen
from canopen.emcy import EMCY_STRUCT
import numpy as np

from ccpr_ros.core.actuator import ActuatorModel
from ccpr_ros.core.can import cia402
from ccpr_ros.core.can.cia402 import Mode, State
from ccpr_ros.core.can.profile import (DriveProfile, PDO_NOT_VALID, RPDO_COM, RPDO_MAP,
                                       TPDO_COM, TPDO_MAP, N_PDO)
from ccpr_ros.core.can.settings import CanSettings
from ccpr_ros.core.can.units import DeviceUnits
from ccpr_ros.core.config import Rig
from ccpr_ros.core.plants import make_plant, warm_up

logger = logging.getLogger(__name__)

NMT_INITIALISING, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0, 4, 5, 127
EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
EMCY_GENERIC = 0x1000
EMCY_DRIVE_FAULT = 0x2310  # continuous over-current, a typical drive fault


class Injection(enum.Enum):
    """Faults a test can inject into one emulated drive."""

    DRIVE_FAULT = 'drive fault'  # statusword fault bit, EMCY, Fault state
    HEARTBEAT_STOP = 'heartbeat stop'  # no more heartbeats, PDOs go on
    EMCY = 'emcy'  # an EMCY frame only, state unchanged
    SILENCE = 'silence'  # nothing at all: no PDO, heartbeat, SDO answer


@dataclasses.dataclass
class _Pdo:
    cob_id: int
    trans_type: int
    fields: list[tuple[int, int, str]]  # (index, subindex, struct code)
    codec: struct.Struct
    last: bytes = b''
    syncs: int = 0


class DriveEmulator:
    """One emulated CiA 402 drive on one winch (index ``winch``, 0-based)."""

    def __init__(self, node_id: int, winch: int, profile: DriveProfile, units: DeviceUnits,
                 actuator: ActuatorModel) -> None:
        self.node_id = node_id
        self.winch = winch
        self.profile = profile
        self.units = units
        self.actuator = actuator
        self.node = canopen.LocalNode(node_id, profile.object_dictionary(node_id))
        # heartbeats are produced by service(), on the caller's clock, not by a timer thread
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self._obj = {(o.index, o.subindex): o.name for o in profile.objects.values()}
        self.nmt_state = NMT_INITIALISING
        self.state = State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = 0
        self.targets: dict[str, int] = {}
        self._pending: dict[str, int] = {}
        self.injections: set[Injection] = set()
        self.rpdos: list[_Pdo] = []
        self.tpdos: list[_Pdo] = []
        self.position_counts = 0
        self.velocity_units = 0
        self.torque_permille = 0
        self.hold_angle = 0.0  # raw winch angle the brake holds [rad]
        self.last_heartbeat = -np.inf
        self.master_heartbeat: float | None = None
        self.sent_emcy: list[int] = []
        self.malformed = 0
        self._refresh_heartbeat_settings()

    # ------------------------------------------------------------------ object dictionary
    @property
    def statusword(self) -> int:
        """Statusword of the current state (bit 9 remote, bit 4 voltage when powered)."""
        word = cia402.statusword_of(self.state) | 1 << 9
        if self.state in (State.SWITCHED_ON, State.OPERATION_ENABLED,
                          State.QUICK_STOP_ACTIVE):
            word |= 1 << 4
        return word

    def _live(self, name: str) -> int | None:
        return {'statusword': self.statusword, 'position_actual': self.position_counts,
                'velocity_actual': self.velocity_units, 'torque_actual': self.torque_permille,
                'modes_display': self.mode}.get(name)

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        if Injection.SILENCE in self.injections:
            return None
        return self._live(self._obj.get((index, subindex), ''))

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        name = self._obj.get((index, subindex))
        if name == 'controlword':
            self._apply_controlword(od.decode_raw(data))
        elif name == 'modes_of_operation':
            self.mode = od.decode_raw(data)
        elif index in (0x1016, 0x1017):
            self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
            self._refresh_heartbeat_settings()

    def value(self, index: int, subindex: int) -> int:
        """Raw value of an object as the SDO server would give it."""
        obj = self.node.object_dictionary[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            return obj.decode_raw(self.node.get_data(index, 0))
        return obj[subindex].decode_raw(self.node.get_data(index, subindex))

    def _refresh_heartbeat_settings(self) -> None:
        self.heartbeat_period = self.value(0x1017, 0) * 1e-3
        consumer = self.value(0x1016, 1)
        self.consumer_id = consumer >> 16 & 0x7F
        self.consumer_timeout = (consumer & 0xFFFF) * 1e-3

    # ------------------------------------------------------------------ NMT
    def on_nmt(self, command: int, now: float) -> None:
        """NMT command addressed to this node (or broadcast)."""
        if command in (0x81, 0x82):  # reset node / reset communication
            if command == 0x81:
                self.node.data_store.clear()  # application objects back to power-on values
                self.state = State.SWITCH_ON_DISABLED
                self.mode = 0
                self.targets.clear()
            self.nmt_state = NMT_INITIALISING
            self.master_heartbeat = None
            self._refresh_heartbeat_settings()
            self.boot(now)
        elif command == 0x01:
            self.nmt_state = NMT_OPERATIONAL
            self._compile_pdos()
        elif command == 0x02:
            self.nmt_state = NMT_STOPPED
        elif command == 0x80:
            self.nmt_state = NMT_PRE_OPERATIONAL

    def boot(self, now: float) -> None:
        """Send the boot-up message and enter Pre-operational."""
        if Injection.SILENCE not in self.injections:
            self._send(0x700 + self.node_id, b'\x00')
        self.nmt_state = NMT_PRE_OPERATIONAL
        self.last_heartbeat = now

    def _compile_pdos(self) -> None:
        """Build the PDO codecs from the mapping in the object dictionary (as written)."""
        self.rpdos, self.tpdos = [], []
        for com, mapping, store in ((RPDO_COM, RPDO_MAP, self.rpdos),
                                    (TPDO_COM, TPDO_MAP, self.tpdos)):
            for n in range(N_PDO):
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
        previous, self.controlword = self.controlword, word
        if self.state is State.FAULT and (not word & cia402.CW_FAULT_RESET
                                          or previous & cia402.CW_FAULT_RESET):
            return  # a fault reset needs a rising edge on bit 7
        before = self.state
        mode_ok = self.mode in (Mode.CSP, Mode.CSV, Mode.CST)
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

    def voltage(self, theta_raw: float, theta_dot: float, target: dict[str, float]) -> float:
        """Motor voltage this drive applies over the next SYNC period [V].

        :param target: this drive's targets in SI (``torque`` [N m] at the drum, ``velocity``
            [rad/s], ``position`` [rad] raw encoder angle).
        """
        gains = self.profile.emulator
        if self.state is State.OPERATION_ENABLED and self.mode in (Mode.CST, Mode.CSV,
                                                                   Mode.CSP):
            self.hold_angle = theta_raw
            if self.mode == Mode.CST:
                return float(self.actuator.voltage_for_torque(target['torque'], theta_dot))
            if self.mode == Mode.CSV:
                return float(self.actuator.L[self.winch] * target['velocity']
                             + gains.get('velocity_gain', 2.0)
                             * (target['velocity'] - theta_dot))
            return float(gains.get('position_gain', 600.0) * (target['position'] - theta_raw)
                         - gains.get('position_damping', 10.0) * theta_dot)
        damping = gains.get('quick_stop_damping' if self.state is State.QUICK_STOP_ACTIVE
                            else 'brake_damping', 20.0)
        # holding brake: hold where the winch was when operation stopped
        return float(gains.get('brake_gain', 2000.0) * (self.hold_angle - theta_raw)
                     - damping * theta_dot)

    def transmit_tpdos(self) -> None:
        """Send the TPDOs due at this SYNC (synchronous types) or on change (254/255)."""
        if Injection.SILENCE in self.injections or self.nmt_state != NMT_OPERATIONAL:
            return
        for pdo in self.tpdos:
            values = [self._live(self._obj.get((i, s), '')) or 0 for i, s, _ in pdo.fields]
            data = pdo.codec.pack(*values)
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
        """Produce the heartbeat (0x1017) and check the master's (0x1016)."""
        period = self.heartbeat_period
        if period > 0 and now - self.last_heartbeat >= period - 1e-9 \
                and self.nmt_state != NMT_INITIALISING:
            self.last_heartbeat = now
            if not self.injections & {Injection.SILENCE, Injection.HEARTBEAT_STOP}:
                self._send(0x700 + self.node_id, bytes([self.nmt_state]))
        timeout = self.consumer_timeout
        if timeout > 0 and self.master_heartbeat is not None \
                and now - self.master_heartbeat > timeout and self.state is not State.FAULT:
            logger.warning('drive %d: master heartbeat lost', self.node_id)
            self.master_heartbeat = None  # report once; monitoring restarts on the next one
            self.fault(EMCY_HEARTBEAT, now)

    def on_master_heartbeat(self, producer: int, now: float) -> None:
        """A heartbeat from ``producer``; counts if 0x1016 names it."""
        if self.consumer_timeout > 0 and self.consumer_id == producer:
            self.master_heartbeat = now

    def inject(self, what: Injection, now: float = 0.0, code: int = EMCY_GENERIC) -> None:
        """Inject a fault (see :class:`Injection`)."""
        if what is Injection.DRIVE_FAULT:
            self.injections.add(what)
            self.fault(EMCY_DRIVE_FAULT, now)
        elif what is Injection.EMCY:
            self.send_emcy(code)
        else:
            self.injections.add(what)

    def clear(self, what: Injection | None = None) -> None:
        """Remove one injected condition (or all); a drive fault still needs a fault reset."""
        if what is None:
            self.injections.clear()
        else:
            self.injections.discard(what)

    def _send(self, can_id: int, data: bytes) -> None:
        self.node.network.send_message(can_id, data)


class EmulatedRig:
    """Four emulated drives on one python-can bus, moving one plant on every SYNC.

    :param bus: the bus to use (the rig owns it and shuts it down in :meth:`close`).
    :param node_ids: drives to emulate (a subset of the configured ids makes a drive missing).
    :param clock: time source [s] for heartbeats (tests pass a stepped clock).
    """

    def __init__(self, rig: Rig, settings: CanSettings, profile: DriveProfile, bus: can.BusABC,
                 node_ids: tuple[int, ...] | None = None, plant_model: str | None = None,
                 start_position: np.ndarray | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 force: Callable[[float], np.ndarray] | np.ndarray | None = None) -> None:
        self.rig = rig
        self.settings = settings
        self.period = rig.control.period
        self.clock = clock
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
            drive = DriveEmulator(nid, winch, profile, self.units, self.actuator)
            self.network.add_node(drive.node)
            self.network.unsubscribe(0, drive.node.nmt.on_command)
            self.drives[nid] = drive
        self.syncs = 0
        self.unknown = 0
        self._thread: threading.Thread | None = None
        self._running = False
        now = clock()
        for drive in self.drives.values():
            drive.boot(now)

    # ------------------------------------------------------------------ frames
    def service(self, now: float | None = None, timeout: float = 0.0) -> int:
        """Handle every frame waiting on the bus, then the heartbeats. Returns frames handled.

        :param timeout: wait this long for the first frame (0: do not block).
        """
        count = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            t = self.clock() if now is None else now
            self._dispatch(msg, t)
            count += 1
            msg = self.bus.recv(0.0)
        t = self.clock() if now is None else now
        for drive in self.drives.values():
            drive.service_heartbeat(t)
        return count

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        cid, data = msg.arbitration_id, bytes(msg.data)
        if cid == 0x080 and not data:
            self._on_sync(now)
            return
        if cid == 0 and len(data) == 2:
            for nid, drive in self.drives.items():
                if data[1] in (0, nid) and Injection.SILENCE not in drive.injections:
                    drive.on_nmt(data[0], now)
            return
        if 0x701 <= cid <= 0x77F and len(data) == 1:
            for drive in self.drives.values():
                drive.on_master_heartbeat(cid - 0x700, now)
            return
        nid = cid & 0x7F
        drive = self.drives.get(nid)
        if drive is not None and cid == 0x600 + nid:
            if Injection.SILENCE not in drive.injections and len(data) == 8:
                drive.node.sdo.on_request(cid, data, now)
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
        """SYNC: latch targets, send actual values, then move the plant by one period."""
        self.syncs += 1
        state = self.plant.state
        raw = state.theta - self.theta_zero
        torque = self.actuator.winch_torque(self.u, state.theta_dot)
        counts = self.units.position_to_dev(raw)
        speed = self.units.velocity_to_dev(state.theta_dot)
        permille = self.units.torque_to_dev(torque)
        targets = np.zeros((3, 4))
        for drive in self.drives.values():
            i = drive.winch
            if drive.nmt_state == NMT_OPERATIONAL:
                drive.on_sync()
            drive.position_counts = int(counts[i])
            drive.velocity_units = int(speed[i])
            drive.torque_permille = int(permille[i])
            drive.transmit_tpdos()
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
        force = self.force(self.plant.time) if callable(self.force) else self.force
        self.plant.step(self.u, self.period, force)

    # ------------------------------------------------------------------ thread mode
    def start(self) -> None:
        """Serve the bus from a background thread (boot, stand-alone emulator)."""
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
        self.drives[node_id].inject(what, self.clock(), code)

    def position(self) -> np.ndarray:
        """True carrier position [m]."""
        return self.plant.state.position
