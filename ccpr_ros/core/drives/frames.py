# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What the drives send, decoded: TPDOs, EMCY, heartbeats, SDO answers and bus error frames.

:class:`FrameDecoder` keeps one :class:`DriveStatus` per drive up to date from the frames the
master drains each cycle, and classifies what it sees (CiA 301 / CiA 402):

* **EMCY**: code 0x0000 is an error reset (the drive's warnings clear). An EMCY whose error
  register is 0 is a warning (no error is latched in the drive). Any other EMCY is decided by the
  drive's next statusword: fault bit (3) set, a fault (the drive-fault trip names the EMCY);
  clear, a warning (logged, in diagnostics, nothing stops). A warning never stops the rig.
* **statusword**: bit 3 fault, bit 7 warning, bit 9 remote (0 = the drive is in local control),
  and in the cyclic synchronous modes bit 12 "drive follows the command value" (0 = target
  ignored) and, in csp, bit 13 following error.
* **TPDO**: the mapped bytes are used; a longer frame (a drive that pads to DLC 8) is accepted
  and its length noted once; a shorter one is counted as malformed and named when the drive
  counts as lost.
* **heartbeat**: NMT state; a boot-up (0x00) while running means the drive was reset or
  power-cycled.
* **foreign frames**: a frame with an identifier only this master sends (an RPDO, SYNC, NMT,
  an SDO request, its heartbeat) that is not its own echo comes from another master on the
  bus: a fault naming the sender (:func:`.bus.frame_origin`). With the kernel producing SYNC
  (:mod:`.sync`), SYNC frames are the kernel's and count the cycle instead.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Callable

import can
import numpy as np
from canopen.emcy import EmcyError
import canopen.nmt

from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.bus import ECHOES
from ccpr_ros.core.drives.cia402 import Mode, State
from ccpr_ros.core.drives.profile import PdoLayout

SYNC_ID = 0x080
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)  # predefined connection set, TPDO1..4
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
NMT_OPERATIONAL = 5
NMT_BOOTUP = 0
# SocketCAN error classes (linux/can/error.h): these stop the rig; warnings are only counted
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_CRTL = 0x004
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL_SERIOUS = 0x33  # data[1]: RX/TX overflow (0x01, 0x02), error-passive (0x10, 0x20)
SW_REMOTE = 1 << 9
SW_FOLLOWS = 1 << 12  # csp/csv/cst: the drive follows the command value
SW_FOLLOWING_ERROR = 1 << 13  # csp
_EMCY = struct.Struct('<HB5s')
FOREIGN = 'foreign frame'  # the trip's cause


def nmt_state_name(state: int) -> str:
    """Name of an NMT state byte."""
    return canopen.nmt.NMT_STATES.get(state, str(state))


def bus_error(msg: can.Message) -> str | None:
    """What a serious error frame means (bus-off, error-passive, no acknowledge...), or
    ``None`` for a warning that is only counted."""
    cls = msg.arbitration_id
    ctrl = msg.data[1] if len(msg.data) > 1 else 0
    if cls & CAN_ERR_BUSOFF:
        what = 'bus-off'
    elif cls & CAN_ERR_CRTL and ctrl & CAN_ERR_CRTL_SERIOUS:
        what = 'controller error-passive or overflow'
    elif cls & CAN_ERR_ACK:
        what = 'no acknowledge (no drive listening?)'
    elif cls & CAN_ERR_TX_TIMEOUT:
        what = 'transmit timeout'
    else:
        return None
    return f'{what} (error class 0x{cls:X}, data {bytes(msg.data).hex()})'


def emcy_text(code: int, register: int) -> str:
    """``EMCY 0xCODE (meaning), error register 0xRR``."""
    text = EmcyError(code, register, b'', 0.0).get_desc() or 'unknown'
    return f'EMCY 0x{code:04X} ({text}), error register 0x{register:02X}'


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
    short_tpdo: int = 0  # TPDOs shorter than mapped (ignored)
    padded_length: int = 0  # length of longer-than-mapped TPDOs (accepted), 0 = none seen
    emcy: list[tuple[int, str]] = dataclasses.field(default_factory=list)
    pending_emcy: tuple[int, int] | None = None  # (code, register) awaiting the statusword
    warnings: dict[str, str] = dataclasses.field(default_factory=dict)  # key -> text
    counts: int = 0
    velocity_dev: int = 0
    torque_dev: int = 0
    fresh: bool = False
    answers: int = 0  # TPDO frames since the last SYNC (lockstep: all of them answer it)
    sync_of_sample: int = -1
    rebooted: bool = False  # sent a boot-up while running: needs configuring again
    late_cycles: int = 0  # its RPDO went out more than 1.5 periods after the previous one
    late_rpdo: int = 0  # SYNCs that found no new RPDO of it (kernel SYNC: the loop was late)

    @property
    def who(self) -> str:
        """``drive N (winch_N)`` for messages."""
        return f'drive {self.node_id} ({self.joint})'

    @property
    def remote(self) -> bool:
        """Statusword bit 9: the drive takes commands from the bus."""
        return bool(self.statusword & SW_REMOTE)


class _TpdoSlots:
    """Decoding of one mapped TPDO: its struct and where each quantity sits."""

    def __init__(self, layout: PdoLayout) -> None:
        self.codec = layout.struct
        self.size = self.codec.size
        names = layout.names
        self.statusword = names.index('statusword') if 'statusword' in names else None
        self.position = names.index('position_actual') if 'position_actual' in names else None
        self.velocity = names.index('velocity_actual') if 'velocity_actual' in names else None
        self.torque = names.index('torque_actual') if 'torque_actual' in names else None


class FrameDecoder:
    """Route and decode every received frame into the drives' :class:`DriveStatus`.

    :param fault: ``fault(drive or None, cause, detail)`` for what stops the rig.
    :param warn: ``warn(drive, key, text)`` for what is only reported.
    :param sdo: ``sdo(drive_index, data)`` for the answers of the drives' SDO servers.
    :param own_ids: identifiers this master sends: from anyone but itself, a fault
        (a bus that hands them back unmarked, :data:`.bus.ECHOES`: skipped as echoes).
    """

    def __init__(self, drives: list[DriveStatus], tpdo_layouts: tuple[PdoLayout, ...],
                 mode: Mode, own_ids: set[int], fault: Callable, warn: Callable,
                 sdo: Callable[[int, bytes], None]) -> None:
        self.drives = drives
        self.mode = mode
        self._slots = [_TpdoSlots(layout) for layout in tpdo_layouts]
        self._own = set(own_ids)
        self._fault, self._warn, self._sdo = fault, warn, sdo
        self._rx: dict[int, tuple[str, int, int]] = {}
        for i, drive in enumerate(drives):
            nid = drive.node_id
            for k in range(len(tpdo_layouts)):
                self._rx[TPDO_BASES[k] + nid] = ('tpdo', i, k)
            self._rx[0x080 + nid] = ('emcy', i, 0)
            self._rx[0x700 + nid] = ('heartbeat', i, 0)
            self._rx[0x580 + nid] = ('sdo', i, 0)
        self.has_velocity = any(s.velocity is not None for s in self._slots)
        self.has_torque = any(s.torque is not None for s in self._slots)
        self.sync_no = 0
        self.new_sample = False
        self.malformed = 0
        self.unknown = 0
        self.bus_errors = 0
        self.echoes = 0
        self.foreign = 0  # frames of another master (see the module docstring)
        self.foreign_senders: dict[str, int] = {}  # sender -> frames (the first 16 senders)
        self.kernel_sync = False  # the kernel sends SYNC: each one received counts the cycle
        self.on_sync: Callable[[], None] | None = None  # kernel SYNC: called on each
        self.bootups: list[tuple[int, float]] = []  # (drive index, time) during boot

    def handle(self, msg: can.Message, now: float, sender: str | None = None) -> None:
        """Decode one frame; ``sender``: :func:`.bus.frame_origin` of the bus."""
        if msg.is_error_frame:
            self.bus_errors += 1
            what = bus_error(msg)
            if what is not None:
                self._fault(None, 'CAN bus error', what)
            return
        entry = self._rx.get(msg.arbitration_id)
        if entry is None or msg.is_remote_frame or msg.is_extended_id:
            if msg.arbitration_id in self._own and not msg.is_extended_id:
                self._own_id(msg, sender)
            else:
                self.unknown += 1
            return
        kind, i, k = entry
        data = msg.data
        drive = self.drives[i]
        if kind == 'tpdo':
            self._tpdo(drive, self._slots[k], data)
        elif kind == 'sdo':
            self._sdo(i, bytes(data))
        elif kind == 'emcy':
            self._emcy(drive, data)
        elif len(data) != 1:
            self.malformed += 1
        else:
            self._heartbeat(drive, i, data[0] & 0x7F, now)

    def _own_id(self, msg: can.Message, sender: str | None) -> None:
        """A frame with an identifier this master sends: its echo, the kernel's SYNC, or
        another master's frame (a fault naming it and the sender)."""
        can_id = msg.arbitration_id
        if can_id == SYNC_ID and self.kernel_sync:
            self.sync_no += 1
            if self.on_sync is not None:
                self.on_sync()
            return
        if sender == ECHOES:
            self.echoes += 1
            return
        self.foreign += 1
        who = sender or 'another node on the bus'
        if who in self.foreign_senders or len(self.foreign_senders) < 16:
            self.foreign_senders[who] = self.foreign_senders.get(who, 0) + 1
        drive, what = self._own_kind(can_id, bytes(msg.data))
        self._fault(drive, FOREIGN, f'{what} (0x{can_id:03X}, data {bytes(msg.data).hex() or "-"}'
                    f') from {who}: another master sends on this bus what only this driver may')

    def _own_kind(self, can_id: int, data: bytes) -> tuple[DriveStatus | None, str]:
        """The drive a frame of the master's is for (or None) and what it is."""
        by_id = {d.node_id: d for d in self.drives}
        if can_id == SYNC_ID:
            return None, 'SYNC'
        if can_id == 0x000:
            target = data[1] if len(data) > 1 else 0
            return by_id.get(target), f'NMT command to node {target or "all"}'
        for k, base in enumerate(RPDO_BASES):
            if can_id - base in by_id:
                drive = by_id[can_id - base]
                return drive, f'RPDO{k + 1} of {drive.who}'
        if can_id - 0x600 in by_id:
            drive = by_id[can_id - 0x600]
            return drive, f'SDO request to {drive.who}'
        return None, 'the master\'s heartbeat'

    def _tpdo(self, drive: DriveStatus, slots: _TpdoSlots, data) -> None:
        drive.answers += 1
        n = len(data)
        if n < slots.size:
            self.malformed += 1
            drive.short_tpdo += 1
            return
        if n > slots.size and drive.padded_length != n:
            drive.padded_length = n
            self._warn(drive, 'tpdo length', f'TPDOs are {n} bytes long, {slots.size} mapped: '
                       f'the mapped bytes are used')
        values = slots.codec.unpack_from(data)
        if slots.position is not None:
            drive.counts = values[slots.position]
        if slots.velocity is not None:
            drive.velocity_dev = values[slots.velocity]
        if slots.torque is not None:
            drive.torque_dev = values[slots.torque]
        if slots.statusword is None:
            return
        word = values[slots.statusword]
        self._statusword(drive, word)
        drive.tpdos += 1
        if drive.fresh:
            drive.late_tpdo += 1  # two in one SYNC: the previous one came late
        drive.fresh = True
        drive.sync_of_sample = self.sync_no
        self.new_sample = True

    def _statusword(self, drive: DriveStatus, word: int) -> None:
        changed = word != drive.statusword
        drive.statusword = word
        drive.state = cia402.state_of(word)
        if drive.pending_emcy is not None:
            code, register = drive.pending_emcy
            drive.pending_emcy = None
            if not word & cia402.SW_FAULT:
                self._warn(drive, f'emcy 0x{code:04X}', f'{emcy_text(code, register)} while the '
                           f'drive stays in {drive.state.value if drive.state else "?"}: a '
                           f'warning')
            # with the fault bit set, the drive-fault check names the EMCY (drive.emcy)
        if not changed:
            return
        enabled = drive.state is State.OPERATION_ENABLED
        flags = (('warning bit', bool(word & cia402.SW_WARNING), 'statusword bit 7 (warning) '
                  'is set'),
                 ('target ignored', enabled and not word & SW_FOLLOWS,
                  'statusword bit 12 = 0: the drive does not follow its target value'),
                 ('following error', enabled and self.mode is Mode.CSP
                  and bool(word & SW_FOLLOWING_ERROR), 'statusword bit 13: following error'))
        for key, on, text in flags:
            if on:
                self._warn(drive, key, text)
            else:
                drive.warnings.pop(key, None)

    def _emcy(self, drive: DriveStatus, data) -> None:
        if len(data) != 8:
            self.malformed += 1
            return
        code, register, _ = _EMCY.unpack(data)
        if code & 0xFF00 == 0:  # error reset / no error: the drive's warnings are gone
            for key in [k for k in drive.warnings if k.startswith('emcy')]:
                del drive.warnings[key]
            drive.pending_emcy = None
            return
        drive.emcy.append((code, emcy_text(code, register)))
        del drive.emcy[:-8]
        if register == 0:
            self._warn(drive, f'emcy 0x{code:04X}', f'{emcy_text(code, register)}: a warning '
                       f'(no error latched)')
        else:
            drive.pending_emcy = (code, register)

    def _heartbeat(self, drive: DriveStatus, i: int, state: int, now: float) -> None:
        drive.last_heartbeat = now
        previous, drive.nmt_state = drive.nmt_state, state
        if state == NMT_BOOTUP:
            self.bootups.append((i, now))
            if previous is not None:
                drive.rebooted = True
                self._fault(drive, 'drive rebooted', 'sent a boot-up message: it was reset or '
                            'power-cycled; ~/reset_faults configures it again')
        elif state != NMT_OPERATIONAL and previous == NMT_OPERATIONAL:
            self._fault(drive, 'drive left Operational', f'reports NMT state '
                        f'{nmt_state_name(state)}')


class CycleFrames:
    """What the master sends each cycle: one RPDO per drive (controlword and target), SYNC, and
    its own heartbeat when due. The messages are built once and reused: every interface copies
    or packs a message on send.

    :param heartbeat_period: the master's heartbeat period [s] (``can.heartbeat.master``).
    """

    def __init__(self, layout: PdoLayout, target: str, node_ids: tuple[int, ...],
                 master_node_id: int, heartbeat_period: float) -> None:
        self._codec = layout.struct
        self._target_slot = layout.names.index(target)
        self._values = [0] * len(layout.objects)
        self.rpdos = [can.Message(arbitration_id=RPDO_BASES[0] + nid, data=bytes(layout.size),
                                  is_extended_id=False) for nid in node_ids]
        self.sync = can.Message(arbitration_id=SYNC_ID, data=b'', is_extended_id=False)
        self.heartbeat = can.Message(arbitration_id=0x700 + master_node_id, data=b'\x05',
                                     is_extended_id=False)  # operational
        self._heartbeat_period = heartbeat_period
        self._last_heartbeat = -float('inf')
        self.last_rpdo_send: float | None = None  # time.monotonic() of the last RPDO sent
        self.last_sync_send: float | None = None  # time.monotonic() of the last SYNC sent
        self.last_rpdo_command_time: float | None = None  # command time the last RPDOs carry
        self.sync_times = np.full(64, np.nan)  # clock time of SYNC k at k % 64

    def frames(self, words: list[int], targets, now: float,
               sync: bool = True) -> list[can.Message]:
        """This cycle's frames, in the order they go out: RPDOs, SYNC (unless the kernel sends
        it: ``sync`` false), heartbeat if due."""
        values, slot, codec = self._values, self._target_slot, self._codec
        frames = []
        for word, target, msg in zip(words, targets, self.rpdos):
            values[0] = word
            values[slot] = int(target)
            msg.data = bytearray(codec.pack(*values))
            frames.append(msg)
        if sync:
            frames.append(self.sync)
        if now - self._last_heartbeat >= self._heartbeat_period - 1e-9:
            self._last_heartbeat = now
            frames.append(self.heartbeat)
        return frames
