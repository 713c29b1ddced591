# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""One CiA 402 drive as the master sees it: its phase, its SDO job, its feedback, its faults.

python canopen's ``BaseNode402`` keeps one node's power state and walks its ``State402`` tables
with setters that busy-wait; ros2_canopen gives each drive its own driver object. Here each of
the four drives is a :class:`Drive402`, stepped once per SYNC cycle by the master, never
blocking:

* **phase** (:class:`Phase`): where the master is taking the drive, as one explicit machine whose
  transitions are all in :data:`TRANSITIONS` (a dict; an event a phase does not take is refused
  with :class:`DriveStateError`). The phase fixes the CiA 402 goal (:data:`GOAL_OF`); the
  controlword that moves the drive one power state closer to it comes from
  :func:`.cia402.next_controlword`, the power state from the statusword by
  :func:`.cia402.state_of` (in :mod:`.frames`): one table each, in :mod:`.cia402`.
* **job**: the drive's one SDO job at a time (configure at boot or after a reboot, read of the
  mode on 0x6061 before enabling, clear of the heartbeat consumer when parking);
* **feedback**: the decoded TPDO state (:class:`~.frames.DriveStatus`) and the winch angle,
  speed and acceleration from it;
* **faults**: heartbeat loss, the fault bit (with the last EMCY), lost TPDOs, leaving Operation
  Enabled, local control; and the fault-reset edges on controlword bit 7.

The four drives move together (a cable robot cannot run on three ropes): the master fires the
joint events (:attr:`Event.SWITCH_ON` once every drive confirmed its mode, :attr:`Event.ACTIVATE`
once every drive is in Operation Enabled, a quick stop of all) on every drive at once.
"""

from __future__ import annotations

import enum
import logging
from typing import Callable, Iterator

import numpy as np

from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.cia402 import Goal, State
from ccpr_ros.core.drives.configure import configure_drive, DriveConfig
from ccpr_ros.core.drives.frames import DriveStatus, NMT_OPERATIONAL
from ccpr_ros.core.drives.sdo import SdoJob
from ccpr_ros.core.rig.errors import DriveError
from ccpr_ros.core.safety import supervisor as safety

logger = logging.getLogger(__name__)

#: cycles in which a drive in Fault gets the fault-reset edge before a fault counts again
FAULT_RESET_CYCLES = 50


class Phase(enum.Enum):
    """Where the master is taking one drive."""

    DISABLED = 'disabled'  # quick stop if moving, then disable voltage: the brakes hold
    CONFIRMING = 'confirming its mode'  # ~/enable: reading the mode on 0x6061 first
    CONFIRMED = 'mode confirmed'  # waiting for the other drives to confirm theirs
    ENABLING = 'enabling'  # CiA 402 switch-on: shutdown, switch on, enable operation
    ENABLED = 'enabled'  # every drive in Operation Enabled: commands go through
    QUICK_STOP = 'quick stop'  # a trip without a usable state: quick stop, then stay off
    FAULT_RESET = 'fault reset'  # the reset edge on bit 7 to a drive in Fault, then disabled


class Event(enum.Enum):
    """What moves a drive from one phase to the next."""

    ENABLE = 'enable'  # ~/enable true was accepted: read the mode first
    MODE_CONFIRMED = 'confirm its mode'  # 0x6061 shows the configured mode
    SWITCH_ON = 'switch on'  # every drive confirmed its mode
    ACTIVATE = 'activate'  # every drive is in Operation Enabled and the set-points fit
    DISABLE = 'disable'  # ~/enable false, lifecycle deactivate
    QUICK_STOP = 'quick stop'  # a trip without a usable state (of any drive, or the carrier)
    FAULT_RESET = 'reset faults'  # ~/reset_faults cleared trips without a usable state
    RESET_DONE = 'end the fault reset'  # the reset edges have all been sent


#: every transition of :class:`Phase`: ``(phase, event) -> next phase``; nothing else is taken
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    **{(phase, Event.DISABLE): Phase.DISABLED for phase in Phase},
    **{(phase, Event.QUICK_STOP): Phase.QUICK_STOP for phase in Phase},
    **{(phase, Event.FAULT_RESET): Phase.FAULT_RESET for phase in Phase},
    (Phase.DISABLED, Event.ENABLE): Phase.CONFIRMING,
    (Phase.FAULT_RESET, Event.ENABLE): Phase.CONFIRMING,
    (Phase.QUICK_STOP, Event.ENABLE): Phase.CONFIRMING,
    (Phase.CONFIRMING, Event.MODE_CONFIRMED): Phase.CONFIRMED,
    (Phase.CONFIRMED, Event.SWITCH_ON): Phase.ENABLING,
    (Phase.ENABLING, Event.ACTIVATE): Phase.ENABLED,
    (Phase.FAULT_RESET, Event.RESET_DONE): Phase.DISABLED,
}

#: the CiA 402 goal of each phase (what :func:`.cia402.next_controlword` steers towards)
GOAL_OF: dict[Phase, Goal] = {
    Phase.DISABLED: Goal.DISABLED,
    Phase.CONFIRMING: Goal.DISABLED,
    Phase.CONFIRMED: Goal.DISABLED,
    Phase.ENABLING: Goal.ENABLED,
    Phase.ENABLED: Goal.ENABLED,
    Phase.QUICK_STOP: Goal.QUICK_STOP,
    Phase.FAULT_RESET: Goal.DISABLED,
}


class Cause:
    """Causes of the trips the master finds (the supervisor's own are in core.safety)."""

    HEARTBEAT = 'drive heartbeat lost'
    DRIVE_FAULT = 'drive fault'
    BUS_ERROR = 'CAN bus error'
    TPDO_LOST = 'no TPDO'
    NMT = 'drive left Operational'
    REBOOT = 'drive rebooted'
    LEFT_ENABLED = 'drive left Operation Enabled'
    ENABLE = 'enable failed'
    STOP = safety.REQUESTED


class DriveStateError(DriveError):
    """An event the drive's phase does not take (a bug in the caller, never a bus condition)."""


class Drive402:
    """One drive's phase, SDO job, feedback and faults.

    :param status: what the frame decoder keeps up to date from the drive's frames.
    :param scales: SI per device unit of position, velocity and torque of this drive.
    :param tpdo_size: bytes mapped in its first TPDO (for messages).
    """

    def __init__(self, status: DriveStatus, scales: tuple[float, float, float],
                 tpdo_size: int) -> None:
        self.status = status
        self.tpdo_size = tpdo_size
        self.phase = Phase.DISABLED
        self.since: float | None = None  # clock time the phase was entered
        self.job: tuple[str, SdoJob] | None = None  # (purpose, job)
        self.config: DriveConfig | DriveError | None = None
        self.reset_edges = 0  # cycles left in which the drive, if in Fault, gets the reset edge
        self.reset_tried = False  # a fault reset was sent since the drive last showed no fault
        self.count_scale, self.velocity_scale, self.torque_scale = scales
        self.theta_raw = 0.0  # [rad] encoder angle of the newest sample
        self.rate = 0.0  # [rad/s]
        self.accel = 0.0  # [rad/s^2]
        self.prev_sync = -1  # SYNC of the newest sample taken (-1: none since boot)

    @property
    def who(self) -> str:
        """``drive N (winch_N)`` for messages."""
        return self.status.who

    @property
    def goal(self) -> Goal:
        """The CiA 402 goal of the phase."""
        return GOAL_OF[self.phase]

    # ------------------------------------------------------------------ the phase machine
    def can(self, event: Event) -> bool:
        """Whether the phase takes ``event``."""
        return (self.phase, event) in TRANSITIONS

    def fire(self, event: Event, now: float | None = None) -> Phase:
        """Take ``event``: the next phase from :data:`TRANSITIONS`.

        :raises DriveStateError: if the phase does not take it, naming the phases that do.
        """
        following = TRANSITIONS.get((self.phase, event))
        if following is None:
            valid = ', '.join(p.value for p in Phase if (p, event) in TRANSITIONS)
            raise DriveStateError(f'{self.who}: cannot {event.value} while {self.phase.value} '
                                  f'(only while {valid})')
        if following is Phase.FAULT_RESET:
            self.reset_edges = FAULT_RESET_CYCLES
            self.reset_tried = True
        self.phase = following
        self.since = now
        return following

    def controlword(self, now: float) -> int:
        """This cycle's controlword: one transition towards the goal; in the fault-reset window
        the rising edge on bit 7 to a drive in Fault (0 on even cycles, reset on odd ones)."""
        reset = self.reset_edges > 0
        if reset:
            self.reset_edges -= 1
            if self.reset_edges == 0 and self.phase is Phase.FAULT_RESET:
                self.fire(Event.RESET_DONE, now)
        return cia402.next_controlword(self.status.state, GOAL_OF[self.phase],
                                       fault_reset=reset and self.reset_edges % 2 == 0)

    # ------------------------------------------------------------------ the SDO job
    def start_job(self, purpose: str, plan, send: Callable[[int, bytes], None], timeout: float,
                  retries: int) -> None:
        """Run ``plan`` (an SDO generator) as the drive's job, replacing one that runs."""
        status = self.status
        self.job = (purpose, SdoJob(status.node_id, status.who, plan, send, timeout, retries))

    def start_configuration(self, profile, settings, dictionary, send) -> None:
        """Configure the drive (:func:`.configure.configure_drive`): boot, reboot, unpark."""
        status = self.status
        plan = configure_drive(status.who, status.node_id, profile, settings, dictionary)
        self.start_job('configure', plan, send, settings.sdo_timeout, settings.sdo_retries)

    def poll_job(self, now: float) -> tuple[str, SdoJob] | None:
        """Advance the job; the finished ``(purpose, job)``, else ``None``."""
        entry = self.job
        if entry is None or not entry[1].poll(now):
            return None
        self.job = None
        return entry

    def on_sdo(self, data: bytes) -> None:
        """An answer of the drive's SDO server."""
        if self.job is not None:
            self.job[1].on_response(data)

    def configured(self, job: SdoJob, external_watchdog: bool) -> DriveConfig | None:
        """Record what a finished configure job found; the config, or ``None`` if it failed."""
        if job.error is not None:
            self.config = job.error
            return None
        config: DriveConfig = job.result
        self.config = config
        for note in config.notes:
            logger.warning(note)
        if config.failsafe_missing and not external_watchdog:
            logger.warning('%s lacks %s: it will not be enabled (can.failsafe.external_watchdog '
                           'is false)', self.who, ' and '.join(config.failsafe_missing))
        return config

    # ------------------------------------------------------------------ feedback
    def renew(self) -> DriveStatus:
        """A fresh status for a new boot (nothing from before it is the winch's state)."""
        self.status = DriveStatus(self.status.node_id, self.status.joint)
        self.prev_sync = -1
        return self.status

    def take_sample(self, sync_times: np.ndarray, period: float, has_velocity: bool) -> bool:
        """Angle, speed and acceleration from the newest TPDO; whether it was new.

        The speed is the drive's velocity actual where mapped, else successive angles over the
        measured time between the two SYNCs the samples answer (not the nominal period: SYNC
        jitter would go straight into the speed)."""
        status = self.status
        sync, prev = status.sync_of_sample, self.prev_sync
        if sync == prev:
            return False
        theta = status.counts * self.count_scale
        if prev >= 0:
            dt = sync_times[sync % 64] - sync_times[prev % 64]
            if not dt > 0.0 or sync - prev >= 64:
                dt = (sync - prev) * period
            speed = status.velocity_dev * self.velocity_scale if has_velocity \
                else (theta - self.theta_raw) / dt
            self.accel = (speed - self.rate) / dt
            self.rate = speed
        elif has_velocity:
            self.rate = status.velocity_dev * self.velocity_scale
        self.theta_raw, self.prev_sync = theta, sync
        return True

    def count_answers(self, sync_no: int) -> None:
        """Before a SYNC: count a TPDO missing for the last one, start counting anew."""
        status = self.status
        if sync_no > 0 and not status.fresh and status.nmt_state == NMT_OPERATIONAL \
                and not status.rebooted:
            status.lost_tpdo += 1
            status.consecutive_lost += 1
        elif status.fresh:
            status.consecutive_lost = 0
        status.fresh = False
        status.answers = 0

    # ------------------------------------------------------------------ faults
    def problems(self, now: float, heartbeat_timeout: float, max_lost_tpdo: int,
                 enabled: bool, active: Callable[[], bool]) -> Iterator[tuple[str, str]]:
        """The drive's own conditions that stop the rig, as ``(cause, detail)``; lazily, so
        that ``active()`` sees the trips taken for the ones before.

        :param enabled: whether the drives were to be enabled when the check began.
        """
        status = self.status
        if status.rebooted:
            return  # latched; configured again on ~/reset_faults
        if status.last_heartbeat is not None and now - status.last_heartbeat > heartbeat_timeout:
            yield Cause.HEARTBEAT, (f'no heartbeat for {now - status.last_heartbeat:.3f} s '
                                    f'(timeout {heartbeat_timeout:g} s)')
        if status.statusword & cia402.SW_FAULT:
            if self.reset_edges == 0:
                emcy = f'; last {status.emcy[-1][1]}' if status.emcy else ''
                yield Cause.DRIVE_FAULT, (
                    f'statusword 0x{status.statusword:04X} has the fault bit set'
                    + (' after a fault reset' if self.reset_tried else '') + emcy)
        elif self.reset_edges == 0:
            self.reset_tried = False
        if status.consecutive_lost >= max_lost_tpdo:
            why = (f'; {status.short_tpdo} frames were shorter than the {self.tpdo_size} bytes '
                   f'mapped' if status.short_tpdo else '')
            yield Cause.TPDO_LOST, (f'no valid TPDO for {status.consecutive_lost} SYNC '
                                    f'cycles{why}')
        if active() and status.state is not State.OPERATION_ENABLED:
            yield Cause.LEFT_ENABLED, (
                f'now in {status.state.value if status.state else "an undefined state"} '
                f'(statusword 0x{status.statusword:04X})')
        if enabled and not status.remote:
            yield Cause.LEFT_ENABLED, (f'switched to local control (statusword '
                                       f'0x{status.statusword:04X}, bit 9 = 0)')

    def clear_faults(self, now: float, monitoring: bool) -> None:
        """``~/reset_faults`` cleared the trips: forget lost TPDOs and a pending EMCY; a
        heartbeat must arrive within a fresh timeout."""
        status = self.status
        status.consecutive_lost = 0
        status.pending_emcy = None
        if monitoring:
            status.last_heartbeat = max(status.last_heartbeat or now, now)


__all__ = ['Cause', 'Drive402', 'DriveStateError', 'Event', 'FAULT_RESET_CYCLES', 'GOAL_OF',
           'Phase', 'TRANSITIONS']
