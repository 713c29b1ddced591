# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CANopen master for the four winch drives: boot, the SYNC cycle, CiA 402, the supervisor.

The parts, along CANopen's own seams:

* :mod:`.configure` and :mod:`.sdo`: boot and configuration of each drive by SDO (checks, mode
  confirmed on 0x6061, PDOs read first and written where they differ, heartbeats both ways,
  the drive-side fail-safe 0x6007/0x1029), as non-blocking plans with retries;
* :mod:`.frames`: decoding of what the drives send (TPDO, EMCY, heartbeat, SDO answers, bus
  error frames) and its classification (a warning is reported, a fault stops);
* :mod:`ccpr_ros.core.safety.supervisor`: the one safety supervisor every plant runs on;
* this module: the cycle and the drives' CiA 402 state machines, enable, reset and homing.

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
from pathlib import Path
import time
from typing import Callable

import can
import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.safety import checks, supervisor as safety
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.busload import BusLoad, cyclic_bus_load
from ccpr_ros.core.drives.cia402 import Goal, Mode, State
from ccpr_ros.core.drives.configure import configure_drive, DriveConfig
from ccpr_ros.core.drives.frames import (DriveStatus, FrameDecoder, NMT_OPERATIONAL, RPDO_BASES,
                                         SYNC_ID)
from ccpr_ros.core.drives.homing import home_offsets, load_home, save_home
from ccpr_ros.core.drives.profile import DriveProfile, load_profile, TARGET_OF_MODE
from ccpr_ros.core.drives.ramp import SetpointRamp
from ccpr_ros.core.drives.sdo import read, SdoJob, write
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.drives.units import DeviceUnits
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.errors import (CcprError, ConfigError, DriveError, DriveFaultError,
                                      DriveTimeoutError)
from ccpr_ros.core.safety.supervisor import SafetySupervisor

logger = logging.getLogger(__name__)

ENABLE_TIMEOUT = 1.0  # [s] all drives must reach Operation Enabled this soon after ~/enable
FAULT_RESET_CYCLES = 50  # cycles to keep trying a fault reset before giving up
MAX_FRAMES_PER_CYCLE = 1000  # bound on one drain, so a babbling node cannot stall the loop
_BUS_FAILED = object()  # what _receive returns when the bus failed
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET = 0x01, 0x02, 0x80, 0x81
SHUTDOWN_CYCLES = 250  # most cycles a clean shutdown or park may take (0.5 s at 500 Hz)
# [s] low-pass of the tension estimate before the supervisor checks it: its acceleration term
# is a second difference of encoder positions, sampled with SYNC jitter (spikes of 700 N were
# seen at rest over udp_multicast); a real overload lasts longer than this
TENSION_FILTER = 0.02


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


@dataclasses.dataclass(frozen=True)
class Feedback:
    """Winch state from the latest TPDOs, in SI.

    :ivar theta: winch angles [rad] (absolute after homing, else encoder angles from power-on).
    :ivar theta_dot: winch speeds [rad/s]: the drive's velocity actual (0x606C) where mapped,
        else successive positions over the measured time between their SYNCs.
    :ivar torque: drum torque [N m]: measured (torque actual, if mapped) else NaN.
    :ivar homed: whether ``theta`` is absolute.
    :ivar sync: number of the SYNC the newest sample belongs to.
    :ivar theta_ddot: winch accelerations [rad/s^2] from successive speeds (for the tension
        estimate).
    """

    theta: np.ndarray
    theta_dot: np.ndarray
    torque: np.ndarray
    homed: bool
    sync: int
    theta_ddot: np.ndarray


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


def open_bus(settings: CanSettings) -> can.BusABC:
    """Open the configured python-can bus, saying clearly what is wrong if it cannot be used.

    :raises DriveError: if the interface is missing, down or cannot be opened.
    """
    ch, rate = settings.channel, settings.bitrate
    up_hint = f'sudo ip link set {ch} up type can bitrate {rate}'
    kwargs = {}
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
    if settings.interface == 'udp_multicast':
        # emulated drives in other processes: loopback only (hop limit 0 never leaves this
        # host); 'GROUP:PORT' picks a port, so that two rigs on one host do not hear each other
        kwargs['hop_limit'] = 0
        group, sep, port = ch.rpartition(':')
        if sep and port.isdigit() and '.' in group:
            ch, kwargs['port'] = group, int(port)
    try:
        return can.Bus(interface=settings.interface, channel=ch, bitrate=rate, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, NotImplementedError) as exc:
        hint = f'; run {up_hint}' if settings.interface == 'socketcan' else ''
        raise DriveError(f'cannot open CAN interface {settings.interface!r} channel {ch!r}: '
                         f'{exc}{hint}') from exc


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
        self.node_ids = tuple(settings.node_ids)
        # an EDS must hold every object the chosen mode uses; it also gives the PDO counts
        self.dictionary = self.profile.object_dictionary(self.node_ids[0], self.mode) \
            if self.profile.eds else None
        self.rpdo_layout = self.profile.rpdo[self.mode]
        self.tpdo_layouts = self.profile.tpdo[self.mode]
        heartbeats = 1.0 / settings.master_heartbeat_period + \
            len(self.node_ids) / settings.drive_heartbeat_period
        self.bus_load: BusLoad = cyclic_bus_load(rig.control.rate_hz, settings.bitrate,
                                                 len(self.node_ids), self.rpdo_layout.size,
                                                 tuple(t.size for t in self.tpdo_layouts),
                                                 heartbeats)
        if self.bus_load.worst_case > settings.max_bus_load:
            raise ConfigError(f'{self.bus_load.describe()} exceeds can.max_bus_load = '
                              f'{settings.max_bus_load:g}; lower control.rate_hz, raise '
                              f'can.bitrate or shorten the PDOs in {self.profile.path}')
        self.period = rig.control.period
        self.lockstep = lockstep
        self._sim_time = 0.0  # [s] lockstep: the time of the latest SYNC
        if lockstep:
            clock = boot_clock = self._lockstep_time
        self.clock = clock
        self.boot_clock = boot_clock
        # the command watchdog's clock: in lockstep the simulated clock waits for the controller,
        # so a dead one is found on the wall clock (as sim_plant's lockstep_timeout)
        self._watchdog_clock = time.monotonic if lockstep else clock
        self.after_sync = after_sync
        self.truth = truth
        self.units = DeviceUnits.from_settings(settings, rig)
        self.actuator = ActuatorModel.from_rig(rig)
        self.supervisor = SafetySupervisor(
            rig, settings.lockstep_timeout if lockstep else settings.command_timeout)
        self.supervisor.set_enabled(False, 0.0)  # the drives start disabled
        self.ramp = SetpointRamp(rig)
        n = len(self.node_ids)
        self.drives = [DriveStatus(nid, rig.joints[i]) for i, nid in enumerate(self.node_ids)]
        self._index = {nid: i for i, nid in enumerate(self.node_ids)}
        rpdo_ids = [RPDO_BASES[0] + nid for nid in self.node_ids]
        own = {*rpdo_ids, SYNC_ID, 0x700 + settings.master_node_id, 0x000,
               *(0x600 + nid for nid in self.node_ids)}
        self.decoder = FrameDecoder(self.drives, self.tpdo_layouts, self.mode, own,
                                    self._on_fault, self._on_warning, self._on_sdo)
        self._rpdo_codec = self.rpdo_layout.struct
        self._target_slot = self.rpdo_layout.names.index(TARGET_OF_MODE[self.mode])
        self._rpdo_values = [0] * len(self.rpdo_layout.objects)
        self._rpdo_msgs = [can.Message(arbitration_id=cob, data=bytes(self.rpdo_layout.size),
                                       is_extended_id=False) for cob in rpdo_ids]
        self._sync_msg = can.Message(arbitration_id=SYNC_ID, data=b'', is_extended_id=False)
        self._heartbeat_msg = can.Message(arbitration_id=0x700 + settings.master_node_id,
                                          data=b'\x05', is_extended_id=False)  # operational
        self._bus = bus
        self._owns_bus = bus is None
        self.booted = False
        self.booting = False
        self.boot_error: str | None = None
        self.configs: dict[int, DriveConfig] = {}
        self._jobs: dict[int, tuple[str, SdoJob]] = {}
        self._sdo_retries = 0
        self.goal = Goal.DISABLED
        self._enable_started: float | None = None
        self._confirming = False  # ~/enable: reading 0x6061 of every drive first
        self._active = False  # all drives in Operation Enabled: commands go through
        self._reset_cycles = 0  # cycles left in which drives in Fault get the reset edge
        self._reset_tried = False
        self._reset_after_config: tuple[str | None] | None = None
        self._disable_when_held = False
        self._command: np.ndarray | None = None  # cst: voltages [V]
        self._setpoint: tuple[np.ndarray, np.ndarray] | None = None  # csp/csv: theta, theta_dot
        self._command_time: float | None = None
        self._enable_time: float | None = None
        self._following = False  # the supervisor let commands through in the last cycle
        self._cycles = 0
        self._frames_in = 0
        self._frames_out = 0
        self._last_master_heartbeat = -np.inf
        self._count_scale = self.units.position_from_dev(np.ones(n)).tolist()
        self._velocity_scale = self.units.velocity_from_dev(np.ones(n)).tolist()
        self._torque_scale = self.units.torque_from_dev(np.ones(n)).tolist()
        self._sync_times = np.full(64, np.nan)  # clock time of SYNC k at k % 64
        self._raw = [0.0] * n
        self._rate = [0.0] * n
        self._accel = [0.0] * n
        self._prev_sync = [-1] * n
        self._theta_raw = np.zeros(n)
        self._theta_dot = np.zeros(n)
        self._fk_guess = settings.home_position.copy()
        self._fk_cache: tuple[Feedback, tuple[np.ndarray, float]] | None = None
        self.carrier_velocity = np.zeros(3)
        self._tensions: np.ndarray | None = None  # filtered tension estimate [N]
        self._tension_gain = 1.0 - np.exp(-self.period / TENSION_FILTER)
        self.home_message = ''
        self.offsets: np.ndarray | None = None
        try:
            self.offsets = load_home(settings.home_file, self.node_ids)
        except ConfigError as exc:
            self.home_message = str(exc)
        self._feedback: Feedback | None = None
        self._monitoring = False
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

        NMT reset; wait for the boot-up of every drive sent after that reset
        (``can.boot_timeout``); configure all drives in parallel (:mod:`.configure`); NMT start;
        wait until every drive reports Operational.

        :raises DriveTimeoutError: naming every drive that sent no boot-up.
        :raises DriveError: naming the drive and object that failed a check or an SDO.
        """
        self.booted = False
        self.booting = True
        try:
            self._boot()
        except CcprError as exc:
            self.boot_error = str(exc)
            raise
        finally:
            self.booting = False
            self._jobs.clear()
        self.boot_error = None
        self.booted = True
        logger.info('CAN boot complete: %s', self.bus_load.describe())

    def _boot(self) -> None:
        settings = self.settings
        where = f'{settings.interface}:{settings.channel}'
        for i, drive in enumerate(self.drives):
            self.drives[i] = DriveStatus(drive.node_id, drive.joint)
        self.decoder.drives = self.drives
        # nothing from before this boot is the winches' state (configure after a cleanup)
        self._feedback = self._fk_cache = self._tensions = None
        self._prev_sync = [-1] * len(self.drives)
        self._monitoring = False
        # A boot-up already waiting is stale (a drive that powered on before this reset):
        # only those sent after our reset count.
        self._drain_discard()
        self.decoder.bootups.clear()
        self._send(0x000, bytes([NMT_RESET, 0]))
        self._boot_wait(self._all_booted, self.boot_clock() + settings.boot_timeout)
        missing = [d for d in self.drives if d.nmt_state is None]
        if missing:
            names = ', '.join(f'node {d.node_id} ({d.joint})' for d in missing)
            raise DriveTimeoutError(
                f'no boot-up from drive {names} within {self._boot_limit("can.boot_timeout")} '
                f'after NMT reset on {where}; check power, wiring, termination and the node id '
                f'(can.node_ids = {list(self.node_ids)}). No drive was enabled.')
        for i in range(len(self.drives)):
            self._start_configuration(i)
        seen = len(self.decoder.bootups)

        def configured() -> bool:
            # A second boot-up (its power-on one was still on its way as the reset went out, or
            # it power-cycled): configure that drive again, from its last reset on.
            nonlocal seen
            for i in sorted({i for i, _ in self.decoder.bootups[seen:]}):
                logger.info('%s sent another boot-up during the boot: configuring it again',
                            self.drives[i].who)
                self._start_configuration(i)
            seen = len(self.decoder.bootups)
            return not self._jobs

        self._finish_jobs(configured)
        failed = [self.configs.pop(nid) for nid in list(self.configs)
                  if isinstance(self.configs[nid], DriveError)]
        if failed:
            raise failed[0]
        for drive in self.drives:
            drive.rebooted = False  # configured after its last boot-up (above)
        self._send(0x000, bytes([NMT_START, 0]))
        if self.lockstep:
            # Their answers to the first SYNC confirm it (a drive sends PDOs in NMT Operational
            # only); their heartbeat needs simulated time, which passes in SYNC cycles only.
            for drive in self.drives:
                drive.nmt_state = NMT_OPERATIONAL
            return
        deadline = self.boot_clock() + max(settings.boot_timeout,
                                           3 * settings.drive_heartbeat_period)
        while self.boot_clock() < deadline and any(
                d.nmt_state != NMT_OPERATIONAL for d in self.drives):
            self._boot_step()
        late = [d.who for d in self.drives if d.nmt_state != NMT_OPERATIONAL]
        if late:
            raise DriveTimeoutError(f'{", ".join(late)} did not report NMT Operational after '
                                    f'the NMT start on {where}')

    def _lockstep_time(self) -> float:
        return self._sim_time

    def _boot_limit(self, key: str) -> str:
        """The bound of a boot wait, for messages."""
        if self.lockstep:
            return (f'can.lockstep_timeout = {self.settings.lockstep_timeout:g} s of wall time '
                    f'without a frame (lockstep: simulated time stands still in boot)')
        return f'{key} = {getattr(self.settings, key[4:]):g} s'

    def _boot_wait(self, done: Callable[[], bool], deadline: float) -> bool:
        """Step boot until ``done()``; False once ``deadline`` [s of boot_clock] has passed, in
        lockstep once no frame came for ``can.lockstep_timeout`` of wall time."""
        frames, last = self._frames_in, time.monotonic()
        while not done():
            if self.lockstep:
                if self._frames_in != frames:
                    frames, last = self._frames_in, time.monotonic()
                elif time.monotonic() - last > self.settings.lockstep_timeout:
                    return False
            elif self.boot_clock() >= deadline:
                return False
            self._boot_step()
        return True

    def _finish_jobs(self, done: Callable[[], bool] | None = None) -> None:
        """Step boot until every SDO job has ended (each has its timeouts; in lockstep, where
        they count simulated time that stands still in boot, the wall bound of
        :meth:`_boot_wait`)."""
        if not self._boot_wait(done or (lambda: not self._jobs), float('inf')):
            names = ', '.join(job.who for _, job in self._jobs.values())
            self._jobs.clear()
            raise DriveTimeoutError(f'{names} sent no SDO answer within '
                                    f'{self._boot_limit("can.sdo_timeout")}')

    def _all_booted(self) -> bool:
        seen = {i for i, _ in self.decoder.bootups}
        return len(seen) == len(self.drives)

    def _boot_step(self) -> None:
        """One step of boot: serve an in-process emulator, read the bus, advance SDO jobs."""
        if self.after_sync is not None:
            self.after_sync()
        self._drain(self.boot_clock(), wait=0.0 if self.after_sync is not None else 0.001)
        self._poll_jobs(self.boot_clock())

    def _drain_discard(self) -> None:
        for _ in range(MAX_FRAMES_PER_CYCLE):
            if self.bus.recv(0.0) is None:
                return

    def _start_configuration(self, i: int) -> None:
        drive = self.drives[i]
        plan = configure_drive(drive.who, drive.node_id, self.profile, self.settings,
                               self.dictionary)
        self._jobs[i] = ('configure', SdoJob(drive.node_id, drive.who, plan, self._send,
                                             self.settings.sdo_timeout,
                                             self.settings.sdo_retries))

    def _poll_jobs(self, now: float) -> None:
        for i, (purpose, job) in list(self._jobs.items()):
            if not job.poll(now):
                continue
            del self._jobs[i]
            self._sdo_retries += job.retried
            drive = self.drives[i]
            if purpose == 'configure':
                self._configured(i, job)
            elif purpose == 'mode':
                if job.error is not None or job.result != int(self.mode):
                    why = job.error if job.error is not None else (
                        f'{drive.who} shows mode {job.result} on 0x6061, not {int(self.mode)} '
                        f'({self.mode.name}): it would ignore its targets')
                    self._confirming = False
                    self._trip(drive, Cause.ENABLE, str(why))
                elif self._confirming and not any(p == 'mode' for p, _ in self._jobs.values()):
                    self._confirming = False
                    self.goal = Goal.ENABLED
                    self._enable_started = now

    def _configured(self, i: int, job: SdoJob) -> None:
        drive = self.drives[i]
        if job.error is not None:
            self.configs[drive.node_id] = job.error
            if not self.booting:
                self._trip(drive, Cause.REBOOT, f'configuring it again failed: {job.error}')
            return
        config: DriveConfig = job.result
        self.configs[drive.node_id] = config
        for note in config.notes:
            logger.warning(note)
        if config.failsafe_missing and not self.settings.external_watchdog:
            logger.warning('%s lacks %s: it will not be enabled (can.failsafe.external_watchdog '
                           'is false)', drive.who, ' and '.join(config.failsafe_missing))
        if not self.booting:  # configured again after a reboot: start it, then reset
            self._send(0x000, bytes([NMT_START, drive.node_id]))
            drive.nmt_state = NMT_OPERATIONAL
            drive.rebooted = False
            logger.info('%s configured again (%d SDO writes)', drive.who, config.writes)
            if not any(d.rebooted for d in self.drives) and self._reset_after_config:
                blocked = self._reset_after_config[0]
                self._reset_after_config = None
                ok, message = self._reset(blocked)
                (logger.info if ok else logger.error)('~/reset_faults after re-configuration: '
                                                      '%s', message)

    # ------------------------------------------------------------------ commands
    def set_voltage_command(self, u: np.ndarray, now: float | None = None) -> None:
        """Latest valid PD voltages [V] (4,) from ``motor_commands`` (cst)."""
        self._command = np.asarray(u, dtype=float).reshape(len(self.node_ids))
        if self.mode is Mode.CST:  # in csp and csv the watchdog guards winch_setpoint
            self._command_time = self.clock() if now is None else now
            self.supervisor.command_applied(self._command_time)

    def set_setpoint(self, theta: np.ndarray, theta_dot: np.ndarray,
                     now: float | None = None) -> None:
        """Latest valid winch set-point [rad], [rad/s] (4,) from ``winch_setpoint`` (csp,
        csv)."""
        self._setpoint = (np.asarray(theta, dtype=float).reshape(len(self.node_ids)),
                          np.asarray(theta_dot, dtype=float).reshape(len(self.node_ids)))
        if self.mode is not Mode.CST:
            self._command_time = self.clock() if now is None else now
            self.supervisor.command_applied(self._command_time)

    def command_age(self, now: float | None = None) -> float:
        """Seconds since the last command of the mode's stream (inf if none came yet)."""
        if self._command_time is None:
            return float('inf')
        return (self.clock() if now is None else now) - self._command_time

    @property
    def uses_setpoint(self) -> bool:
        """Whether the mode takes ``winch_setpoint`` (csp, csv) instead of voltages (cst)."""
        return self.mode is not Mode.CST

    @property
    def faults(self) -> list[safety.Trip]:
        """The latched trips (the supervisor's one list: drive faults and carrier checks)."""
        return self.supervisor.trips

    def faults_of(self, drive: DriveStatus) -> list[safety.Trip]:
        """The latched trips a drive caused."""
        return [t for t in self.supervisor.trips if t.source == drive.who]

    def request_enable(self, enable: bool) -> tuple[bool, str]:
        """``~/enable``: start enabling (mode confirmed on 0x6061, switch on, enable operation)
        or disabling (quick stop, disable voltage, brakes). Returns at once; :meth:`cycle`
        walks the drives through the transitions."""
        sup = self.supervisor
        now = self.clock()
        if not enable:
            sup.set_enabled(False, now)
            self._confirming = False
            self.goal = Goal.QUICK_STOP if sup.state is safety.State.FAULTED else Goal.DISABLED
            self._active = False
            self._enable_started = None
            return True, 'disabling: quick stop, then disable voltage (brakes hold)'
        if not self.booted:
            return False, f'cannot enable: the drives did not boot: {self.boot_error}'
        if sup.trips:
            return False, 'cannot enable: faults latched (call ~/reset_faults): ' + \
                sup.fault_text()
        if self.offsets is None:
            where = [round(float(v), 4) for v in self.settings.home_position]
            extra = f' ({self.home_message})' if self.home_message else ''
            return False, (f'cannot enable: winches not homed{extra}; place the carrier at '
                           f'{where} m (can.homing.position) and call ~/set_home')
        stale = [d.node_id for d in self.drives if d.sync_of_sample < 0]
        if stale:
            return False, f'cannot enable: no TPDO yet from drive(s) {stale}'
        if not self.settings.external_watchdog:
            missing = [f'{d.who} lacks {" and ".join(self.configs[d.node_id].failsafe_missing)}'
                       for d in self.drives if isinstance(self.configs.get(d.node_id),
                                                          DriveConfig)
                       and self.configs[d.node_id].failsafe_missing]
            if missing:
                return False, (f'cannot enable: {"; ".join(missing)}: with this computer or the '
                               f'bus gone it would keep its last target with nobody watching. '
                               f'Set can.failsafe.external_watchdog: true only if another '
                               f'watchdog stops the drives')
        local = [d for d in self.drives if not d.remote]
        if local:
            return False, 'cannot enable: ' + '; '.join(
                f'{d.who} is in local control (statusword 0x{d.statusword:04X}, bit 9 = 0): '
                f'switch it to remote (fieldbus) control' for d in local)
        if self._jobs:
            return False, 'cannot enable: a drive is being configured, try again in a moment'
        if self.goal is Goal.ENABLED or self._confirming:
            return True, 'already enabled' if self._active else 'already enabling'
        spec = self.profile.objects['modes_display']
        for i, drive in enumerate(self.drives):
            plan = _single_read('modes display', spec.index, spec.subindex, spec.code)
            self._jobs[i] = ('mode', SdoJob(drive.node_id, drive.who, plan, self._send,
                                            self.settings.sdo_timeout,
                                            self.settings.sdo_retries))
        self._confirming = True
        self._active = False
        return True, 'enabling: mode confirmed on 0x6061, then the drives switch on'

    def reset_faults(self, blocked: str | None = None) -> tuple[bool, str]:
        """``~/reset_faults``: clear the latched trips, fault-reset drives in Fault, configure
        a drive that rebooted again. With nothing latched, nothing changes.

        :param blocked: why the adapter knows a cause persists (a foreign publisher).
        """
        sup = self.supervisor
        if not sup.trips:
            return True, 'no faults latched'
        if blocked:
            return False, f'not reset: {blocked}'
        rebooted = [i for i, d in enumerate(self.drives) if d.rebooted]
        if rebooted:
            for i in rebooted:
                if i not in self._jobs:
                    self._start_configuration(i)
            self._reset_after_config = (blocked,)
            names = ', '.join(self.drives[i].who for i in rebooted)
            return True, (f'configuring {names} again (SDO, PDOs, heartbeats); the faults clear '
                          f'when that is done: {sup.fault_text()}')
        return self._reset(blocked)

    def _reset(self, blocked: str | None) -> tuple[bool, str]:
        sup = self.supervisor
        now = self.clock()
        uncontrolled = any(not t.controlled for t in sup.trips)
        if uncontrolled:
            sup.set_enabled(False, now)
        ok, message = sup.reset(now, blocked)
        if not ok:
            return ok, message
        for drive in self.drives:
            drive.consecutive_lost = 0
            drive.pending_emcy = None
            if self._monitoring:  # a heartbeat must arrive within a fresh timeout
                drive.last_heartbeat = max(drive.last_heartbeat or now, now)
        if uncontrolled:
            self.goal = Goal.DISABLED
            self._active = False
            self._enable_started = None
            self._reset_cycles = FAULT_RESET_CYCLES
            self._reset_tried = True
            return True, message + '; drives disabled: call ~/enable'
        self._following = False  # csp/csv: the set-points ramp in again from the stop
        return True, message

    def set_home(self) -> tuple[bool, str]:
        """``~/set_home``: record winch offsets with the carrier at ``can.homing.position``.

        Refused while enabled, and when a saved home puts the carrier farther than
        ``can.homing.tolerance`` from the homing position (a wrong place, or a slipped rope):
        the message says where the carrier seems to be and how to home anyway.
        """
        settings = self.settings
        if self.goal is Goal.ENABLED or self._active:
            return False, 'cannot set home while enabled: disable first'
        stale = [d.node_id for d in self.drives if d.sync_of_sample < 0]
        if stale:
            return False, f'cannot set home: no position yet from drive(s) {stale}'
        fk = self.carrier_position()
        if fk is not None and settings.home_file.is_file():
            gap = float(np.linalg.norm(fk[0] - settings.home_position))
            if gap > settings.home_tolerance:
                return False, (
                    f'cannot set home: the saved home puts the carrier at '
                    f'{np.round(fk[0], 3).tolist()} m, {gap:.3f} m from can.homing.position '
                    f'{settings.home_position.tolist()} m (more than can.homing.tolerance = '
                    f'{settings.home_tolerance:g} m). Move the carrier to the homing position, '
                    f'or, if the carrier is there and the saved home is wrong, delete '
                    f'{settings.home_file} and call ~/set_home again')
        try:
            offsets = home_offsets(self._theta_raw, settings.home_position, self.rig)
            save_home(settings.home_file, offsets, settings.home_position, self.node_ids)
        except (CcprError, OSError) as exc:
            return False, f'cannot set home: {exc}'
        self.offsets = offsets
        self.home_message = ''
        self._fk_guess = settings.home_position.copy()
        self._feedback = None  # republish at once in absolute angles
        self._update_feedback()
        return True, (f'home set at {settings.home_position.tolist()} m; offsets '
                      f'{np.round(offsets, 4).tolist()} rad saved to {settings.home_file}')

    def stop_and_disable(self) -> None:
        """Bring a moving carrier to rest with the supervisor's stop, then disable (lifecycle
        deactivate). Cycles must go on; :attr:`enabled` turns false when it is done."""
        sup = self.supervisor
        if not self._active or sup.state is not safety.State.FOLLOWING:
            self.request_enable(False)
            return
        self._disable_when_held = True
        sup.trip(Cause.STOP, 'controlled stop before disabling', self.clock(), source='driver')

    # ------------------------------------------------------------------ the cycle
    def cycle(self, now: float | None = None) -> Feedback | None:
        """One control period: read, check, advance, send RPDOs and SYNC. Never blocks.

        In lockstep the cycle is one period of simulated time later than the last, and waits
        for the drives' answers to its SYNC (at most ``can.lockstep_timeout`` of wall time;
        a drive that does not answer is lost: quick stop).

        :returns: the latest feedback (``None`` until every drive has sent a TPDO).
        """
        self._cycles += 1
        if not self.booted:
            return None
        if self.lockstep:
            self._sim_time += self.period  # the time of this cycle's SYNC
        now = self.clock() if now is None else now
        if not self._monitoring:
            self._monitoring = True
            for drive in self.drives:
                drive.last_heartbeat = now
        if self.after_sync is not None:
            # an in-process emulator runs only when called: let it send what fell due since
            # the last cycle (heartbeats), as real drives would have while this process slept
            self.after_sync()
        self._drain(now)
        self._poll_jobs(now)
        self._check_drives(now)
        self._supervise(now)
        self._send_cycle(now)
        if self.after_sync is not None or self.lockstep:
            if self.after_sync is not None:
                self.after_sync()
            else:
                self._await_answers(now)
            self._drain(now)
            self._check_drives(now)
        return self._feedback

    def _await_answers(self, now: float) -> None:
        """Lockstep: receive until every drive that answered the last SYNC has sent all its
        TPDOs answering this one (the drives' process sends what fell due at a SYNC before
        them, so it has all come too), for at most ``can.lockstep_timeout`` of wall time."""
        want = len(self.tpdo_layouts)
        waiting = [d for d in self.drives if d.nmt_state == NMT_OPERATIONAL and not d.rebooted
                   and d.consecutive_lost == 0]
        deadline = time.monotonic() + self.settings.lockstep_timeout
        while True:
            waiting = [d for d in waiting if d.answers < want]
            left = deadline - time.monotonic()
            if not waiting or left <= 0.0:
                break
            if self._receive(left, now) is _BUS_FAILED:
                return
        for drive in waiting:
            self._trip(drive, Cause.TPDO_LOST, f'no TPDO answering SYNC {self.decoder.sync_no} '
                       f'within can.lockstep_timeout = {self.settings.lockstep_timeout:g} s of '
                       f'wall time (lockstep: the drives\' process died or stalled)')

    def keep_alive(self) -> None:
        """Lockstep, while the clock waits for the controller: the driver's heartbeat, without a
        SYNC, so that the emulated drives know the driver lives (they count time in SYNCs)."""
        if self.booted and self._monitoring:
            self._send(self._heartbeat_msg.arbitration_id, bytes(self._heartbeat_msg.data))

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
            self._frames_in += 1
            self.decoder.handle(msg, now)
        return msg

    def _drain(self, now: float, wait: float = 0.0) -> None:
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
        entry = self._jobs.get(i)
        if entry is not None:
            entry[1].on_response(data)

    def _on_fault(self, drive: DriveStatus | None, cause: str, detail: str) -> None:
        if self.booting:
            return  # boot reports what fails itself
        if cause == Cause.REBOOT and not self.settings.absolute_encoders \
                and self.offsets is not None:
            self.offsets = None
            self._feedback = None
            self.home_message = (f'{drive.who} power-cycled and its incremental encoder lost '
                                 f'the position: home again')
            try:
                self.settings.home_file.unlink()
            except OSError:
                pass
            detail += '; its position was lost (incremental encoder): home again'
        if drive is not None and cause == Cause.REBOOT:
            drive.sync_of_sample = -1
        self._trip(drive, cause, detail)

    def _on_warning(self, drive: DriveStatus, key: str, text: str) -> None:
        if drive.warnings.get(key) != text:
            logger.warning('%s: %s', drive.who, text)
        drive.warnings[key] = text

    def _trip(self, drive: DriveStatus | None, cause: str, detail: str,
              controlled: bool = False) -> None:
        """Latch a trip; without a usable state, quick-stop every drive."""
        source = drive.who if drive is not None else 'CAN bus'
        if self.supervisor.trip(cause, detail, self.clock(), controlled=controlled,
                                source=source):
            logger.error('%s: %s: %s', 'controlled stop' if controlled else
                         'quick stop of all drives', source, detail)
        if not controlled:
            self._quick_stop()

    def _quick_stop(self) -> None:
        self.goal = Goal.QUICK_STOP
        self._active = False
        self._confirming = False
        self._enable_started = None

    def _update_feedback(self) -> None:
        """Feedback from the newest TPDO of each drive (plain floats: this runs every cycle)."""
        drives = self.drives
        if any(d.sync_of_sample < 0 for d in drives):
            return
        raw, rate, prev, accel = self._raw, self._rate, self._prev_sync, self._accel
        times = self._sync_times
        velocity = self.decoder.has_velocity
        changed = self._feedback is None
        for i, drive in enumerate(drives):
            sync = drive.sync_of_sample
            if sync == prev[i]:
                continue  # nothing newer from this drive
            theta = drive.counts * self._count_scale[i]
            if prev[i] >= 0:
                # the measured time between the two SYNCs the samples answer (not the nominal
                # period: SYNC jitter would go straight into theta_dot)
                dt = times[sync % 64] - times[prev[i] % 64]
                if not dt > 0.0 or sync - prev[i] >= 64:
                    dt = (sync - prev[i]) * self.period
                speed = drive.velocity_dev * self._velocity_scale[i] if velocity \
                    else (theta - raw[i]) / dt
                accel[i] = (speed - rate[i]) / dt
                rate[i] = speed
            elif velocity:
                rate[i] = drive.velocity_dev * self._velocity_scale[i]
            raw[i], prev[i] = theta, sync
            changed = True
        if not changed:
            return
        self._theta_raw = np.array(raw)
        self._theta_dot = np.array(rate)
        if self.decoder.has_torque:
            torque = np.array([d.torque_dev * k for d, k in zip(drives, self._torque_scale)])
        else:
            torque = np.full(len(drives), np.nan)
        homed = self.offsets is not None
        theta = self._theta_raw + self.offsets if homed else self._theta_raw.copy()
        self._feedback = Feedback(theta=theta, theta_dot=self._theta_dot.copy(), torque=torque,
                                  homed=homed, sync=max(prev), theta_ddot=np.array(accel))
        if homed:
            self.supervisor.state_published(self._watchdog_clock())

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
            # carrier velocity: the least-squares solution of theta_dot = J v (eq. 1)
            jac = kinematics.jacobian(fk.position, self.rig)
            self.carrier_velocity = np.linalg.lstsq(jac, fb.theta_dot, rcond=None)[0]
        result = (fk.position, float(fk.residual))
        self._fk_cache = (fb, result)
        return result

    def _check_drives(self, now: float) -> None:
        """The drives' own conditions; each trips all drives (quick stop)."""
        settings = self.settings
        timeout = settings.drive_heartbeat_timeout
        enabled = self.goal is Goal.ENABLED
        for drive in self.drives:
            if drive.rebooted:
                continue  # latched; configured again on ~/reset_faults
            if drive.last_heartbeat is not None and now - drive.last_heartbeat > timeout:
                self._trip(drive, Cause.HEARTBEAT, f'no heartbeat for '
                           f'{now - drive.last_heartbeat:.3f} s (timeout {timeout:g} s)')
            if drive.statusword & cia402.SW_FAULT:
                if self._reset_cycles == 0:
                    emcy = f'; last {drive.emcy[-1][1]}' if drive.emcy else ''
                    self._trip(drive, Cause.DRIVE_FAULT,
                               f'statusword 0x{drive.statusword:04X} has the fault bit set'
                               + (' after a fault reset' if self._reset_tried else '') + emcy)
            elif self._reset_cycles == 0:
                self._reset_tried = False
            if drive.consecutive_lost >= settings.max_lost_tpdo:
                why = (f'; {drive.short_tpdo} frames were shorter than the '
                       f'{self.tpdo_layouts[0].size} bytes mapped' if drive.short_tpdo else '')
                self._trip(drive, Cause.TPDO_LOST, f'no valid TPDO for '
                           f'{drive.consecutive_lost} SYNC cycles{why}')
            if self._active and drive.state is not State.OPERATION_ENABLED:
                self._trip(drive, Cause.LEFT_ENABLED, f'now in '
                           f'{drive.state.value if drive.state else "an undefined state"} '
                           f'(statusword 0x{drive.statusword:04X})')
            if enabled and not drive.remote:
                self._trip(drive, Cause.LEFT_ENABLED, f'switched to local control '
                           f'(statusword 0x{drive.statusword:04X}, bit 9 = 0)')
        if enabled and not self._active:
            started = self._enable_started if self._enable_started is not None else now
            if now - started > ENABLE_TIMEOUT:
                stuck = [f'{d.node_id}: {d.state.value if d.state else "unknown"}'
                         for d in self.drives if d.state is not State.OPERATION_ENABLED]
                self._trip(None, Cause.ENABLE, f'not all drives reached Operation Enabled '
                           f'within {ENABLE_TIMEOUT:g} s ({", ".join(stuck)})')

    def _supervise(self, now: float) -> None:
        """The supervisor's checks of the carrier (once per cycle, from the newest sample)."""
        sup = self.supervisor
        fk = self.carrier_position()
        if fk is not None:
            fb = self._feedback
            problem = checks.state_problem(fb.theta, fb.theta_dot, fk[0], self.carrier_velocity,
                                           self.rig)
            if problem is not None:
                self._trip(None, safety.STATE, f'implausible drive feedback: {problem}')
            else:
                tensions = slack = None
                if self.truth is not None:
                    p, v, true_tensions, true_slack = self.truth()
                    sup.check(now, fb.theta, p, v, true_tensions, true_slack)
                elif self.decoder.has_torque:
                    estimate = cable_estimate(fb, self.rig, self.actuator)[2]
                    if self._tensions is None or not self._active:
                        self._tensions = estimate
                    else:
                        self._tensions += self._tension_gain * (estimate - self._tensions)
                    tensions = self._tensions
                    slack = tensions < self.rig.rope.tension_min
                sup.check(now, fb.theta, fk[0], self.carrier_velocity, tensions, slack,
                          wall=self._watchdog_clock() if self._active else None)
        if sup.state is safety.State.FAULTED and self.goal is not Goal.QUICK_STOP \
                and self.goal is not Goal.DISABLED:
            self._quick_stop()
        if self._disable_when_held and sup.state is safety.State.HOLDING:
            self._disable_when_held = False
            self.request_enable(False)
            sup.reset(now)
            logger.info('carrier stopped and held; drives disabled')

    def _targets(self, now: float) -> np.ndarray:
        """Device-unit targets: the supervisor's output while all drives are enabled, else hold
        values (current position, zero speed or torque)."""
        n = len(self.drives)
        if not self._active or self.offsets is None:
            if self.mode is Mode.CSP:
                return self.units.position_to_dev(self._theta_raw)
            return np.zeros(n, dtype=np.int64)
        sup = self.supervisor
        fb = self._feedback
        theta, theta_dot = fb.theta, fb.theta_dot
        fresh = self._command_time is not None and self._enable_time is not None \
            and self._command_time >= self._enable_time
        if self.mode is Mode.CST:
            u = sup.output(now, self._command if fresh else None, theta, theta_dot)
            u, _ = self.actuator.saturate(u, theta_dot)
            return self.units.torque_to_dev(self.actuator.winch_torque(u, theta_dot))
        following = sup.applies_commands
        if following and not self._following:
            self.ramp.start(theta, theta_dot)  # bumpless: from where the winches are
        self._following = following
        if following:
            if fresh and self._setpoint is not None:
                ref, dref = self.ramp.step(*self._setpoint)
            else:
                ref, dref = self.ramp.hold()
        else:
            ref, dref, _ = sup.stop_reference(now)
        offsets = self.offsets
        if self.mode is Mode.CSP:
            return self.units.position_to_dev(ref - offsets)
        error = ref - offsets - self._theta_raw
        return self.units.velocity_to_dev(dref + self.settings.csv_position_gain * error)

    def _send_cycle(self, now: float) -> None:
        """Lost-TPDO bookkeeping, controlwords and targets, RPDOs, SYNC, master heartbeat."""
        sync_no = self.decoder.sync_no
        for drive in self.drives:
            if sync_no > 0 and not drive.fresh and drive.nmt_state == NMT_OPERATIONAL \
                    and not drive.rebooted:
                drive.lost_tpdo += 1
                drive.consecutive_lost += 1
            elif drive.fresh:
                drive.consecutive_lost = 0
            drive.fresh = False
            drive.answers = 0
        if self.goal is Goal.ENABLED and not self._active and all(
                d.state is State.OPERATION_ENABLED for d in self.drives):
            self._activate(now)
        reset = self._reset_cycles > 0
        if reset:
            self._reset_cycles -= 1
        targets = self._targets(now)
        frames = []
        values = self._rpdo_values
        for i, drive in enumerate(self.drives):
            if reset and drive.state is State.FAULT:
                # rising edge on bit 7: 0 on even cycles, fault reset on odd ones
                word = cia402.CW_FAULT_RESET if self._reset_cycles % 2 == 0 else 0
            else:
                word = cia402.next_controlword(drive.state, self.goal)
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
                self.decoder.bus_errors += 1
                self._on_fault(None, Cause.BUS_ERROR, f'send of 0x{msg.arbitration_id:03X} '
                               f'failed: {exc}')
                continue
            self._frames_out += 1
            if k == 0:
                self.last_rpdo_send = time.monotonic()
                self.last_rpdo_command_time = self._command_time if self._active else None
            if msg.arbitration_id == SYNC_ID:
                self.decoder.sync_no += 1
                self._sync_times[self.decoder.sync_no % 64] = self.clock()
                self.last_sync_send = time.monotonic()

    def _activate(self, now: float) -> None:
        """Every drive reached Operation Enabled: commands may go through."""
        if self.uses_setpoint and self._setpoint is not None:
            gap = np.abs(self._setpoint[0] - self._feedback.theta)
            i = int(np.argmax(gap))
            if gap[i] > self.settings.max_setpoint_jump:
                self._trip(self.drives[i], Cause.ENABLE, f'winch_setpoint is {gap[i]:.3f} rad '
                           f'from the winch (more than can.max_setpoint_jump = '
                           f'{self.settings.max_setpoint_jump:g} rad)')
                return
        self._active = True
        self._enable_time = now
        self._following = False
        self.supervisor.set_enabled(True, now)

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            self._frames_out += 1
        except (can.CanError, OSError) as exc:
            self.decoder.bus_errors += 1
            if self.booting:
                raise DriveError(f'cannot send on {self.settings.interface}:'
                                 f'{self.settings.channel}: {exc}') from exc
            self._on_fault(None, Cause.BUS_ERROR, f'send of 0x{can_id:03X} failed: {exc}')

    # ------------------------------------------------------------------ status
    @property
    def enabled(self) -> bool:
        """All drives in Operation Enabled and commands flowing."""
        return self._active

    @property
    def enabling(self) -> bool:
        """An enable was asked for and is under way (mode check, CiA 402 switch-on)."""
        return (self._confirming or self.goal is Goal.ENABLED) and not self._active

    @property
    def configuring(self) -> bool:
        """An SDO job (re-configuration, mode read) is running."""
        return bool(self._jobs)

    @property
    def feedback(self) -> Feedback | None:
        """Latest feedback (see :meth:`cycle`)."""
        return self._feedback

    @property
    def counters(self) -> Counters:
        """Frame counters."""
        d = self.decoder
        return Counters(cycles=self._cycles, syncs=d.sync_no, frames_in=self._frames_in,
                        frames_out=self._frames_out, malformed=d.malformed, unknown=d.unknown,
                        bus_errors=d.bus_errors, sdo_retries=self._sdo_retries)

    # ------------------------------------------------------------------ shutdown
    def _run_cycles(self, done: Callable[[], bool], limit: int = SHUTDOWN_CYCLES) -> bool:
        """Cycle (the caller's thread; the loop must be stopped) until ``done()``."""
        real = self.after_sync is None and not self.lockstep
        for _ in range(limit):
            if done():
                return True
            self.cycle()
            if real:
                time.sleep(self.period)
        return done()

    def park(self) -> None:
        """Disable, clear the drives' heartbeat consumer and put them in NMT pre-operational, so
        that the driver may stop cycling without a drive faulting (lifecycle deactivate)."""
        if not self.booted:
            return
        self.request_enable(False)
        self._run_cycles(lambda: all(d.state in (State.SWITCH_ON_DISABLED, State.FAULT, None)
                                     for d in self.drives))
        spec = self.profile.objects['heartbeat_consumer']
        for i, drive in enumerate(self.drives):
            plan = _single_write('heartbeat consumer', spec.index, spec.subindex, spec.code, 0)
            self._jobs[i] = ('park', SdoJob(drive.node_id, drive.who, plan, self._send,
                                            self.settings.sdo_timeout, 0))
        self._run_cycles(lambda: not self._jobs)
        self._jobs.clear()
        self._send(0x000, bytes([NMT_PRE_OPERATIONAL, 0]))
        for drive in self.drives:
            drive.nmt_state = None
        self._monitoring = False

    def unpark(self) -> None:
        """Undo :meth:`park`: heartbeat consumers written again, NMT start (lifecycle
        activate after a deactivate). Blocking, before the loop starts."""
        if not self.booted or all(d.nmt_state is not None for d in self.drives):
            return
        for i in range(len(self.drives)):
            self._start_configuration(i)
        self.booting = True
        try:
            self._finish_jobs()
        finally:
            self.booting = False
        failed = [c for c in self.configs.values() if isinstance(c, DriveError)]
        if failed:
            raise failed[0]
        self._send(0x000, bytes([NMT_START, 0]))
        for drive in self.drives:
            drive.nmt_state = NMT_OPERATIONAL
            drive.last_heartbeat = None

    def shutdown(self) -> None:
        """A clean exit: stop and disable the drives (brakes hold), clear their heartbeat
        consumer, NMT stop, release the bus. The drives are left in Switch On Disabled and NMT
        Stopped, with no EMCY (the loop thread must be stopped first)."""
        try:
            if self.booted and self._bus is not None:
                self.park()
                self._send(0x000, bytes([NMT_STOP, 0]))
        except (can.CanError, OSError, CcprError) as exc:
            logger.warning('could not stop the drives cleanly on shutdown: %s', exc)
        self.booted = False
        if self._owns_bus and self._bus is not None:
            self._bus.shutdown()
        self._bus = None


def _single_read(what: str, index: int, subindex: int, fmt: str):
    return (yield read(what, index, subindex, fmt))


def _single_write(what: str, index: int, subindex: int, fmt: str, value: int):
    return (yield write(what, index, subindex, fmt, value))


def cable_estimate(feedback: Feedback, rig: Rig, actuator: ActuatorModel | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths [m], rates [m/s], tensions [N])`` of the ropes from the winch feedback.

    Lengths and rates are ``R theta`` and ``R theta_dot`` (theta = l / R after homing). The
    tension follows from the drum's equation of motion (eq. 3 with eq. 4, ``M = -T R``): the
    drum torque ``tau`` drives the reflected inertia ``J = G_v / S_v`` and friction
    ``b = (L_v - k_e N) / S_v`` against the rope, ``T = (J theta_dd + b theta_d - tau) / R``
    (during a move the inertia term is several times the tension); NaN where no torque is
    measured (csp, csv).
    """
    r = rig.winch_radius
    act = actuator if actuator is not None else ActuatorModel.from_rig(rig)
    load = (act.G * feedback.theta_ddot + (act.L - act.emf) * feedback.theta_dot) / act.S
    return r * feedback.theta, r * feedback.theta_dot, (load - feedback.torque) / r


def raise_for(master: CanMaster) -> None:
    """Raise :class:`DriveFaultError` listing the latched faults (for scripts)."""
    if master.faults:
        raise DriveFaultError(master.supervisor.fault_text())


__all__ = ['cable_estimate', 'CanMaster', 'Cause', 'Counters', 'DriveStatus', 'Feedback',
           'open_bus', 'raise_for']
