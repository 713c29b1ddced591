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
would ring: the stop's peak tension was 1.9 x the static one at 0.56 m depth; with it, 1.4 x.
Without a trustworthy state (non-finite) it holds the winches (brakes; the drives quick-stop).
Every trip names its cause, latches, and clears only by :meth:`SafetySupervisor.reset`; commands
then blend in from the supervisor's hold over ``safety.enable_ramp`` (as after
:meth:`set_enabled`).

Times: ``t`` is the plant's (control) time, in which the stop, the slack timers and the ramp
run; the command watchdog runs on a separate clock given by the adapter (the wall clock for a
lockstep simulation, where plant time stops with the commands).
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.control.pd import PdController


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


class Envelope:
    """Where the carrier may be: the box shrunk by ``safety.envelope_margin``, at least
    ``safety.min_depth`` below the anchors' plane and ``safety.anchor_clearance`` from every
    anchor, and outside every ``safety.keep_out`` box.

    The goal workspace (``workspace.*``) lies strictly inside it (checked by the config), so a
    carrier tracking a plan never reaches it. Plain floats: this runs every control tick.

    :param grow: widen the allowed region by this [m] (negative: narrow it, e.g. for the
        planner's view): the walls, the top and the anchor clearance move out by ``grow`` and
        the keep-out boxes shrink by it.
    """

    def __init__(self, rig: Rig, grow: float = 0.0) -> None:
        s = rig.safety
        m = s.envelope_margin - grow
        self.low = (m, m, -float(rig.box[2]) + m)
        self.high = (float(rig.box[0]) - m, float(rig.box[1]) - m, -(s.min_depth - grow))
        self.anchors = tuple(tuple(float(c) for c in a) for a in rig.anchors)
        self.clearance = s.anchor_clearance - grow
        # widening the allowed region shrinks the keep-out boxes (and narrowing grows them)
        self.boxes = tuple((tuple(float(c) + grow for c in lo), tuple(float(c) - grow for c in hi))
                           for lo, hi in s.keep_out)
        self.names = rig.cables

    def violation(self, p) -> str | None:
        """Which limit the point ``p`` (3 floats) breaks, in words, or ``None``."""
        x, y, z = p
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return f'position ({x}, {y}, {z}) is not finite'
        for value, lo, hi, name in ((x, self.low[0], self.high[0], 'x'),
                                    (y, self.low[1], self.high[1], 'y'),
                                    (z, self.low[2], self.high[2], 'z')):
            if value < lo or value > hi:
                return f'{name} = {value:.4f} m is outside the envelope [{lo:.4f}, {hi:.4f}] m'
        for i, (ax, ay, az) in enumerate(self.anchors):
            d = math.sqrt((x - ax) ** 2 + (y - ay) ** 2 + (z - az) ** 2)
            if d < self.clearance:
                return (f'{d:.4f} m from the anchor of {self.names[i]} (safety.anchor_clearance '
                        f'{self.clearance:.4f} m)')
        for k, (lo, hi) in enumerate(self.boxes):
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
                return f'inside keep-out box {k} {list(lo) + list(hi)}'
        return None

    def path_violation(self, p, q) -> str | None:
        """Which limit the straight path from ``p`` to ``q`` breaks, or ``None``.

        The box is convex, so its end points decide; a keep-out box is hit if the segment
        crosses it (slab test); an anchor's clearance ball if the segment's nearest point is
        inside it.
        """
        reason = self.violation(q)
        if reason is not None:
            return reason
        d = (q[0] - p[0], q[1] - p[1], q[2] - p[2])
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        if dd == 0.0:
            return None
        for i, a in enumerate(self.anchors):
            s = ((a[0] - p[0]) * d[0] + (a[1] - p[1]) * d[1] + (a[2] - p[2]) * d[2]) / dd
            s = min(max(s, 0.0), 1.0)
            c = [p[j] + s * d[j] - a[j] for j in range(3)]
            if math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) < self.clearance:
                return (f'it would pass within safety.anchor_clearance of the anchor of '
                        f'{self.names[i]}')
        for k, (lo, hi) in enumerate(self.boxes):
            enter, leave = 0.0, 1.0
            for j in range(3):
                if d[j] == 0.0:
                    if not lo[j] <= p[j] <= hi[j]:
                        break
                    continue
                a, b = (lo[j] - p[j]) / d[j], (hi[j] - p[j]) / d[j]
                enter, leave = max(enter, min(a, b)), min(leave, max(a, b))
                if enter > leave:
                    break
            else:
                return f'it would cross keep-out box {k} {list(lo) + list(hi)}'
        return None


class BrakingStop:
    """Decelerate along the current velocity to rest within ``a`` and ``jerk``, then hold.

    A straight line with a trapezoidal deceleration profile: it ramps up to ``a`` in
    ``tj = a / jerk``, stays there, and ramps down to zero as the speed reaches zero (a peak
    below ``a`` if the speed is too low for the full ramps), so the ropes are not struck as a
    step in deceleration would strike them. The profile is symmetric, so the carrier stops after
    ``s0 T / 2 = s0^2 / (2 a) + s0 tj / 2`` (:func:`stopping_distance`).
    """

    def __init__(self, position, velocity, deceleration: float, t0: float,
                 jerk: float = math.inf) -> None:
        self.p0 = np.array(position, dtype=float)
        v0 = np.array(velocity, dtype=float)
        speed = float(np.linalg.norm(v0))
        self.t0 = t0
        self.direction = v0 / speed if speed > 0.0 else np.zeros(3)
        self.speed = speed
        a, tj = deceleration, deceleration / jerk
        if speed < a * tj:  # too slow for the full ramps: a triangle of lower peak
            a = math.sqrt(speed * jerk)
            tj = a / jerk
        self.a, self.tj = a, tj
        self.tc = speed / a - tj if a > 0.0 else 0.0  # time at the full deceleration
        self.duration = 2.0 * tj + self.tc if speed > 0.0 else 0.0
        self.distance = stopping_distance(speed, deceleration, jerk)
        self.stop_point = self.p0 + self.direction * self.distance

    def _along(self, tau: float) -> tuple[float, float, float]:
        """Distance, speed and acceleration along the direction after ``tau`` [s]."""
        s0, a, tj, tc = self.speed, self.a, self.tj, self.tc
        jerk = a / tj if tj > 0.0 else 0.0
        if tau <= tj:
            return s0 * tau - jerk * tau ** 3 / 6.0, s0 - jerk * tau * tau / 2.0, -jerk * tau
        s1 = s0 - a * tj / 2.0
        d1 = s0 * tj - jerk * tj ** 3 / 6.0
        u = tau - tj
        if u <= tc:
            return d1 + s1 * u - a * u * u / 2.0, s1 - a * u, -a
        s2 = s1 - a * tc
        d2 = d1 + s1 * tc - a * tc * tc / 2.0
        u -= tc
        return (d2 + s2 * u - a * u * u / 2.0 + jerk * u ** 3 / 6.0,
                s2 - a * u + jerk * u * u / 2.0, -a + jerk * u)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity and acceleration at plant time ``t``."""
        tau = t - self.t0
        if tau >= self.duration:
            return self.stop_point, np.zeros(3), np.zeros(3)
        along, speed, accel = self._along(max(tau, 0.0))
        d = self.direction
        return self.p0 + d * along, d * speed, d * accel

    def done(self, t: float) -> bool:
        """Whether the stop has come to rest."""
        return t - self.t0 >= self.duration


def stopping_distance(speed: float, deceleration: float, jerk: float = math.inf) -> float:
    """How far [m] :class:`BrakingStop` takes to stop from ``speed``."""
    tj = deceleration / jerk
    if speed < deceleration * tj:
        return speed * math.sqrt(speed / jerk)  # the triangle: T = 2 sqrt(s0 / jerk)
    return speed * speed / (2.0 * deceleration) + speed * tj / 2.0


def stopping_point(p, v, deceleration: float, jerk: float = math.inf
                   ) -> tuple[float, float, float]:
    """Where a carrier at ``p`` with velocity ``v`` comes to rest under :class:`BrakingStop`."""
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if speed == 0.0:
        return (p[0], p[1], p[2])
    k = stopping_distance(speed, deceleration, jerk) / speed
    return (p[0] + v[0] * k, p[1] + v[1] * k, p[2] + v[2] * k)


class CommandGate:
    """Command plausibility: a command must answer a state this plant published recently.

    The controller stamps each command with the stamp of the state it answers (one DDS hop each
    way), so a valid command's stamp is one of the last published state stamps: never later
    than the newest (a stamp in the future) and not older than the command timeout. A publisher
    that does not answer the states (a rogue, a replayed bag, a stuck node) cannot produce that.
    """

    def __init__(self, timeout: float, period: float) -> None:
        self.timeout_ns = int(round(timeout * 1e9))
        size = max(8, int(math.ceil(timeout / period)) + 8)
        self._recent: collections.deque[int] = collections.deque(maxlen=size)
        self._set: set[int] = set()
        self.newest = -1

    def published(self, stamp_ns: int) -> None:
        """A state with this stamp went out."""
        if stamp_ns == self.newest:
            return  # re-sent (lockstep kick)
        if len(self._recent) == self._recent.maxlen:
            self._set.discard(self._recent[0])
        self._recent.append(stamp_ns)
        self._set.add(stamp_ns)
        self.newest = stamp_ns

    def rejection(self, stamp_ns: int) -> str | None:
        """Why a command with this stamp must not be applied, or ``None``."""
        if stamp_ns > self.newest:
            return (f'stamp {stamp_ns * 1e-9:.6f} s is in the future (newest state '
                    f'{self.newest * 1e-9:.6f} s)')
        if self.newest - stamp_ns > self.timeout_ns:
            return (f'stamp {stamp_ns * 1e-9:.6f} s is {(self.newest - stamp_ns) * 1e-9:.3f} s '
                    f'older than the newest state (timeout {self.timeout_ns * 1e-9:g} s)')
        if stamp_ns not in self._set:
            return (f'stamp {stamp_ns * 1e-9:.6f} s answers no state this plant published '
                    f'(not the controller of this plant)')
        return None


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


def disturbance_rejection(force, rig: Rig) -> str | None:
    """Why a force from the ``disturbance`` topic must be refused, or ``None``."""
    fx, fy, fz = (float(v) for v in force)
    if not all(map(math.isfinite, (fx, fy, fz))):
        return f'force ({fx}, {fy}, {fz}) N is not finite'
    norm = math.hypot(fx, fy, fz)  # inf for components near 1e308: still above the limit
    limit = rig.safety.max_disturbance
    if not norm <= limit:
        return (f'force ({fx:.4g}, {fy:.4g}, {fz:.4g}) N of {norm:.4g} N exceeds '
                f'safety.max_disturbance = {limit:g} N')
    return None


_PLAUSIBLE_REACH = 1.0  # [m] beyond the box by this the numbers, not the carrier, have run away
_PLAUSIBLE_SPEED = 50.0  # [m/s] carrier; no rope robot of this size moves this fast
_PLAUSIBLE_WINCH_SPEED = 1000.0  # [rad/s] drum


def state_problem(theta, theta_dot, position, velocity, rig: Rig) -> str | None:
    """Why a plant or drive state cannot be real (non-finite or out of any physical range), or
    ``None``. Such a state is a fault, not a position to stop from."""
    values = (*theta, *theta_dot, *position, *velocity)
    if not all(map(math.isfinite, values)):
        return (f'state not finite: theta {np.round(theta, 4).tolist()}, theta_dot '
                f'{np.round(theta_dot, 4).tolist()}, p {np.round(position, 4).tolist()}')
    box = rig.box
    reach = _PLAUSIBLE_REACH
    if not (-reach <= position[0] <= box[0] + reach and -reach <= position[1] <= box[1] + reach
            and -box[2] - reach <= position[2] <= reach):
        return f'carrier at {np.round(position, 3).tolist()} m, {reach} m or more out of the box'
    speed = math.sqrt(sum(v * v for v in velocity))
    if speed > _PLAUSIBLE_SPEED:
        return f'carrier speed {speed:.3g} m/s is beyond any physical range'
    fastest = max(abs(w) for w in theta_dot)
    if fastest > _PLAUSIBLE_WINCH_SPEED:
        return f'winch speed {fastest:.3g} rad/s is beyond any physical range'
    return None


FUTURE_SLACK_NS = 100_000_000  # [ns] clocks of two processes on one host, and /clock delivery


class StateJumpCheck:
    """``joint_states`` plausibility for the controller: a winch cannot turn faster than its
    motor can drive it.

    The bound is ``factor`` times the winch's no-load speed at the voltage limit (eq. 3 with no
    load: ``U_max / (k_e N)``, 7.5 rad/s for the shipped motor): a sample whose angle moved more
    than that over the time since the last accepted sample (from the stamps), or whose speed
    exceeds it, is refused. A second publisher with plausible but different angles (+2 rad)
    therefore cannot steer the controller while the plant's own stream flows.
    """

    def __init__(self, rig: Rig, factor: float = 2.0, tolerance: float = 1e-3) -> None:
        from ccpr_ros.core.model.actuator import ActuatorModel
        act = ActuatorModel.from_rig(rig)
        self.max_rate = factor * float(np.max(act.no_load_speed(np.full(
            len(rig.joints), act.voltage_limit))))
        self.tolerance = tolerance  # [rad] encoder quantisation and rounding
        self._stamp: int | None = None
        self._theta: list[float] | None = None

    def rejection(self, stamp_ns: int, theta, theta_dot, now_ns: int | None = None
                  ) -> str | None:
        """Why this sample cannot be the winches' state, or ``None`` (then it is the new
        reference for the next sample).

        :param now_ns: the receiver's clock: a sample stamped later than it (by more than
            ``FUTURE_SLACK``) is refused, else a rogue stamped in the future would become the
            reference that every real sample then fails.
        """
        if now_ns is not None and stamp_ns > now_ns + FUTURE_SLACK_NS:
            return (f'stamped {(stamp_ns - now_ns) * 1e-9:.3f} s in the future of this '
                    f'node\'s clock')
        limit = self.max_rate
        for i, rate in enumerate(theta_dot):
            if not abs(rate) <= limit:
                return (f'winch {i + 1} speed {rate:.4g} rad/s exceeds what the motor can turn it '
                        f'({limit:.3g} rad/s)')
        if self._stamp is not None:
            dt = (stamp_ns - self._stamp) * 1e-9
            if dt < 0.0:
                return f'stamped {-dt:.4f} s before the previous sample'
            allowed = limit * dt + self.tolerance
            for i, (new, old) in enumerate(zip(theta, self._theta)):
                if abs(new - old) > allowed:
                    return (f'winch {i + 1} jumped {new - old:+.4f} rad in {dt:.4f} s: more than '
                            f'the motor can turn it ({limit:.3g} rad/s)')
        self._stamp = stamp_ns
        self._theta = list(theta)
        return None


class SetpointCheck:
    """Winch set-point plausibility for the controller: the reference must put the carrier
    inside the safety envelope, with rope lengths consistent to within the ropes' stretch, at a
    rope speed the carrier speed limit allows.

    The carrier position of the four reference angles comes from a warm-started least-squares
    fit (:func:`~ccpr_ros.core.model.kinematics.refine_position`): reference angles made by inverse
    kinematics fit to a micrometre (shortened by the ropes' stretch, to millimetres), a
    fabricated set does not.
    """

    def __init__(self, rig: Rig) -> None:
        self.envelope = Envelope(rig)
        self.radius = rig.winch_radius
        self.anchors = self.envelope.anchors
        self.max_rate = rig.safety.max_speed / rig.winch_radius
        # [m] RMS rope-length mismatch allowed: the references of elastic ropes are shortened
        # by their stretch (at most tension_max on the longest rope, 12 mm for the shipped rig)
        longest = float(np.linalg.norm(rig.box[:2]) + rig.box[2])
        self.consistency = 1e-3 + rig.rope.tension_max * longest / rig.rope.axial_stiffness
        self._guess = tuple(float(c) for c in (rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2))

    def rejection(self, theta, theta_dot) -> str | None:
        """Why this winch reference must not be tracked, or ``None``."""
        for i, rate in enumerate(theta_dot):
            if not abs(rate) <= self.max_rate:
                return (f'winch {i + 1} rate {rate:.4g} rad/s is faster than safety.max_speed '
                        f'allows ({self.max_rate:.4g} rad/s)')
        r = self.radius
        position, mismatch = kinematics.refine_position([r * v for v in theta], self.anchors,
                                                       self._guess)
        if not mismatch <= self.consistency:
            position, mismatch = kinematics.refine_position(  # a jump: start from the centre
                [r * v for v in theta], self.anchors, self.envelope_centre())
            if not mismatch <= self.consistency:
                return (f'the four angles fit no carrier position (rope lengths mismatch '
                        f'{mismatch * 1e3:.3g} mm RMS)')
        reason = self.envelope.violation(position)
        if reason is not None:
            return (f'it puts the carrier at ({position[0]:.4f}, {position[1]:.4f}, '
                    f'{position[2]:.4f}) m: {reason}')
        self._guess = position
        return None

    def envelope_centre(self) -> tuple[float, float, float]:
        """The middle of the envelope's box [m]."""
        return tuple((lo + hi) / 2.0 for lo, hi in zip(self.envelope.low, self.envelope.high))
