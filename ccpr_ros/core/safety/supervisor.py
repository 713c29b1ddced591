# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The cable-robot safety supervisor: the last stage before the motors, one for every plant.

``sim_plant``, ``sim_can`` and ``can_driver`` pass every command through a
:class:`SafetySupervisor` and feed it, every control tick, the state they have: winch angles and
speeds, the carrier position and velocity (forward kinematics of the winches on hardware; the
plant's own carrier in simulation), rope tensions (the plant's, or the estimate from the drum
torque) and which ropes are slack. It trips on

* the carrier outside the **safety envelope** (:class:`Envelope`: the box shrunk by
  ``safety.envelope_margin``, at least ``safety.min_depth`` below the anchor plane and
  ``safety.anchor_clearance`` from every anchor, outside the ``safety.keep_out`` boxes), or
  a carrier that could not stop inside it: braking along its velocity at
  ``safety.braking_deceleration``, reached and left at ``safety.braking_jerk``
  (:class:`BrakingStop`), the stopping path must stay inside;
* a carrier faster than ``safety.max_speed``; a rope tension above ``rope.tension_max``; a rope
  slack for longer than ``safety.slack_timeout``;
* a non-finite state (the plant or the drives report something impossible);
* no valid command for the command timeout while the plant kept asking (``watchdog``), and any
  trip an adapter reports (a foreign publisher on the command topic, a drive fault).

What a trip does: with the state known, a **controlled stop** that does not rely on anything
upstream: the supervisor brakes the carrier along its current motion at
``safety.braking_deceleration`` (and ``safety.braking_jerk``) to rest (:class:`BrakingStop`), maps
that reference through the inverse kinematics to the winches and closes the PD law of eq. 20
itself, then holds. The PD takes over bumplessly (:meth:`SafetySupervisor.output`): on top of eq.
20 it applies the inertia and back-EMF terms of eq. 3 along the braking reference and the load
voltage ``S M`` that was holding the carrier when it took over (what the last applied voltages
leave after the PD and those terms), bounded to what ropes pulling with ``[0, rope.tension_max]``
need. Without it a PD-only controller's holding voltage (its error times ``kp``) would vanish at
the switch, the carrier would drop into its ropes until the error built up again, and the ropes
would ring (the peak tensions with and without it: doc/safety.md, "What a trip does").
Without a trustworthy state (non-finite) it holds the winches (brakes; the drives quick-stop).
Every trip names its cause, latches, and clears only by :meth:`SafetySupervisor.reset`; commands
then blend in from the supervisor's hold over ``safety.enable_ramp`` (as after
:meth:`set_enabled`).

Times: ``t`` is the plant's (control) time, in which the stop, the slack timers and the ramp
run; the command watchdog runs on a separate clock given by the adapter (the wall clock for a
lockstep simulation, where plant time stops with the commands).
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.safety.braking import BrakingStop, stopping_point
from ccpr_ros.core.safety.envelope import Envelope


class State(enum.Enum):
    """What the supervisor lets through."""

    WAITING = 'waiting'  # before the first valid command: the plant holds (brake or hold voltage)
    FOLLOWING = 'following'  # commands are applied (blended in while ramping)
    DISABLED = 'disabled'  # ~/enable false, nothing latched: brakes hold, no command applied
    STOPPING = 'stopping'  # tripped: the supervisor brakes the carrier to rest
    HOLDING = 'holding'  # tripped: at rest, the supervisor holds it
    FAULTED = 'faulted'  # tripped without a usable state: brakes / quick stop

    @property
    def tripped(self) -> bool:
        """Whether a latched trip is in force."""
        return self in (State.STOPPING, State.HOLDING, State.FAULTED)


# Causes the supervisor finds itself; adapters add their own (command source, drive faults).
ENVELOPE = 'envelope'
BRAKING = 'braking distance'
SPEED = 'carrier speed'
TENSION = 'rope tension'
SLACK = 'rope slack'
STATE = 'plant state'
WATCHDOG = 'command watchdog'
COMMAND_SOURCE = 'command source'
# Not a fault: a stop the driver asks for itself (deactivate, shutdown), through the same
# controlled stop; logged as what it is, not as a safety trip.
REQUESTED = 'stop requested'


@dataclasses.dataclass(frozen=True)
class Trip:
    """One latched trip: why, in words, and when [s of plant time]."""

    cause: str
    detail: str
    time: float
    controlled: bool  # a controlled stop (True) or brakes / quick stop (False)
    source: str = ''  # which part found it where there are several (a drive), else ''

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        if self.source:
            return f'{self.cause}: {self.source}: {self.detail}'
        return f'{self.cause}: {self.detail}'


class SafetySupervisor:
    """The checks and the stop of the module docstring, for one plant or drive set.

    :param rig: the rig (envelope, limits, gains of the stop controller).
    :param watchdog_timeout: no valid command for this long while states go out trips [s of
        the watchdog clock].
    """

    def __init__(self, rig: Rig, watchdog_timeout: float) -> None:
        self.rig = rig
        s = rig.safety
        self.envelope = Envelope(rig)
        self.braking = s.braking_deceleration
        self.jerk = s.braking_jerk
        self.max_speed = s.max_speed
        self.tension_max = rig.rope.tension_max
        self.slack_timeout = s.slack_timeout
        self.ramp = s.enable_ramp
        self.watchdog_timeout = watchdog_timeout
        self.controller = PdController.from_rig(rig).with_feedforward(False)
        actuator = self.controller.actuator
        # [V] the load voltage S M of ropes pulling with rope.tension_max (M = -T R, eq. 4)
        self._load_min = -actuator.S * rig.winch_radius * rig.rope.tension_max
        self._applied: np.ndarray | None = None  # [V] the last voltages that drove the motors
        self._load: np.ndarray | None = None  # [V] the load voltage the supervisor holds with
        self.state = State.WAITING
        self.enabled = True
        self.trips: list[Trip] = []
        self._stop: BrakingStop | None = None
        self._hold_ref: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._ramp_start: float | None = None
        self._slack_since = [None] * len(rig.cables)
        self._unanswered_since: float | None = None
        self._last_p = np.zeros(3)
        self._last_v = np.zeros(3)
        self._last_theta = kinematics.winch_angles(self._last_p, rig)
        self._offset = np.zeros(len(rig.joints))  # [rad] measured - IK at the stop's start
        self._t = 0.0
        self.checks = 0

    # -- what the adapters tell it ----------------------------------------------------------

    def state_published(self, wall: float) -> None:
        """A state went out at ``wall`` (watchdog clock): a command should answer it."""
        if self._unanswered_since is None:
            self._unanswered_since = wall

    def plant_resumed(self) -> None:
        """The plant itself did not run for a while (its loop woke far too late): the states it
        published before could not be answered in time, so the watchdog starts afresh."""
        self._unanswered_since = None

    def command_applied(self, t: float) -> None:
        """A valid command arrived: it answers the states published so far."""
        self._unanswered_since = None
        if self.state is State.WAITING:
            self.state = State.FOLLOWING

    def check(self, t: float, theta, position, velocity, tensions=None, slack=None,
              wall: float | None = None) -> None:
        """Every check of one control tick; a breach trips (latched).

        :param theta: measured winch angles [rad] (4,): the stop's reference starts from them.
        :param position: carrier position [m] (3 floats; FK on hardware).
        :param velocity: carrier velocity [m/s] (3 floats).
        :param tensions: rope tensions [N] (4 floats) or None (not measured).
        :param slack: which ropes are slack (4 bools) or None.
        :param wall: watchdog clock [s]; None skips the watchdog.
        """
        self.checks += 1
        self._t = t
        x, y, z = position
        vx, vy, vz = velocity
        finite = all(map(math.isfinite, (x, y, z, vx, vy, vz)))
        if not finite:
            self.trip(STATE, f'carrier state not finite: p = ({x}, {y}, {z}), '
                      f'v = ({vx}, {vy}, {vz})', t, controlled=False)
            return
        self._last_p[:] = position
        self._last_v[:] = velocity
        self._last_theta = theta
        if self.state.tripped:
            if self.state is State.STOPPING and self._stop is not None and self._stop.done(t):
                self.state = State.HOLDING
            return
        reason = self.envelope.violation(position)
        if reason is not None:
            self.trip(ENVELOPE, reason, t)
            return
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > self.max_speed:
            self.trip(SPEED, f'{speed:.3f} m/s exceeds safety.max_speed = {self.max_speed:g} '
                      f'm/s', t)
            return
        if speed > 0.0:
            stop = stopping_point(position, velocity, self.braking, self.jerk)
            reason = self.envelope.path_violation(position, stop)
            if reason is not None:
                self.trip(BRAKING, f'braking at {self.braking:g} m/s^2 from {speed:.3f} m/s the '
                          f'carrier would stop at ({stop[0]:.4f}, {stop[1]:.4f}, {stop[2]:.4f}) '
                          f'm: {reason}', t)
                return
        if tensions is not None:
            for i, tension in enumerate(tensions):
                if tension > self.tension_max:
                    self.trip(TENSION, f'{self.rig.cables[i]} at {tension:.1f} N exceeds '
                              f'rope.tension_max = {self.tension_max:g} N', t)
                    return
                if not math.isfinite(tension):
                    self.trip(STATE, f'{self.rig.cables[i]} tension {tension} is not finite',
                              t, controlled=False)
                    return
        if slack is not None:
            for i, is_slack in enumerate(slack):
                if not is_slack:
                    self._slack_since[i] = None
                elif self._slack_since[i] is None:
                    self._slack_since[i] = t
                elif t - self._slack_since[i] > self.slack_timeout:
                    self.trip(SLACK, f'{self.rig.cables[i]} slack for '
                              f'{t - self._slack_since[i]:.3f} s (safety.slack_timeout '
                              f'{self.slack_timeout:g} s)', t)
                    return
        if wall is not None and self.state is State.FOLLOWING \
                and self._unanswered_since is not None \
                and wall - self._unanswered_since > self.watchdog_timeout:
            self.trip(WATCHDOG, f'no valid command for {wall - self._unanswered_since:.3f} s '
                      f'(timeout {self.watchdog_timeout:g} s)', t)

    # -- trips, reset, enable --------------------------------------------------------------

    def trip(self, cause: str, detail: str, t: float | None = None,
             controlled: bool = True, source: str = '') -> bool:
        """Latch a trip and start the stop. Returns whether it is new (not already latched for
        this cause and source)."""
        t = self._t if t is None else t
        for trip in self.trips:
            if trip.cause == cause and trip.source == source:
                if not controlled and self.state is not State.FAULTED:
                    self.state = State.FAULTED  # a later, worse fault overrides the stop
                return False
        self.trips.append(Trip(cause, detail, t, controlled, source))
        if not controlled or self.state is State.FAULTED:
            self.state = State.FAULTED
            self._stop = None
        elif not self.state.tripped:
            # A disabled rig is held by its brakes: its stop starts at rest.
            velocity = self._last_v if self.enabled else np.zeros(3)
            self._stop = BrakingStop(self._last_p, velocity, self.braking, t, self.jerk)
            self._offset = self._anchor_offset()
            self._load = None
            self.state = State.STOPPING if self._stop.duration > 0.0 else State.HOLDING
        return True

    def reset(self, t: float, blocked: str | None = None) -> tuple[bool, str]:
        """Clear the latched trips (``~/reset_faults``).

        :param blocked: a reason the adapter knows the cause persists (a foreign publisher
            still on the graph): then nothing is cleared.
        """
        if not self.trips:
            return True, 'no faults latched'
        if blocked:
            return False, f'not reset: {blocked}'
        if not all(map(math.isfinite, self._last_p)):
            return False, 'not reset: the carrier state is not finite'
        cleared = '; '.join(trip.describe() for trip in self.trips)
        self.trips.clear()
        self._stop = None
        self._slack_since = [None] * len(self._slack_since)
        self._unanswered_since = None
        if self.enabled:
            self._start_ramp(t)
        else:
            self.state = State.DISABLED
        return True, f'cleared: {cleared}'

    def set_enabled(self, enabled: bool, t: float) -> tuple[bool, str]:
        """``~/enable``: disabled = brakes hold; enabling blends commands in from a hold."""
        if not enabled:
            if not self.enabled:
                return True, 'already disabled'
            self.enabled = False
            if self.state.tripped:
                return True, f'disabled: brakes hold (faults stay latched: {self.fault_text()})'
            # As a drive's quick stop before it disables: brake the carrier to rest first (a
            # brake that bites at speed throws it on its ropes), then hold it on the brakes.
            self._stop = BrakingStop(self._last_p, self._last_v, self.braking, t, self.jerk)
            self._offset = self._anchor_offset()
            self._load = None
            self.state = State.DISABLED
            return True, 'disabling: the carrier is braked to rest, then the brakes hold'
        if self.state.tripped:
            return False, ('cannot enable: faults latched (call ~/reset_faults): '
                           + self.fault_text())
        if self.enabled:
            return True, f'already enabled ({self.state.value})'
        self.enabled = True
        self._stop = None
        self._unanswered_since = None
        self._start_ramp(t)
        return True, 'enabled: commands blend in from a hold'

    def _start_ramp(self, t: float) -> None:
        zero = np.zeros(len(self.rig.joints))
        self._hold_ref = (np.array(self._last_theta, dtype=float), zero, zero)
        self._ramp_start = t
        self._load = None
        self.state = State.FOLLOWING

    def _anchor_offset(self) -> np.ndarray:
        """Measured winch angles minus the inverse kinematics of the measured carrier: added to
        the stop's reference so that it starts exactly where the winches are (the elastic ropes'
        stretch and an FK residual would otherwise make the PD jump at the trip)."""
        return np.asarray(self._last_theta, dtype=float) - kinematics.winch_angles(
            self._last_p, self.rig)

    # -- what reaches the motors -------------------------------------------------------------

    @property
    def brakes(self) -> bool:
        """Whether the winches should be held by their brakes (disabled and at rest, or a fault
        without a usable state)."""
        if self.state is State.FAULTED:
            return True
        return not self.enabled and (self._stop is None or self._stop.done(self._t))

    @property
    def applies_commands(self) -> bool:
        """Whether the controller's commands reach the motors (possibly blended in)."""
        return self.state is State.FOLLOWING

    def stop_reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The winch reference (theta, theta_dot, theta_ddot) of the supervisor's stop or hold."""
        if self._stop is not None:
            theta, rate, accel = kinematics.winch_reference(*self._stop.sample(t), self.rig)
            return theta + self._offset, rate, accel
        zero = np.zeros(len(self.rig.joints))
        return np.array(self._last_theta, dtype=float), zero, zero

    def output(self, t: float, command: np.ndarray, theta: np.ndarray,
               theta_dot: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """The voltages to apply this tick [V] (4,).

        :param command: the controller's latest valid command; None = none since the rig was
            enabled (drives: hold where the carrier was, and blend in from the first command).
        :param hold: what the plant holds with before the first command (its equilibrium
            voltage); None = the supervisor's own hold at the current position.
        """
        u = self._output(t, command, theta, theta_dot, hold)
        if not self.brakes and self.state is not State.FAULTED:
            self._applied = np.array(u, dtype=float)  # the caller may reuse its buffer
        return u

    def _output(self, t: float, command, theta, theta_dot, hold) -> np.ndarray:
        state = self.state
        if state is State.FOLLOWING:
            if command is None:
                if self._hold_ref is None:
                    self._hold_ref = kinematics.winch_reference(self._last_p, np.zeros(3),
                                                                np.zeros(3), self.rig)
                self._ramp_start = t
                return self._take_over(self._hold_ref, theta, theta_dot)
            command = np.asarray(command, dtype=float)
            if self._ramp_start is None:
                return command
            alpha = (t - self._ramp_start) / self.ramp if self.ramp > 0.0 else 1.0
            if alpha >= 1.0:
                self._ramp_start = None
                return command
            held = self._take_over(self._hold_ref, theta, theta_dot)
            return alpha * command + (1.0 - alpha) * held
        if state is State.FAULTED or self.brakes:
            return np.zeros(len(theta))
        if state is State.WAITING:
            if hold is not None:
                return np.asarray(hold, dtype=float)
        return self._take_over(self.stop_reference(t), theta, theta_dot)

    def _take_over(self, reference, theta, theta_dot) -> np.ndarray:
        """The supervisor's own control of a stop or hold: eq. 20 on ``reference`` (theta,
        theta_dot, theta_ddot) plus eq. 3's inertia and back-EMF terms along it, plus the load
        voltage that held the carrier when the supervisor took over (module docstring)."""
        act = self.controller.actuator
        pd = self.controller.pd(reference[0], reference[1], theta, theta_dot)
        motion = act.G * reference[2] + act.L * reference[1]
        if self._load is None:
            # First tick of this stop or hold: what drove the motors, less this tick's PD and
            # motion terms, is the rope load they were holding; a rope only pulls, and no more
            # than rope.tension_max (a runaway command must not be carried into the stop).
            self._load = np.zeros(len(theta)) if self._applied is None else np.clip(
                self._applied - pd - motion, self._load_min, 0.0)
        return act.saturate(pd + motion + self._load, theta_dot)[0]

    def fault_text(self) -> str:
        """The latched trips in one line ('' when none)."""
        return '; '.join(trip.describe() for trip in self.trips)
