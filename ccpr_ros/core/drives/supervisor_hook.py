# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The safety supervisor on the drives' feedback: what it is told of each sample and each cycle.

The supervisor (:mod:`ccpr_ros.core.safety.supervisor`) is the one every plant runs on; this
adapter feeds it from the CAN side: the carrier from the forward kinematics of the measured
winch angles and its velocity ``J+ theta_dot`` (:mod:`ccpr_ros.core.model.winch_readout`), the
rope tensions estimated from the drum torque where it is mapped (or, in simulation, the plant's
truth), and the command watchdog's clock. What a trip does to the drives stays with the master.
"""

from __future__ import annotations

import time
from typing import Callable

from ccpr_ros.core.model.winch_readout import CarrierReadout
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.safety import checks
from ccpr_ros.core.safety.supervisor import SafetySupervisor


class SupervisorHook:
    """Feeds the supervisor from the drives' feedback.

    :param clock: the master's cycle clock [s].
    :param lockstep: the clock is simulated (the watchdog then counts the wall clock).
    :param truth: in simulation, ``truth() -> (position, velocity, tensions, slack)`` of the
        plant: the supervisor checks it too.
    """

    def __init__(self, rig: Rig, supervisor: SafetySupervisor, readout: CarrierReadout,
                 clock: Callable[[], float], lockstep: bool,
                 truth: Callable[[], tuple] | None) -> None:
        self.rig = rig
        self.supervisor = supervisor
        self.readout = readout
        self.clock = clock
        self.lockstep = lockstep
        self.truth = truth

    def watchdog_time(self) -> float:
        """The command watchdog's clock: in lockstep the simulated clock waits for the
        controller, so a dead one is found on the wall clock (as sim_plant's lockstep_timeout)."""
        return time.monotonic() if self.lockstep else self.clock()

    def sampled(self, feedback) -> None:
        """A new feedback sample: in absolute angles, the supervisor hears of it."""
        if feedback.homed:
            self.supervisor.state_published(self.watchdog_time())

    def check(self, now: float, feedback, active: bool, has_torque: bool) -> str | None:
        """The supervisor's checks of the carrier from the newest sample (once per cycle).
        Returns what makes the feedback implausible (then nothing is checked), else ``None``.

        :param active: the drives are enabled (tensions smoothed, the watchdog runs).
        :param has_torque: the TPDOs carry the drum torque (for the tension estimate).
        """
        readout, sup = self.readout, self.supervisor
        fk = readout.carrier_position(feedback)
        if fk is None:
            return None
        velocity = readout.velocity
        problem = checks.state_problem(feedback.theta, feedback.theta_dot, fk[0], velocity,
                                       self.rig)
        if problem is not None:
            return problem
        tensions = slack = None
        if self.truth is not None:
            p, v, true_tensions, true_slack = self.truth()
            sup.check(now, feedback.theta, p, v, true_tensions, true_slack)
        elif has_torque:
            tensions = readout.tensions(feedback, smooth=active)
            slack = tensions < self.rig.rope.tension_min
        sup.check(now, feedback.theta, fk[0], velocity, tensions, slack,
                  wall=self.watchdog_time() if active else None)
        return None


__all__ = ['SupervisorHook']
