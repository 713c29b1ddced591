# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Plausibility checks before anything reaches the motors: command stamps, disturbances, states
that jump, setpoints that do not belong together."""

from __future__ import annotations

import collections
import math

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.safety.envelope import Envelope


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
