# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CANopen master for the four winch drives: boot, the SYNC cycle, CiA 402, the supervisor.

The parts, along CANopen's own seams:

* :mod:`.configure` and :mod:`.sdo`: boot and configuration of each drive by SDO (checks, mode
  confirmed on 0x6061, PDOs read first and written where they differ, heartbeats both ways,
  the drive-side fail-safe 0x6007/0x1029), as non-blocking plans with retries;
* :mod:`.frames`: decoding of what the drives send (TPDO, EMCY, heartbeat, SDO answers, bus
  error frames) and its classification (a warning is reported, a fault stops);
* :mod:`.drive402`: one :class:`~.drive402.Drive402` per drive: its phase (an explicit state
  machine, one table), its SDO job, its feedback and its faults;
* :mod:`.group`: the four drives moved together (joint phase, enable checks, feedback);
* :mod:`.boot`: network management (NMT, boot, configuration again after a reboot, park);
* :mod:`.enabling`: enable, disable, fault reset, the controlled stop before a disable;
* :mod:`.targets`: the command path (the latest command, the supervisor's say, device targets);
* :mod:`ccpr_ros.core.model.winch_readout`: the carrier and the rope tensions from the feedback;
* :mod:`ccpr_ros.core.safety.supervisor`: the one safety supervisor every plant runs on, fed
  from the feedback by :mod:`.supervisor_hook`;
* this module: the bus, SYNC, the cycle over the four drives and the joint decisions (stop
  all, homing, what a trip does to the drives).

One cycle (:meth:`CanMaster.cycle`, once per control period, never blocking): read every
waiting frame, advance SDO jobs, check the drives (heartbeat, statusword, lost TPDOs, NMT,
remote bit) and, through the supervisor, the carrier (forward kinematics of the measured winch
angles, its velocity ``J+ theta_dot``, the rope tensions estimated from the drum torque), then
send one RPDO per drive and SYNC (drives latch the RPDO on it and answer with their TPDOs).

**Lockstep** (``lockstep=True``: drives emulated by ``ccpr_drive_emulator --lockstep`` in
another process, or in this one): the simulated clock is the master's own, one control period
per SYNC, as the emulated drives count it too (their plant moves one period per SYNC), so the
two processes keep one time however slow the host is. Every protocol timeout counts it
(heartbeats both ways, lost TPDOs, SDO, enable). After each SYNC the master waits for every
drive's TPDOs answering it (:meth:`CanMaster.cycle`), so a TPDO is always taken for the SYNC
it answers; in real time a TPDO that comes after the next SYNC is taken for that one (and
counted late), which, over a link slower than a CAN bus, corrupts the speeds and the tension
estimate. What waits on another process is bounded by ``can.lockstep_timeout`` of wall time:
the drives' answers, the controller's commands (the watchdog counts the wall clock, as
sim_plant's lockstep does), a boot (in which simulated time stands still: it passes in SYNC
cycles only).

What a trip does: the supervisor latches every trip in one list (drive faults too), cleared by
:meth:`CanMaster.reset_faults`. A **controlled** trip (envelope, speed, tension, slack, command
watchdog, command source) keeps the drives in Operation Enabled and sends the supervisor's stop:
in cst its PD voltages through the motor model as torque, in csp/csv its braking reference as
set-points, then it holds. A trip **without a usable state** (drive fault, lost heartbeat, bus
error, lost TPDOs, NMT change, reboot, implausible feedback) quick-stops all four drives per
CiA 402 (a cable robot cannot run on three ropes).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Callable

import can
import numpy as np

from ccpr_ros.core.drives.boot import DriveBoot, NMT_STOP
from ccpr_ros.core.drives.bus import frame_origin, open_bus
from ccpr_ros.core.drives.busload import BusLoad, checked_bus_load
from ccpr_ros.core.drives.cia402 import Mode
from ccpr_ros.core.drives.drive402 import Cause, Event
from ccpr_ros.core.drives.enabling import EnableSequence
from ccpr_ros.core.drives.group import DriveGroup, Feedback
from ccpr_ros.core.drives.frames import (CycleFrames, DriveStatus, FrameDecoder, NMT_OPERATIONAL,
                                         RPDO_BASES, SYNC_ID)
from ccpr_ros.core.drives.homing import Home
from ccpr_ros.core.drives.profile import DriveProfile, load_profile, TARGET_OF_MODE
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.drives.sync import SyncProducer
from ccpr_ros.core.drives.supervisor_hook import SupervisorHook
from ccpr_ros.core.drives.targets import CommandPath
from ccpr_ros.core.drives.units import DeviceUnits
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.model.winch_readout import CarrierReadout
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.errors import CcprError, DriveError, DriveFaultError
from ccpr_ros.core.safety import supervisor as safety
from ccpr_ros.core.safety.supervisor import SafetySupervisor

logger = logging.getLogger(__name__)

MAX_FRAMES_PER_CYCLE = 1000  # bound on one drain, so a babbling node cannot stall the loop
_BUS_FAILED = object()  # what _receive returns when the bus failed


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
    sdo_retries: int


class _Tally:
    """The master's running counts (:class:`Counters` is their snapshot)."""

    def __init__(self) -> None:
        self.cycles = 0
        self.frames_in = 0
        self.frames_out = 0
        self.sdo_retries = 0

    def counters(self, decoder: FrameDecoder) -> Counters:
        """The counts now, with the decoder's."""
        return Counters(cycles=self.cycles, syncs=decoder.sync_no, frames_in=self.frames_in,
                        frames_out=self.frames_out, malformed=decoder.malformed,
                        unknown=decoder.unknown, bus_errors=decoder.bus_errors,
                        sdo_retries=self.sdo_retries)


class _SimulatedClock:
    """Lockstep: the time of the latest SYNC [s], one control period per cycle."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class CanMaster:
    """The driver's protocol logic; ``can_driver`` and ``sim_can`` call it and convert messages.

    Thread safety: none; the node calls every method under one lock.

    :param bus: an open python-can bus (default: :func:`open_bus` from the settings).
    :param clock: monotonic time source [s] of the cycle (tests: a stepped clock; lockstep: the
        simulated time).
    :param after_sync: the in-process emulator's ``service``: called at the start of each cycle
        and right after each SYNC is sent, and in every step of boot and shutdown; the master
        then reads the answers within the same cycle.
    :param boot_clock: time source of boot's deadlines (default: the wall's monotonic clock).
    :param truth: in simulation, ``truth() -> (position, velocity, tensions, slack)`` of the
        plant: the supervisor checks it too.
    :param lockstep: run on the simulated clock of the module docstring (``clock`` and
        ``boot_clock`` are then that clock); only with emulated drives in lockstep.
    """

    def __init__(self, rig: Rig, settings: CanSettings, profile: DriveProfile | None = None,
                 bus: can.BusABC | None = None, clock: Callable[[], float] = time.monotonic,
                 after_sync: Callable[[], object] | None = None,
                 boot_clock: Callable[[], float] = time.monotonic,
                 truth: Callable[[], tuple] | None = None, lockstep: bool = False) -> None:
        self.rig = rig
        self.settings = settings
        self.profile = profile if profile is not None else load_profile(
            settings.drive_profile or None)
        self.mode: Mode = settings.mode
        node_ids = tuple(settings.node_ids)
        rpdo_layout = self.profile.rpdo[self.mode]
        tpdo_layouts = self.profile.tpdo[self.mode]
        self.bus_load: BusLoad = checked_bus_load(rig.control.rate_hz, settings, self.profile)
        self.period = rig.control.period
        self.lockstep = lockstep
        if lockstep:
            clock = boot_clock = _SimulatedClock()
        self.clock = clock
        self.boot_clock = boot_clock
        self.after_sync = after_sync
        units = DeviceUnits.from_settings(settings, rig)
        self.supervisor = SafetySupervisor(
            rig, settings.lockstep_timeout if lockstep else settings.command_timeout)
        self.supervisor.set_enabled(False, 0.0)  # the drives start disabled
        actuator = ActuatorModel.from_rig(rig)
        self.commands = CommandPath(rig, settings, units, actuator, self.supervisor, clock)
        self.readout = CarrierReadout(rig, settings.home_position, actuator, self.period)
        self.hook = SupervisorHook(rig, self.supervisor, self.readout, clock, lockstep, truth)
        self.nodes = DriveGroup.of(node_ids, rig.joints, units, tpdo_layouts[0].size)
        own = {*(base + nid for base in RPDO_BASES for nid in node_ids), SYNC_ID,
               0x700 + settings.master_node_id, 0x000, *(0x600 + nid for nid in node_ids)}
        self.decoder = FrameDecoder(self.nodes.statuses, tpdo_layouts, self.mode,
                                    own, self._on_fault, self._on_warning, self._on_sdo)
        self.out = CycleFrames(rpdo_layout, TARGET_OF_MODE[self.mode], node_ids,
                               settings.master_node_id, settings.master_heartbeat_period)
        self.network = DriveBoot(self)
        self.sync = SyncProducer(self.period)
        self._bus = bus
        self._owns_bus = bus is None
        self.tally = _Tally()
        self._feedback: Feedback | None = None
        self.home = Home(settings, rig)
        self.enable_sequence = EnableSequence(self)

    # ------------------------------------------------------------------ the parts
    @property
    def bus(self) -> can.BusABC:
        """The python-can bus (opened on first use)."""
        if self._bus is None:
            self._bus = open_bus(self.settings)
        return self._bus

    @property
    def drives(self) -> list[DriveStatus]:
        """What is known of each drive from its frames (the decoder keeps it up to date)."""
        return self.decoder.drives

    def boot(self) -> None:
        """Reset, check and configure every drive, then start them (blocking; not a callback):
        :meth:`.boot.DriveBoot.boot`."""
        self.network.boot()

    def forget_feedback(self) -> None:
        """A new boot: nothing from before it is the winches' state."""
        self._feedback = None
        self.readout.restart()

    def discard_waiting(self) -> None:
        """Drop every frame waiting on the bus (boot: stale boot-ups)."""
        for _ in range(MAX_FRAMES_PER_CYCLE):
            if self.bus.recv(0.0) is None:
                return

    def poll_jobs(self, now: float) -> None:
        """Advance every drive's SDO job; act on those that ended."""
        for node, purpose, job in self.nodes.poll_jobs(now):
            self.tally.sdo_retries += job.retried
            if purpose == 'configure':
                self.network.configured(node, job)
            elif purpose == 'mode':
                self.enable_sequence.mode_checked(node, job, now)

    # ------------------------------------------------------------------ commands
    def set_voltage_command(self, u: np.ndarray, now: float | None = None) -> None:
        """Latest valid PD voltages [V] (4,) from ``motor_commands`` (cst)."""
        self.commands.set_voltage(u, now)

    def set_setpoint(self, theta: np.ndarray, theta_dot: np.ndarray,
                     now: float | None = None) -> None:
        """Latest valid winch set-point [rad], [rad/s] (4,) from ``winch_setpoint`` (csp,
        csv)."""
        self.commands.set_setpoint(theta, theta_dot, now)

    @property
    def uses_setpoint(self) -> bool:
        """Whether the mode takes ``winch_setpoint`` (csp, csv) instead of voltages (cst)."""
        return self.mode is not Mode.CST

    @property
    def faults(self) -> list[safety.Trip]:
        """The latched trips (the supervisor's one list: drive faults and carrier checks)."""
        return self.supervisor.trips

    def request_enable(self, enable: bool) -> tuple[bool, str]:
        """``~/enable`` (:meth:`.enabling.EnableSequence.request`); :meth:`cycle` walks the
        drives through the transitions."""
        return self.enable_sequence.request(enable)

    def reset_faults(self, blocked: str | None = None) -> tuple[bool, str]:
        """``~/reset_faults`` (:meth:`.enabling.EnableSequence.reset_faults`)."""
        return self.enable_sequence.reset_faults(blocked)

    def set_home(self) -> tuple[bool, str]:
        """``~/set_home``: record winch offsets with the carrier at ``can.homing.position``.

        Refused while enabled, and when a saved home puts the carrier farther than
        ``can.homing.tolerance`` from the homing position (a wrong place, or a slipped rope):
        the message says where the carrier seems to be and how to home anyway.
        """
        if self.nodes.goal_enabled:
            return False, 'cannot set home while enabled: disable first'
        stale = self.nodes.without_sample()
        if stale:
            return False, f'cannot set home: no position yet from drive(s) {stale}'
        fk = self.readout.carrier_position(self._feedback)
        ok, message = self.home.set(self.nodes.theta_raw, fk[0] if fk is not None else None)
        if ok:
            self.readout.guess = self.settings.home_position.copy()
            self._feedback = None  # republish at once in absolute angles
            self._update_feedback()
        return ok, message

    def stop_and_disable(self) -> None:
        """Stop the carrier, then disable (:meth:`.enabling.EnableSequence.stop_and_disable`)."""
        self.enable_sequence.stop_and_disable()

    # ------------------------------------------------------------------ the cycle
    def cycle(self, now: float | None = None) -> Feedback | None:
        """One control period: read, check, advance, send RPDOs and SYNC. Never blocks.

        In lockstep the cycle is one period of simulated time later than the last, and waits
        for the drives' answers to its SYNC (at most ``can.lockstep_timeout`` of wall time;
        a drive that does not answer is lost: quick stop).

        :returns: the latest feedback (``None`` until every drive has sent a TPDO).
        """
        self.tally.cycles += 1
        if not self.network.booted:
            return None
        if self.lockstep:
            self.clock.t += self.period  # the time of this cycle's SYNC
        now = self.clock() if now is None else now
        if not self.network.monitoring:
            self.network.monitoring = True
            for drive in self.drives:
                drive.last_heartbeat = now
        if self.after_sync is not None:
            # an in-process emulator runs only when called: let it send what fell due since
            # the last cycle (heartbeats), as real drives would have while this process slept
            self.after_sync()
        self.drain(now)
        self.poll_jobs(now)
        self._check_drives(now)
        self._supervise(now)
        self._send_cycle(now)
        if self.after_sync is not None or self.lockstep:
            if self.after_sync is not None:
                self.after_sync()
            else:
                self._await_answers(now)
            self.drain(now)
            self._check_drives(now)
        return self._feedback

    def _await_answers(self, now: float) -> None:
        """Lockstep: receive until every drive that answered the last SYNC has sent all its
        TPDOs answering this one (the drives' process sends what fell due at a SYNC before
        them, so it has all come too), for at most ``can.lockstep_timeout`` of wall time."""
        want = len(self.profile.tpdo[self.mode])
        waiting = [d for d in self.drives if d.nmt_state == NMT_OPERATIONAL and not d.rebooted
                   and d.consecutive_lost == 0]
        timeout = self.settings.lockstep_timeout
        deadline = time.monotonic() + timeout
        while True:
            waiting = [d for d in waiting if d.answers < want]
            left = deadline - time.monotonic()
            if not waiting or left <= 0.0:
                break
            if self._receive(left, now) is _BUS_FAILED:
                return
        for drive in waiting:
            self.trip(drive, Cause.TPDO_LOST, f'no TPDO answering SYNC {self.decoder.sync_no} '
                      f'within can.lockstep_timeout = {timeout:g} s of wall time (lockstep: '
                      f'the drives\' process died or stalled)')

    def keep_alive(self) -> None:
        """Lockstep, while the clock waits for the controller: the driver's heartbeat, without a
        SYNC, so that the emulated drives know the driver lives (they count time in SYNCs)."""
        if self.network.booted and self.network.monitoring:
            heartbeat = self.out.heartbeat
            self.send(heartbeat.arbitration_id, bytes(heartbeat.data))

    def controller_gone(self) -> bool:
        """Lockstep, between cycles, while the clock waits for the controller's answer to the
        last state: the supervisor's checks, the command watchdog on the wall clock. Returns
        whether the watchdog has found the controller gone (then cycles must go on without it,
        so that the supervisor's stop plays out)."""
        if self._feedback is not None:
            self._supervise(self.clock())
        return any(t.cause == safety.WATCHDOG for t in self.supervisor.trips)

    def _receive(self, wait: float, now: float):
        """One frame received (within ``wait`` s) and handled: the frame, None when none came,
        or ``_BUS_FAILED`` when the bus failed (a bus-error fault, latched)."""
        try:
            msg = self.bus.recv(wait)
        except (can.CanError, OSError) as exc:
            self.decoder.bus_errors += 1
            self._on_fault(None, Cause.BUS_ERROR, f'receive failed: {exc}')
            return _BUS_FAILED
        if msg is not None:
            self.tally.frames_in += 1
            self.decoder.handle(msg, now, frame_origin(self.bus))
        return msg

    def drain(self, now: float, wait: float = 0.0) -> None:
        """Handle every waiting frame (the first may be waited for ``wait`` s)."""
        decoder = self.decoder
        for _ in range(MAX_FRAMES_PER_CYCLE):
            msg = self._receive(wait, now)
            if msg is _BUS_FAILED:
                return
            wait = 0.0
            if msg is None:
                break
        if decoder.new_sample:
            decoder.new_sample = False
            self._update_feedback()

    def _on_sdo(self, i: int, data: bytes) -> None:
        self.nodes[i].on_sdo(data)

    def _on_fault(self, drive: DriveStatus | None, cause: str, detail: str) -> None:
        if self.network.booting:
            return  # boot reports what fails itself
        if cause == Cause.REBOOT:
            lost = self.home.lost(drive.who)
            if lost:
                self._feedback = None
                detail += lost
            drive.sync_of_sample = -1
        self.trip(drive, cause, detail)

    def _on_warning(self, drive: DriveStatus, key: str, text: str) -> None:
        if drive.warnings.get(key) != text:
            logger.warning('%s: %s', drive.who, text)
        drive.warnings[key] = text

    def trip(self, drive: DriveStatus | None, cause: str, detail: str,
             controlled: bool = False) -> None:
        """Latch a trip; without a usable state, quick-stop every drive."""
        source = drive.who if drive is not None else 'CAN bus'
        if self.supervisor.trip(cause, detail, self.clock(), controlled=controlled,
                                source=source):
            logger.error('%s: %s: %s', 'controlled stop' if controlled else
                         'quick stop of all drives', source, detail)
        if not controlled:
            self.nodes.fire(Event.QUICK_STOP, None)

    def _update_feedback(self) -> None:
        """Feedback from the newest TPDO of each drive; the supervisor hears of each sample."""
        fb = self.nodes.feedback(self.out.sync_times, self.period, self.decoder,
                                 self.home.offsets, renew=self._feedback is None)
        if fb is not None:
            self._feedback = fb
            self.hook.sampled(fb)

    def _check_drives(self, now: float) -> None:
        """The drives' own conditions (each trips all drives: quick stop), and the joint one:
        every drive in Operation Enabled within :data:`.group.ENABLE_TIMEOUT` of switching on."""
        settings = self.settings
        enabled = self.nodes.goal_enabled
        for node in self.nodes:
            for cause, detail in node.problems(now, settings.drive_heartbeat_timeout,
                                               settings.max_lost_tpdo, enabled,
                                               lambda: self.nodes.enabled):
                self.trip(node.status, cause, detail)
        overdue = self.nodes.enable_overdue(now)
        if overdue is not None:
            self.trip(None, Cause.ENABLE, overdue)

    def _supervise(self, now: float) -> None:
        """The supervisor's checks of the carrier (:class:`.supervisor_hook.SupervisorHook`),
        and what its state asks of the drives: a quick stop when it faulted, a disable once the
        carrier is held after :meth:`stop_and_disable`."""
        problem = self.hook.check(now, self._feedback, self.nodes.enabled,
                                  self.decoder.has_torque)
        if problem is not None:
            self.trip(None, safety.STATE, f'implausible drive feedback: {problem}')
        if self.supervisor.state is safety.State.FAULTED and self.nodes.goal_enabled:
            self.nodes.fire(Event.QUICK_STOP, None)
        self.enable_sequence.disable_if_held(now)

    def _send_cycle(self, now: float) -> None:
        """Lost-TPDO bookkeeping, controlwords and targets, RPDOs, SYNC, master heartbeat."""
        decoder, nodes, out = self.decoder, self.nodes, self.out
        nodes.count_answers(decoder.sync_no)
        if nodes.all_operation_enabled():
            self.enable_sequence.activate(now, self._feedback)
        active = self.enabled
        offsets = self.home.offsets
        if not active or offsets is None:
            targets = self.commands.hold(self.nodes.theta_raw)
        else:
            targets = self.commands.targets(now, nodes.enabled_since, self._feedback,
                                            self.nodes.theta_raw, offsets)
        bus = self.bus
        frames = out.frames(nodes.controlwords(now), targets, now, self.sync.in_cycle(self))
        self.sync.rpdos_sent(now, decoder.sync_no, self.drives)
        for k, msg in enumerate(frames):
            try:
                bus.send(msg)
            except (can.CanError, OSError) as exc:
                decoder.bus_errors += 1
                self._on_fault(None, Cause.BUS_ERROR, f'send of 0x{msg.arbitration_id:03X} '
                               f'failed: {exc}')
                continue
            self.tally.frames_out += 1
            if k == 0:
                out.last_rpdo_send = time.monotonic()
                out.last_rpdo_command_time = self.commands.time if active else None
            if msg.arbitration_id == SYNC_ID:
                decoder.sync_no += 1
                out.sync_times[decoder.sync_no % 64] = self.clock()
                out.last_sync_send = time.monotonic()

    def send(self, can_id: int, data: bytes) -> None:
        """Send one frame (NMT, SDO); in boot a failure raises, else it is a bus-error trip."""
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            self.tally.frames_out += 1
        except (can.CanError, OSError) as exc:
            self.decoder.bus_errors += 1
            if self.network.booting:
                raise DriveError(f'cannot send on {self.settings.interface}:'
                                 f'{self.settings.channel}: {exc}') from exc
            self._on_fault(None, Cause.BUS_ERROR, f'send of 0x{can_id:03X} failed: {exc}')

    # ------------------------------------------------------------------ status
    @property
    def enabled(self) -> bool:
        """All drives in Operation Enabled and commands flowing."""
        return self.nodes.enabled

    @property
    def feedback(self) -> Feedback | None:
        """Latest feedback (see :meth:`cycle`)."""
        return self._feedback

    @property
    def counters(self) -> Counters:
        """Frame counters."""
        return self.tally.counters(self.decoder)

    # ------------------------------------------------------------------ shutdown
    def shutdown(self) -> None:
        """A clean exit: stop and disable the drives (brakes hold), clear their heartbeat
        consumer, NMT stop, release the bus. The drives are left in Switch On Disabled and NMT
        Stopped, with no EMCY (the loop thread must be stopped first)."""
        try:
            if self.network.booted and self._bus is not None:
                self.network.park()
                self.send(0x000, bytes([NMT_STOP, 0]))
        except (can.CanError, OSError, CcprError) as exc:
            logger.warning('could not stop the drives cleanly on shutdown: %s', exc)
        self.network.booted = False
        self.sync.stop()
        if self._owns_bus and self._bus is not None:
            self._bus.shutdown()
        self._bus = None


def raise_for(master: CanMaster) -> None:
    """Raise :class:`DriveFaultError` listing the latched faults (for scripts)."""
    if master.faults:
        raise DriveFaultError(master.supervisor.fault_text())


__all__ = ['CanMaster', 'Cause', 'Counters', 'DriveStatus', 'Feedback', 'open_bus', 'raise_for']
