# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Network management of the four drives: boot, configuration again after a reboot, park.

Boot (:meth:`DriveBoot.boot`, blocking, before the cycle runs): NMT reset; wait for the boot-up
of every drive sent after that reset (``can.boot_timeout``); configure all drives in parallel
(:mod:`.configure`, one SDO job per :class:`~.drive402.Drive402`); NMT start; wait until every
drive reports Operational. Park (lifecycle deactivate) disables the drives, clears their
heartbeat consumer and puts them in NMT pre-operational; unpark undoes it.

In lockstep simulated time stands still in boot (it passes in SYNC cycles only), so every wait
of boot is bounded by ``can.lockstep_timeout`` of wall time without a frame instead.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from ccpr_ros.core.drives.cia402 import State
from ccpr_ros.core.drives.drive402 import Cause, Drive402
from ccpr_ros.core.drives.frames import NMT_OPERATIONAL
from ccpr_ros.core.drives.sdo import SdoJob, write
from ccpr_ros.core.rig.errors import CcprError, DriveError, DriveTimeoutError

logger = logging.getLogger(__name__)

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET = 0x01, 0x02, 0x80, 0x81
SHUTDOWN_CYCLES = 250  # most cycles a clean shutdown or park may take (0.5 s at 500 Hz)


class DriveBoot:
    """The master's network management (NMT and SDO configuration of every drive).

    :param master: the :class:`~.master.CanMaster` whose bus and drives it manages.
    """

    def __init__(self, master) -> None:
        self.master = master
        self.booted = False
        self.booting = False
        self.error: str | None = None  # why the last boot failed
        self.monitoring = False  # the cycle runs: the drives' heartbeats are watched
        # ~/reset_faults waits for the drives that rebooted to be configured: (blocked,)
        self.reset_after_config: tuple[str | None] | None = None
        # an EDS must hold every object the chosen mode uses; it also gives the PDO counts
        profile = master.profile
        self.dictionary = profile.object_dictionary(master.settings.node_ids[0], master.mode) \
            if profile.eds else None

    def boot(self) -> None:
        """Reset, check and configure every drive, then start them (module docstring).

        :raises DriveTimeoutError: naming every drive that sent no boot-up.
        :raises DriveError: naming the drive and object that failed a check or an SDO.
        """
        self.booted = False
        self.booting = True
        try:
            self._boot()
        except CcprError as exc:
            self.error = str(exc)
            raise
        finally:
            self.booting = False
            for node in self.master.nodes:
                node.job = None
        self.error = None
        self.booted = True
        logger.info('CAN boot complete: %s', self.master.bus_load.describe())

    def _boot(self) -> None:
        master = self.master
        settings, decoder, nodes = master.settings, master.decoder, master.nodes
        where = f'{settings.interface}:{settings.channel}'
        for i, node in enumerate(nodes):
            master.drives[i] = node.renew()
        # nothing from before this boot is the winches' state (configure after a cleanup)
        master.forget_feedback()
        self.monitoring = False
        # A boot-up already waiting is stale (a drive that powered on before this reset):
        # only those sent after our reset count.
        master.discard_waiting()
        decoder.bootups.clear()
        master.send(0x000, bytes([NMT_RESET, 0]))
        self.wait(self._all_booted, master.boot_clock() + settings.boot_timeout)
        missing = [n.status for n in nodes if n.status.nmt_state is None]
        if missing:
            names = ', '.join(f'node {d.node_id} ({d.joint})' for d in missing)
            raise DriveTimeoutError(
                f'no boot-up from drive {names} within {self._limit("can.boot_timeout")} '
                f'after NMT reset on {where}; check power, wiring, termination and the node id '
                f'(can.node_ids = {list(master.settings.node_ids)}). No drive was enabled.')
        for node in nodes:
            self.configure(node)
        seen = len(decoder.bootups)

        def configured() -> bool:
            # A second boot-up (its power-on one was still on its way as the reset went out, or
            # it power-cycled): configure that drive again, from its last reset on.
            nonlocal seen
            for i in sorted({i for i, _ in decoder.bootups[seen:]}):
                logger.info('%s sent another boot-up during the boot: configuring it again',
                            nodes[i].who)
                self.configure(nodes[i])
            seen = len(decoder.bootups)
            return not master.nodes.configuring

        self.finish_jobs(configured)
        failed = [n.config for n in nodes if isinstance(n.config, DriveError)]
        for node in nodes:
            if isinstance(node.config, DriveError):
                node.config = None
        if failed:
            raise failed[0]
        for node in nodes:
            node.status.rebooted = False  # configured after its last boot-up (above)
        master.send(0x000, bytes([NMT_START, 0]))
        if master.lockstep:
            # Their answers to the first SYNC confirm it (a drive sends PDOs in NMT Operational
            # only); their heartbeat needs simulated time, which passes in SYNC cycles only.
            for node in nodes:
                node.status.nmt_state = NMT_OPERATIONAL
            return
        deadline = master.boot_clock() + max(settings.boot_timeout,
                                             3 * settings.drive_heartbeat_period)
        while master.boot_clock() < deadline and any(
                n.status.nmt_state != NMT_OPERATIONAL for n in nodes):
            self.step()
        late = [n.who for n in nodes if n.status.nmt_state != NMT_OPERATIONAL]
        if late:
            raise DriveTimeoutError(f'{", ".join(late)} did not report NMT Operational after '
                                    f'the NMT start on {where}')

    def configure(self, node: Drive402) -> None:
        """Start configuring one drive (boot, after a reboot, unpark)."""
        master = self.master
        node.start_configuration(master.profile, master.settings, self.dictionary, master.send)

    def _limit(self, key: str) -> str:
        """The bound of a boot wait, for messages."""
        settings = self.master.settings
        if self.master.lockstep:
            return (f'can.lockstep_timeout = {settings.lockstep_timeout:g} s of wall time '
                    f'without a frame (lockstep: simulated time stands still in boot)')
        return f'{key} = {getattr(settings, key[4:]):g} s'

    def wait(self, done: Callable[[], bool], deadline: float) -> bool:
        """Step boot until ``done()``; False once ``deadline`` [s of boot_clock] has passed, in
        lockstep once no frame came for ``can.lockstep_timeout`` of wall time."""
        master = self.master
        frames, last = master.tally.frames_in, time.monotonic()
        while not done():
            if master.lockstep:
                if master.tally.frames_in != frames:
                    frames, last = master.tally.frames_in, time.monotonic()
                elif time.monotonic() - last > master.settings.lockstep_timeout:
                    return False
            elif master.boot_clock() >= deadline:
                return False
            self.step()
        return True

    def finish_jobs(self, done: Callable[[], bool] | None = None) -> None:
        """Step boot until every SDO job has ended (each has its timeouts; in lockstep, where
        they count simulated time that stands still in boot, the wall bound of :meth:`wait`)."""
        master = self.master
        if not self.wait(done or (lambda: not master.nodes.configuring), float('inf')):
            names = ', '.join(n.job[1].who for n in master.nodes if n.job is not None)
            for node in master.nodes:
                node.job = None
            raise DriveTimeoutError(f'{names} sent no SDO answer within '
                                    f'{self._limit("can.sdo_timeout")}')

    def _all_booted(self) -> bool:
        seen = {i for i, _ in self.master.decoder.bootups}
        return len(seen) == len(self.master.nodes)

    def step(self) -> None:
        """One step of boot: serve an in-process emulator, read the bus, advance SDO jobs."""
        master = self.master
        if master.after_sync is not None:
            master.after_sync()
        master.drain(master.boot_clock(), wait=0.0 if master.after_sync is not None else 0.001)
        master.poll_jobs(master.boot_clock())

    def configured(self, node: Drive402, job: SdoJob) -> None:
        """A configure job ended: at boot boot reports it; after a reboot start the drive, and
        once no drive waits for its configuration, reset the faults ~/reset_faults asked to."""
        master = self.master
        config = node.configured(job, master.settings.external_watchdog)
        if self.booting:
            return
        if config is None:
            master.trip(node.status, Cause.REBOOT, f'configuring it again failed: {job.error}')
            return
        drive = node.status
        master.send(0x000, bytes([NMT_START, drive.node_id]))
        drive.nmt_state = NMT_OPERATIONAL
        drive.rebooted = False
        logger.info('%s configured again (%d SDO writes)', drive.who, config.writes)
        if not any(n.status.rebooted for n in master.nodes) and self.reset_after_config:
            blocked = self.reset_after_config[0]
            self.reset_after_config = None
            ok, message = master.enable_sequence.reset_latched(blocked)
            (logger.info if ok else logger.error)('~/reset_faults after re-configuration: '
                                                  '%s', message)

    # ------------------------------------------------------------------ park, unpark
    def run_cycles(self, done: Callable[[], bool], limit: int = SHUTDOWN_CYCLES) -> bool:
        """Cycle (the caller's thread; the loop must be stopped) until ``done()``."""
        master = self.master
        real = master.after_sync is None and not master.lockstep
        for _ in range(limit):
            if done():
                return True
            master.cycle()
            if real:
                time.sleep(master.period)
        return done()

    def park(self) -> None:
        """Disable, clear the drives' heartbeat consumer and put them in NMT pre-operational, so
        that the driver may stop cycling without a drive faulting (lifecycle deactivate)."""
        master = self.master
        if not self.booted:
            return
        master.request_enable(False)
        self.run_cycles(lambda: all(n.status.state in (State.SWITCH_ON_DISABLED, State.FAULT,
                                                       None) for n in master.nodes))
        spec = master.profile.objects['heartbeat_consumer']
        for node in master.nodes:
            plan = _single_write('heartbeat consumer', spec.index, spec.subindex, spec.code, 0)
            node.start_job('park', plan, master.send, master.settings.sdo_timeout, 0)
        self.run_cycles(lambda: not master.nodes.configuring)
        for node in master.nodes:
            node.job = None
        master.send(0x000, bytes([NMT_PRE_OPERATIONAL, 0]))
        for node in master.nodes:
            node.status.nmt_state = None
        self.monitoring = False

    def unpark(self) -> None:
        """Undo :meth:`park`: heartbeat consumers written again, NMT start (lifecycle
        activate after a deactivate). Blocking, before the loop starts."""
        master = self.master
        if not self.booted or all(n.status.nmt_state is not None for n in master.nodes):
            return
        for node in master.nodes:
            self.configure(node)
        self.booting = True
        try:
            self.finish_jobs()
        finally:
            self.booting = False
        failed = [n.config for n in master.nodes if isinstance(n.config, DriveError)]
        if failed:
            raise failed[0]
        master.send(0x000, bytes([NMT_START, 0]))
        for node in master.nodes:
            node.status.nmt_state = NMT_OPERATIONAL
            node.status.last_heartbeat = None


def _single_write(what: str, index: int, subindex: int, fmt: str, value: int):
    return (yield write(what, index, subindex, fmt, value))


__all__ = ['DriveBoot', 'NMT_PRE_OPERATIONAL', 'NMT_RESET', 'NMT_START', 'NMT_STOP',
           'SHUTDOWN_CYCLES']
