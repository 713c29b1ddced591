# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The CAN bench fixtures (``bench``, ``make_bench``): the real canopen stack on a python-can
virtual bus.

Every test gets its own virtual channel, its own homing file and a stepped clock, and steps the
master and the emulated drives in turn (no thread anywhere), so timing is deterministic:
``CanBench.run`` advances the clock by one control period per cycle, and each step of boot by
1 ms.
"""

from __future__ import annotations

import itertools
import os
from typing import Callable

import can
import numpy as np
import pytest

from ccpr_ros.core.drives.emulator import EmulatedRig
from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig

_channels = itertools.count()


class SteppedClock:
    """A clock the test advances by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class CanBench:
    """A master and emulated drives on one private virtual channel."""

    def __init__(self, tmp_path, overrides=None, emulated_ids=None, profile=None,
                 options=None) -> None:
        self.rig = load_rig()
        self.channel = f'ccpr_test_{os.getpid()}_{next(_channels)}'
        base = {'can.interface': 'virtual', 'can.channel': self.channel,
                'can.homing.file': str(tmp_path / f'home_{self.channel}.yaml'),
                'can.boot_timeout': 0.5}
        base.update(overrides or {})
        self.settings = load_can_settings(overrides=base)
        self.profile = profile or load_profile()
        self.clock = SteppedClock()
        self.period = self.rig.control.period
        self._buses: list[can.BusABC] = []
        self.emulator = EmulatedRig(self.rig, self.settings, self.profile, self.new_bus(),
                                    node_ids=emulated_ids, clock=self.clock, options=options)
        self.master = self.new_master()
        self.command: Callable[[], np.ndarray] | None = self.hold

    def new_bus(self) -> can.BusABC:
        bus = can.Bus(interface='virtual', channel=self.channel)
        self._buses.append(bus)
        return bus

    def new_master(self, settings=None) -> CanMaster:
        master = CanMaster(self.rig, settings or self.settings, self.profile,
                           bus=self.new_bus(), clock=self.clock, boot_clock=self.clock)
        master.after_sync = lambda: self._service(master)
        return master

    def _service(self, master: CanMaster) -> None:
        if master.network.booting or not master.network.booted:
            self.clock.t += 0.001  # boot, park and shutdown step the clock by 1 ms
        self.emulator.service()

    def boot(self, master: CanMaster | None = None) -> CanMaster:
        """Boot, the emulator served in every step."""
        master = master or self.master
        master.boot()
        return master

    def hold(self) -> np.ndarray:
        return self.emulator.plant.hold_voltage

    def run(self, cycles: int, until: Callable[[], bool] | None = None,
            master: CanMaster | None = None) -> int:
        """Step ``cycles`` control periods (or until ``until()``); return cycles done."""
        master = master or self.master
        for k in range(1, cycles + 1):
            self.clock.t += self.period
            if self.command is not None:
                master.set_voltage_command(self.command(), self.clock.t)
            master.cycle()
            if until is not None and until():
                return k
        return cycles

    def carrier_position(self):
        """The master's forward kinematics of its latest feedback: ``(position, residual)``."""
        return self.master.readout.carrier_position(self.master.feedback)

    def states(self):
        return [d.state for d in self.emulator.drives.values()]

    def home_and_enable(self) -> None:
        self.run(3)
        ok, message = self.master.set_home()
        assert ok, message
        ok, message = self.master.request_enable(True)
        assert ok, message
        self.run(20, until=lambda: self.master.enabled)
        assert self.master.enabled, [d.state for d in self.master.drives]

    def close(self) -> None:
        self.master.shutdown()
        self.emulator.close()
        for bus in self._buses:
            bus.shutdown()


@pytest.fixture
def bench(tmp_path):
    """A booted :class:`CanBench` (4 drives, cst)."""
    b = CanBench(tmp_path)
    b.boot()
    yield b
    b.close()


@pytest.fixture
def make_bench(tmp_path):
    """Factory for benches with overrides; closes them after the test."""
    made = []

    def factory(**kwargs) -> CanBench:
        b = CanBench(tmp_path, **kwargs)
        made.append(b)
        return b

    yield factory
    for b in made:
        b.close()
