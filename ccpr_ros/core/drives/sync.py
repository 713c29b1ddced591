# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Who sends SYNC, and how late each drive's cycle ran.

**The producer.** Where the bus has a periodic-send service of its own, the SYNC producer is
that service: on SocketCAN python-can's ``bus.send_periodic`` is the kernel's broadcast manager
(BCM), which sends SYNC every control period whatever the interpreter does, so the bus timing no
longer depends on Python. The driver's loop then sends only the RPDOs (and its heartbeat); the
kernel's SYNC frames come back to the master's socket (SocketCAN loops back what other sockets
of the host send) and count the cycles (:attr:`.frames.FrameDecoder.kernel_sync`).

Everywhere else the driver's loop sends SYNC right after the cycle's RPDOs, as before: on
``udp_multicast`` (no such service), on python-can's ``virtual`` bus, and in lockstep or with an
in-process emulator (where SYNC *is* the clock and must follow the cycle). The virtual bus has a
``send_periodic``, but it is python-can's software fallback, a Python thread in this same
interpreter: it does not count as a service (it would stall with the loop, and would no longer
keep each SYNC behind the RPDOs it latches). The criterion is whether the bus class implements
``_send_periodic_internal`` itself (SocketCAN, IXXAT) or inherits python-can's thread.

**The counts, per drive** (on ``/diagnostics`` through can_driver):

* *late cycles*: the drive's RPDO went out more than 1.5 control periods after its previous
  one (the loop woke late; with the loop as the producer, its SYNC came late with it);
* *late RPDOs*: with the kernel as the producer, SYNCs that found no new RPDO of the drive (it
  latched its previous target again); with the loop as the producer there are none by
  construction (each SYNC follows its RPDOs);
* *missing TPDOs* are :attr:`.frames.DriveStatus.lost_tpdo` (a SYNC without the drive's answer),
  *late TPDOs* :attr:`.frames.DriveStatus.late_tpdo`.
"""

from __future__ import annotations

import logging
import time

import can

logger = logging.getLogger(__name__)

KERNEL = 'kernel'
LOOP = 'loop'
LATE_CYCLE = 1.5  # [periods] between two RPDOs of a drive above which its cycle was late


def has_periodic_service(bus: can.BusABC) -> bool:
    """Whether ``bus.send_periodic`` is a service of the interface (SocketCAN: the kernel's
    broadcast manager) rather than python-can's Python thread (module docstring)."""
    return type(bus)._send_periodic_internal is not can.BusABC._send_periodic_internal


class SyncProducer:
    """The SYNC producer of one master, chosen on the first cycle after boot, and the per-drive
    cycle timing (module docstring).

    :param period: the control period [s] (the SYNC period).

    The ``master`` its methods take is the :class:`.master.CanMaster` (its bus, decoder, cycle
    frames and clock; not imported here: the master imports this module).
    """

    def __init__(self, period: float) -> None:
        self.period = period
        self.kind: str | None = None  # KERNEL or LOOP once chosen
        self.why = ''
        self._task = None
        self._decoder = None
        self._last_send: float | None = None
        self._last_sync_no: int | None = None

    def in_cycle(self, master) -> bool:
        """Whether this cycle's frames include SYNC (chooses and starts the producer first)."""
        if self.kind is None:
            self._choose(master)
        return self.kind == LOOP

    def _choose(self, master) -> None:
        bus = master.bus
        self.kind, self.why = LOOP, 'the driver loop sends SYNC after the RPDOs'
        if master.lockstep or master.after_sync is not None:
            self.why += ' (lockstep or in-process drives: SYNC is the clock)'
            return
        if not has_periodic_service(bus):
            self.why += f' ({type(bus).__name__} has no periodic-send service of its own)'
            return
        decoder, out = master.decoder, master.out
        try:
            self._task = bus.send_periodic(out.sync, self.period, store_task=False)
        except (can.CanError, OSError, ValueError, NotImplementedError) as exc:
            self.why += f' (the bus refused a periodic SYNC: {exc})'
            logger.warning('SYNC: %s', self.why)
            return
        self.kind = KERNEL
        self.why = (f'the kernel sends SYNC every {self.period * 1e3:g} ms '
                    f'({type(bus).__name__}.send_periodic)')

        def on_sync() -> None:
            out.sync_times[decoder.sync_no % 64] = master.clock()
            out.last_sync_send = time.monotonic()

        decoder.kernel_sync, decoder.on_sync = True, on_sync
        self._decoder = decoder
        logger.info('SYNC: %s', self.why)

    def rpdos_sent(self, now: float, sync_no: int, drives) -> None:
        """After the cycle's RPDOs went out at ``now`` (SYNC number ``sync_no``): count late
        cycles and late RPDOs of each drive (``drives``: their :class:`.frames.DriveStatus`)."""
        late = self._last_send is not None and now - self._last_send > LATE_CYCLE * self.period
        missed = 0
        if self.kind == KERNEL and self._last_sync_no is not None:
            missed = max(0, sync_no - self._last_sync_no - 1)
        self._last_send, self._last_sync_no = now, sync_no
        if late or missed:
            for drive in drives:
                drive.late_cycles += late
                drive.late_rpdo += missed

    def stop(self) -> None:
        """Stop a kernel SYNC (shutdown); the next cycle chooses again."""
        if self._task is not None:
            try:
                self._task.stop()
            except (can.CanError, OSError) as exc:
                logger.warning('could not stop the kernel SYNC: %s', exc)
            self._task = None
        if self._decoder is not None:
            self._decoder.kernel_sync, self._decoder.on_sync = False, None
            self._decoder = None
        self.kind = None
        self._last_send = self._last_sync_no = None

    def describe(self) -> str:
        """Who sends SYNC, for diagnostics."""
        return self.why or 'not chosen yet (first cycle after boot)'


__all__ = ['KERNEL', 'LOOP', 'SyncProducer', 'has_periodic_service']
