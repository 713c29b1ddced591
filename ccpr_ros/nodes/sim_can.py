# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""sim_can: can_driver with four emulated CiA 402 drives and the plant, in one process.

The real driver logic (:class:`~ccpr_ros.core.drives.master.CanMaster`: boot by SDO, PDOs, SYNC,
heartbeats, CiA 402, the safety supervisor) talks over python-can's in-process ``virtual`` bus to
an :class:`~ccpr_ros.core.drives.emulator.EmulatedRig`: four drive emulators whose motor, gear and
winch are the core actuator model, moving one ``plant.model`` plant. Each cycle runs the
master and then the emulator on the SYNC it just sent, synchronously (no thread wake-ups in the
loop), so the state published is the drives' answer to that SYNC. The supervisor checks the
carrier from the drives (forward kinematics) and the plant's own carrier and rope tensions.

Differences from can_driver: the bus is virtual (a channel private to this process), the
winch offsets go to a temporary file (never the hardware's), the emulated carrier starts at
``can.homing.position``, and the node configures and activates itself (sim_plant has no
lifecycle to drive; the lifecycle services are there as on can_driver). With ``start_enabled``
(default true) it sets the home once the drives have answered and enables once
``motor_commands`` (in csp and csv: ``winch_setpoint``) arrive, as sim_plant starts enabled and
holds until the first command. ``disturbance`` (geometry_msgs/WrenchStamped) adds a force on the
emulated carrier, as in sim_plant, bounded by ``safety.max_disturbance``.

``lockstep: true`` (``ccpr_bringup sim_can --lockstep``) is can_driver's lockstep with the
drives in this process: the master, the drives and the plant on the simulated clock of the
SYNCs (one CAN cycle, RPDOs, SYNC, the drives' answer and one control period of plant motion,
for each valid ``motor_commands`` message that answers the latest ``joint_states``), with
``/clock`` published before each state. Every timeout of the protocol (heartbeats both ways,
enable sequence, SDO) counts simulated time, so a slow host slows the run down instead of
tripping them; a controller silent for ``can.lockstep_timeout`` of wall time counts as dead
(the command watchdog), as in sim_plant's lockstep. It is what ``ccpr_drive_emulator
--lockstep`` does in another process (can_driver's module docstring).
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor

from rclpy.lifecycle import TransitionCallbackReturn

from ccpr_ros.core.drives.bus import open_bus
from ccpr_ros.core.drives.emulator import EmulatedRig
from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.model.readout import rope_tensions
from ccpr_ros.nodes.can_driver import CanDriverNode
from ccpr_ros.nodes.common import run

NAME = 'sim_can'

_STEADY_BEFORE_ENABLE = 1.0  # [s] of fresh motor_commands before the auto-start enables


class SimCanNode(CanDriverNode):
    """can_driver on a virtual bus against four emulated drives and a plant."""

    def __init__(self, **kwargs: Any) -> None:
        self._emulator: EmulatedRig | None = None
        self._steady_since: float | None = None
        self._extra_force = np.zeros(3)
        self._auto_start = False
        self._tick_timer = None
        super().__init__(NAME, **kwargs)
        self._face.subscribe_disturbance(self._on_disturbance)
        # sim_plant has no lifecycle to drive: come up by itself
        for name, transition in (('configure', self.trigger_configure),
                                 ('activate', self.trigger_activate)):
            if transition() != TransitionCallbackReturn.SUCCESS:
                self.get_logger().error(f'sim_can could not {name} itself: '
                                        f'{self._transition_error}')
                return

    def _setting_overrides(self) -> dict[str, Any]:
        tag = f'{os.getpid()}_{id(self):x}'
        return {'can.interface': 'virtual', 'can.channel': f'ccpr_sim_can_{tag}',
                'can.homing.file': os.path.join(tempfile.gettempdir(),
                                                f'ccpr_sim_can_home_{tag}.yaml')}

    def _make_master(self, rig: Rig, settings: CanSettings) -> CanMaster:
        self._auto_start = bool(self.declare_parameter(
            'start_enabled', True, ParameterDescriptor(
                description='set the home and enable once the emulated drives answer',
                read_only=True)).value)
        profile = load_profile(settings.drive_profile or None)
        wind = disturbance_from_rig(rig)

        def force(t: float) -> np.ndarray:
            base = wind.force(t) if wind is not None else np.zeros(3)
            return base + self._extra_force

        # one bus each on the private virtual channel (the overrides above), opened as every bus
        self._emulator = EmulatedRig(rig, settings, profile, open_bus(settings), force=force,
                                     lockstep=self._lockstep)
        self._master_bus = open_bus(settings)
        plant = self._emulator.plant

        def truth():
            state = plant.state
            return (state.position, state.velocity, rope_tensions(state, plant.name),
                    state.slack)

        # the drives answer within the master's cycle: it steps them right after each SYNC
        return CanMaster(rig, settings, profile, bus=self._master_bus, truth=truth,
                         after_sync=self._emulator.service, lockstep=self._lockstep)

    # -- cycling: in real time an executor timer (lockstep: can_driver's) -----------------------

    def _start_cycling(self) -> None:
        # One thread for the master, the drives and the plant: the executor's. A loop thread
        # of its own would share the GIL with the executor (and a controller in the same
        # process), and its stalls would starve the emulated drives' heartbeats.
        if self._lockstep:
            super()._start_cycling()
        elif self._tick_timer is None:
            self._tick_timer = self.create_timer(self._rig.control.period, self._on_tick,
                                                 clock=self._steady)

    def _stop_cycling(self) -> None:
        super()._stop_cycling()
        if self._tick_timer is not None:
            self.destroy_timer(self._tick_timer)
            self._tick_timer = None

    @property
    def active(self) -> bool:
        """Whether the cycle runs."""
        return super().active or self._tick_timer is not None

    # -- the cycle ------------------------------------------------------------------------------

    def _on_tick(self) -> None:
        super()._on_tick()
        if not self._auto_start:
            return
        with self._lock:
            master = self._master
            if master.feedback is None:
                return
            if master.home.offsets is None:
                ok, message = master.set_home()
            elif master.commands.age(None) < self._settings.command_timeout / 2:
                # Enable once a controller has answered steadily for a while (not at its
                # first command: processes still starting up can stall it past the watchdog).
                now = master.clock()
                self._steady_since = now if self._steady_since is None else self._steady_since
                if now - self._steady_since < _STEADY_BEFORE_ENABLE:
                    return
                self._auto_start = False
                ok, message = master.request_enable(True)
            else:
                self._steady_since = None
                return
        self._log(ok, message)

    def _enabling(self) -> bool:
        # start_enabled: the automatic enable is pending until the controller answers steadily
        return getattr(self, '_auto_start', False) or super()._enabling()

    def _on_disturbance(self, force: np.ndarray) -> None:
        """A force from the ``disturbance`` topic, within the limit (the face checked it)."""
        self._extra_force = force

    def destroy_node(self) -> None:
        """Stop the drives, then the emulator and its bus."""
        try:
            super().destroy_node()
        finally:
            if self._emulator is not None:
                self._master_bus.shutdown()
                self._emulator.close()
                path = self._settings.home_file
                if path.is_file():
                    path.unlink()


NODE_CLASS = SimCanNode


def main(args: list[str] | None = None) -> int:
    """Console script ``sim_can`` (started by ``ccpr_bringup sim_can``)."""
    return run(NAME, SimCanNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
