# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Non-blocking SDO: expedited transfers driven by the master's own frame loop, with retries.

canopen's ``SdoClient`` blocks its caller until the answer comes and needs the notifier thread
to read the bus. The driver reads the bus itself once per cycle and must never block it, also
when it configures a drive again after a power cycle or reads 0x6061 before enabling. So a
drive's configuration is written as a generator of :class:`SdoOp` (see :mod:`.configure`),
and :class:`SdoJob` runs it one request at a time: :meth:`SdoJob.poll` sends the next request,
the master hands every 0x580 + id frame to :meth:`SdoJob.on_response`, and a request that is not
answered within ``timeout`` is sent again up to ``retries`` times. An abort or the last timeout
is thrown into the generator (:class:`SdoAbort`, :class:`SdoTimeout`), which may handle it (an
optional object) or let it end the job with a message naming drive, object, abort code and its
meaning.

Only expedited transfers (objects of up to 4 bytes) exist here: every object the driver touches
is one.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Any, Callable, Generator

from canopen.sdo.exceptions import SdoAbortedError

from ccpr_ros.core.rig.errors import DriveError

ABORT_NO_OBJECT = 0x06020000
ABORT_NO_SUBINDEX = 0x06090011
ABORT_READ_ONLY = 0x06010002
#: abort codes that mean "this drive has no such object"
MISSING = (ABORT_NO_OBJECT, ABORT_NO_SUBINDEX)


def abort_meaning(code: int) -> str:
    """CiA 301 meaning of an SDO abort code (canopen's table)."""
    return SdoAbortedError.CODES.get(code, 'unknown abort code')


@dataclasses.dataclass(frozen=True)
class SdoOp:
    """One expedited read (``value`` None) or write of ``index:subindex`` as ``fmt``."""

    what: str  # the object's name, for messages
    index: int
    subindex: int
    fmt: str  # struct code: B b H h I i
    value: int | None = None

    @property
    def name(self) -> str:
        """``what 0xIIII:S`` for messages."""
        return f'{self.what} 0x{self.index:04X}:{self.subindex}'


class SdoFailure(DriveError):
    """An SDO request failed; :attr:`op` is the request."""

    def __init__(self, message: str, op: SdoOp) -> None:
        super().__init__(message)
        self.op = op


class SdoAbort(SdoFailure):
    """The drive aborted the transfer; :attr:`code` is the CiA 301 abort code."""

    def __init__(self, op: SdoOp, code: int, who: str) -> None:
        verb = 'read' if op.value is None else f'write {op.value} to'
        super().__init__(f'{who}: cannot {verb} {op.name}: SDO abort 0x{code:08X} '
                         f'({abort_meaning(code)})', op)
        self.code = code

    @property
    def missing(self) -> bool:
        """The drive has no such object or sub-index."""
        return self.code in MISSING


class SdoTimeout(SdoFailure):
    """No answer after every retry."""


def read(what: str, index: int, subindex: int, fmt: str) -> SdoOp:
    """An :class:`SdoOp` that reads."""
    return SdoOp(what, index, subindex, fmt)


def write(what: str, index: int, subindex: int, fmt: str, value: int) -> SdoOp:
    """An :class:`SdoOp` that writes ``value``."""
    return SdoOp(what, index, subindex, fmt, int(value))


def request_frame(op: SdoOp) -> bytes:
    """The 8 data bytes of the expedited request (CiA 301 7.2.4.3)."""
    head = struct.pack('<HB', op.index, op.subindex)
    if op.value is None:
        return b'\x40' + head + bytes(4)
    data = struct.pack('<' + op.fmt, op.value)
    command = 0x23 | (4 - len(data)) << 2  # expedited, size indicated
    return bytes([command]) + head + data.ljust(4, b'\x00')


Plan = Generator[SdoOp, Any, Any]


class SdoJob:
    """Run one drive's plan of SDO requests, one at a time, without blocking.

    :param send: ``send(can_id, data)`` puts a frame on the bus.
    :param who: ``'drive N (winch_N)'`` for messages.
    """

    def __init__(self, node_id: int, who: str, plan: Plan, send: Callable[[int, bytes], None],
                 timeout: float, retries: int) -> None:
        self.node_id = node_id
        self.who = who
        self._plan = plan
        self._send = send
        self.timeout = timeout
        self.retries = retries
        self.op: SdoOp | None = None
        self._sent_at = 0.0
        self._tries = 0
        self._answer: bytes | None = None
        self.done = False
        self.result: Any = None
        self.error: DriveError | None = None
        self.retried = 0  # requests that needed a retry (for diagnostics)
        self._next: tuple[str, Any] = ('send', None)

    def on_response(self, data: bytes) -> None:
        """A frame from 0x580 + id (the drive's SDO server)."""
        op = self.op
        if op is None or len(data) != 8:
            return
        if struct.unpack_from('<HB', data, 1) != (op.index, op.subindex):
            return
        # A late answer to the retried write of the same object must not answer its read-back.
        upload = data[0] & 0xE0 == 0x40
        if data[0] == 0x80 or (upload if op.value is None else data[0] == 0x60):
            self._answer = bytes(data)

    def poll(self, now: float) -> bool:
        """Advance the plan; returns whether it has finished (see :attr:`result`,
        :attr:`error`)."""
        while not self.done:
            if self.op is None:
                kind, value = self._next
                self._advance(kind, value, now)
                continue
            answer, self._answer = self._answer, None
            if answer is not None:
                self._next = self._decode(answer)
                self.op = None
                continue
            if now - self._sent_at < self.timeout:
                return False
            if self._tries <= self.retries:
                self.retried += self._tries == 1
                self._transmit(now)
                return False
            op, self.op = self.op, None
            self._next = ('throw', SdoTimeout(
                f'{self.who}: no SDO answer for {op.name} within can.sdo_timeout = '
                f'{self.timeout:g} s ({self._tries} tries)', op))
        return True

    def _advance(self, kind: str, value: Any, now: float) -> None:
        try:
            op = self._plan.send(value) if kind == 'send' else self._plan.throw(value)
        except StopIteration as stop:
            self.done, self.result = True, stop.value
            return
        except DriveError as exc:
            self.done, self.error = True, exc
            return
        self.op, self._tries = op, 0
        self._transmit(now)

    def _transmit(self, now: float) -> None:
        self._tries += 1
        self._sent_at = now
        self._send(0x600 + self.node_id, request_frame(self.op))

    def _decode(self, data: bytes) -> tuple[str, Any]:
        op = self.op
        command = data[0]
        if command == 0x80:
            return 'throw', SdoAbort(op, struct.unpack_from('<I', data, 4)[0], self.who)
        if op.value is not None:
            if command == 0x60:
                return 'send', op.value
        elif command & 0xE2 == 0x42:  # expedited upload response
            size = 4 - (command >> 2 & 3) if command & 1 else 4
            raw = data[4:4 + size]
            width = struct.calcsize(op.fmt)
            try:
                return 'send', struct.unpack('<' + op.fmt, raw[:width].ljust(width, b'\x00'))[0]
            except struct.error:
                pass
        elif command & 0xE0 == 0x40:
            return 'throw', SdoFailure(f'{self.who}: {op.name} answered with a segmented '
                                       f'transfer; the driver uses only objects of up to '
                                       f'4 bytes', op)
        return 'throw', SdoFailure(f'{self.who}: unexpected SDO answer to {op.name}: '
                                   f'{data.hex()}', op)


def optional(op: SdoOp) -> Plan:
    """Run ``op``; ``None`` if the drive has no such object (abort 0x0602/0x0609)."""
    try:
        return (yield op)
    except SdoAbort as exc:
        if exc.missing:
            return None
        raise
