# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""can_driver: the four Heinzmann drives on CAN (CANopen, CiA 402), a drop-in for sim_plant.

Same topics, types, QoS and services as sim_plant (both are one
:class:`~ccpr_ros.ros.plant_face.PlantFace`): ``motor_commands`` in (effort = PD voltage
u [V]); ``joint_states`` (winch theta [rad], theta_dot [rad/s], effort = drum torque [N m]),
``cable_states`` and ``carrier_position`` (forward kinematics) out; ``safety_state``;
``~/enable`` (std_srvs/SetBool), ``~/reset_faults`` (std_srvs/Trigger), plus ``~/set_home``
(std_srvs/Trigger) and ``/diagnostics``. In ``can.mode`` csp and csv the drives close the loop
themselves from ``winch_setpoint`` (trajectory_msgs/JointTrajectory).

A managed (lifecycle) node, as ros2_canopen's driver is:

* **configure**: open the bus, boot the drives (NMT reset, checks, PDO mapping, heartbeats, the
  drive-side fail-safe; :meth:`~ccpr_ros.core.drives.master.CanMaster.boot`); a failure says why
  in the log and in diagnostics, and the node stays unconfigured;
* **activate**: SYNC runs at the control rate (a loop thread on a deadline grid of its own,
  :class:`~ccpr_ros.nodes.common.LoopThread`, with the master behind a lock); ``~/enable`` is
  allowed;
* **deactivate**: a controlled stop (the supervisor's), disable, heartbeat consumers cleared and
  NMT pre-operational, then SYNC stops;
* **cleanup** / **shutdown**: a clean exit (drives disabled with brakes holding, consumers
  cleared, NMT stopped: no EMCY), bus released.

``ccpr_bringup hardware`` and ``ccpr.launch.py mode:=hardware`` drive the transitions; by hand:
``ros2 lifecycle set /ccpr/can_driver configure`` then ``activate``.

``lockstep: true`` (``ccpr_bringup hardware --lockstep``; emulated drives only, i.e.
``ccpr_drive_emulator --lockstep`` on ``udp_multicast``, ``virtual`` or a vcan channel): the
driver runs on the simulated clock of :class:`~ccpr_ros.core.drives.master.CanMaster` (one
control period per SYNC, counted by the drives too) and publishes it on ``/clock`` before each
state, as sim_plant's lockstep does: one CAN cycle for each valid ``motor_commands`` message
that answers the latest ``joint_states``, each waiting for the drives' answers. Until states
go out (boot, homing), a cycle runs after ``can.command_timeout / 4`` of wall time without
one. From then on the clock waits for the controller (which may itself wait for its reference
of the same instant, so the graph computes the closed loop of one process): the state is sent
again after that time (a lost sample) and the driver's heartbeat tells the drives it lives; a
controller silent for ``can.lockstep_timeout`` of wall time while the drives are enabled has
died (the command watchdog), and the cycles go on so that the supervisor's stop plays out.

All protocol logic is :class:`ccpr_ros.core.drives.master.CanMaster`; every command and state
passes through its :class:`~ccpr_ros.core.safety.supervisor.SafetySupervisor`, with
:class:`~ccpr_ros.ros.supervision.SupervisorAdapter` for the graph (command source,
``safety_state``, throttled logs), as in sim_plant. Before ``~/set_home`` the winch angles are
relative (encoder counts since power-on), so the state topics are published only after homing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from ccpr_ros.ros import conversions, diagnostics, params, qos, wire
from ccpr_ros.core.safety import supervisor as safety
from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.settings import (CAN_PARAMETERS, CanSettings, default_can_bus_path,
                                           settings_from_params, shipped_can_defaults)
from ccpr_ros.core.model.winch_readout import cable_estimate
from ccpr_ros.core.rig.config import ParamSpec, Rig
from ccpr_ros.core.rig.errors import CcprError, ConfigError
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.ros.lifecycle import refuse_unavailable_transitions
from ccpr_ros.nodes.common import LoopThread, run
from ccpr_ros.ros.plant_face import PlantFace

NAME = 'can_driver'
MARKERS_PERIOD = 0.1  # [s] markers are for viewers only
DEACTIVATE_TIMEOUT = 3.0  # [s] longest wait for the controlled stop and disable
COMMAND_SOURCE = ParamSpec(
    'command_source', 'str', "the only node allowed to publish this driver's commands, "
    "relative to its namespace or absolute; '' = pd_controller in cst, inverse_kinematics in "
    'csp and csv')


def declare_can_settings(node, overrides: dict[str, Any] | None = None) -> CanSettings:
    """Declare every ``can.*`` key (read-only, defaults from the shipped can_bus.yaml).

    :param overrides: values that replace the declared ones (sim_can: virtual bus).
    :raises ConfigError: naming the bad key.
    """
    values = params.declare_table(node, CAN_PARAMETERS, shipped_can_defaults(),
                                  str(default_can_bus_path()))
    values.update(overrides or {})
    return settings_from_params(values)


def lockstep_refusal(settings: CanSettings) -> str | None:
    """Why the drives on this bus cannot run in lockstep (real drives), or ``None``."""
    if settings.interface in ('virtual', 'udp_multicast') or (
            settings.interface == 'socketcan' and settings.channel.startswith('vcan')):
        return None
    return (f'lockstep runs emulated drives only (can.interface virtual or udp_multicast, or a '
            f'vcan channel), not {settings.interface}:{settings.channel}: real drives run on '
            f'their own clock and would stop on their heartbeat watchdog')


class CanDriverNode(LifecycleNode):
    """Run the CANopen master at the control rate and publish the drives' state."""

    def __init__(self, node_name: str = NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        refuse_unavailable_transitions(self)
        self._rig: Rig = params.declare_rig(self)
        self._settings = declare_can_settings(self, self._setting_overrides())
        source = params.declare_table(self, (COMMAND_SOURCE,), {'command_source': ''},
                                      'can_driver')['command_source']
        self._lockstep = bool(self.declare_parameter('lockstep', False, ParameterDescriptor(
            description='one CAN cycle per motor_commands on the simulated clock of the drives '
                        '(emulated drives only), publishing /clock (the other nodes then run '
                        'with use_sim_time)', read_only=True)).value)
        if self._lockstep and lockstep_refusal(self._settings):
            raise ConfigError(lockstep_refusal(self._settings))
        # run() applies it, except in lockstep: a FIFO loop that never sleeps long would starve
        # the nodes it waits for
        self.realtime_priority = 0 if self._lockstep else self._settings.realtime_priority
        rig = self._rig
        self._master = self._make_master(rig, self._settings)  # checks the config, no bus yet
        master = self._master
        self._monitor = LoopMonitor(rig.control.period)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._loop: LoopThread | None = None
        self._kick = None  # lockstep: the timer that cycles when no command does
        self._last_cycle = time.monotonic()
        self._published_stamp = -1  # [ns] lockstep: stamp of the latest joint_states
        self._state_out = False  # lockstep: the latest cycle published a state
        self._transition_error = ''
        self._trips_seen = 0
        # the drives' state on the topics sim_plant publishes (carrier and tf by forward
        # kinematics), the master's supervisor on safety_state; lockstep: the drives' clock
        topic = 'winch_setpoint' if master.uses_setpoint else 'motor_commands'
        self._face = PlantFace(
            self, rig, master.supervisor,
            command_source=source or ('inverse_kinematics' if master.uses_setpoint
                                      else 'pd_controller'),
            command_timeout=self._settings.command_timeout, on_command=self._on_command,
            enable=self._enable, reset_faults=self._reset_faults,
            cable_readout=self._cable_estimate, statuses=self._statuses,
            markers_period=MARKERS_PERIOD, on_markers=self._publish_markers,
            tf_rate_hz=self._settings.tf_rate_hz, clock=self._lockstep,
            supervised_topic=topic, enabling=self._enabling)
        self._safety, self._gate = self._face.safety, self._face.gate
        self._lock = self._safety.lock  # the master and the supervisor behind one lock
        self._diagnostics = self._face.diagnostics
        self.create_subscription(JointTrajectory, 'winch_setpoint', self._on_setpoint,
                                 qos.LOOP_SUB, raw=True)
        self.create_service(Trigger, '~/set_home', self._on_set_home)
        self.get_logger().info(f'{master.bus_load.describe()}; unconfigured: the configure '
                               f'transition boots the drives')

    # -- construction hooks (sim_can) -----------------------------------------------------------

    def _enabling(self) -> bool:
        """Whether the drives are being enabled (the graph then sees the plant ``waiting``)."""
        return self._master.nodes.enabling

    def _setting_overrides(self) -> dict[str, Any]:
        return {}

    def _make_master(self, rig: Rig, settings: CanSettings) -> CanMaster:
        return CanMaster(rig, settings, lockstep=self._lockstep)

    def _start_cycling(self) -> None:
        if self._lockstep:
            self._last_cycle = time.monotonic()
            self._kick = self.create_timer(self._settings.command_timeout / 4.0, self._on_kick,
                                           clock=self._steady)
            return
        self._loop = LoopThread(self, 'can_driver SYNC loop', self._rig.control.period,
                                self._on_tick)
        self._loop.start()

    def _stop_cycling(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        if self._kick is not None:
            self.destroy_timer(self._kick)
            self._kick = None

    def _stamp(self):
        """Stamp of this cycle's state messages (lockstep: the simulated clock)."""
        if self._lockstep:
            return conversions.time_msg(self._master.clock())
        return self.get_clock().now().to_msg()

    def _cycle_for(self, done, timeout: float) -> None:
        """Let the cycles run until ``done()`` (under the lock), at most ``timeout`` [s] (of
        simulated time in lockstep, where this thread runs the cycles itself)."""
        if self._lockstep:
            for _ in range(round(timeout / self._rig.control.period)):
                with self._lock:
                    if done():
                        return
                self._lockstep_cycle()
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self._loop is not None:
            with self._lock:
                if done():
                    return
            time.sleep(self._rig.control.period)

    # -- lifecycle ------------------------------------------------------------------------------

    def _transition(self, name: str, action) -> TransitionCallbackReturn:
        try:
            action()
        except (CcprError, OSError) as exc:
            self._transition_error = f'{name} failed: {exc}'
            self.get_logger().error(self._transition_error)
            return TransitionCallbackReturn.FAILURE
        self._transition_error = ''
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and boot the drives."""
        def configure() -> None:
            master, settings = self._master, self._settings
            master.bus  # a missing or down interface refuses, saying which
            master.boot()
            self.get_logger().info(
                f'{len(settings.node_ids)} drives booted on {settings.interface}:'
                f'{settings.channel}, mode {settings.mode.name}'
                + ('' if master.home.offsets is not None else
                   f'; not homed: call ~/set_home with the carrier at '
                   f'{settings.home_position.tolist()} m'))
        result = self._transition('configure', configure)
        self._diagnostics.publish()
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start SYNC; ``~/enable`` is allowed from now on."""
        def activate() -> None:
            with self._lock:
                self._master.network.unpark()
            self._start_cycling()
        return self._transition('activate', activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Controlled stop, disable, then SYNC stops (the drives parked: no EMCY)."""
        def deactivate() -> None:
            master = self._master
            with self._lock:
                master.stop_and_disable()
            self._cycle_for(lambda: not master.enabled and not master.supervisor.trips
                            or master.supervisor.state is safety.State.FAULTED,
                            DEACTIVATE_TIMEOUT)
            self._stop_cycling()
            with self._lock:
                self._master.network.park()
        return self._transition('deactivate', deactivate)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Clean shutdown of the drives; the bus is released."""
        def cleanup() -> None:
            self._stop_cycling()
            with self._lock:
                self._master.shutdown()
        return self._transition('cleanup', cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: stop SYNC, then the clean shutdown."""
        return self.on_cleanup(state)

    @property
    def transition_error(self) -> str:
        """Why the last lifecycle transition failed ('' if it did not)."""
        return self._transition_error

    @property
    def active(self) -> bool:
        """Whether SYNC runs (the lifecycle state is active)."""
        return self._loop is not None or self._kick is not None

    def _log(self, ok: bool, message: str) -> None:
        # rclpy wants one severity per call site
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)

    # -- inputs ---------------------------------------------------------------------------------

    def _on_command(self, data: bytes) -> wire.JointState | None:
        """Hand a valid command to the master (lockstep: and run the cycle it answers);
        returns it, or None if it was not applied."""
        msg = self._take_command(data)
        # One cycle per state: a second answer to the same state must not advance time again
        # (pd_controller stamps each command with the state it answers).
        if msg is not None and self._kick is not None \
                and conversions.nanoseconds(msg.header.stamp) >= self._published_stamp:
            self._lockstep_cycle()
        return msg

    def _take_command(self, data: bytes) -> wire.JointState | None:
        command = self._face.read_command(data)
        if command is None:
            return None
        msg, u = command
        if self._master.uses_setpoint:
            return msg  # csp/csv: the drives follow winch_setpoint; the voltages are unused
        with self._lock:
            if not self._face.admits(conversions.nanoseconds(msg.header.stamp)):
                return None
            self._master.set_voltage_command(u)
        return msg

    def _on_setpoint(self, data: bytes) -> None:
        try:
            msg = wire.read_joint_trajectory(data)
            theta, theta_dot, _ = conversions.winch_setpoint_from_msg(msg, self._rig.joints)
        except conversions.MessageError as exc:
            self._safety.log('warning', 'malformed', f'dropped winch_setpoint (never applied): '
                             f'{exc}')
            return
        stamp = conversions.nanoseconds(msg.header.stamp)
        with self._lock:
            # a set-point answers the planner's clock, not a state: only its age is checked
            newest = self._gate.newest
            timeout = self._gate.timeout_ns
            reason = None
            if newest >= 0 and abs(stamp - newest) > timeout:
                reason = (f'stamp {stamp * 1e-9:.6f} s is {(stamp - newest) * 1e-9:+.3f} s from '
                          f'the newest state (timeout {timeout * 1e-9:g} s)')
            elif self._master.uses_setpoint:
                self._master.set_setpoint(theta, theta_dot)
        if reason is not None:
            self._safety.log('warning', 'stamp', f'ignored winch_setpoint: {reason}')

    def _enable(self, on: bool) -> tuple[bool, str]:
        """``~/enable`` (under the lock): allowed once the node is active."""
        if on and not self.active:
            why = f'; {self._transition_error}' if self._transition_error else ''
            return False, (f'cannot enable: {self.get_name()} is not active (lifecycle state '
                           f'{self._state_machine.current_state[1]}): configure and activate '
                           f'it first{why}')
        return self._master.request_enable(on)

    def _reset_faults(self, blocked: str | None) -> tuple[bool, str]:
        """``~/reset_faults`` (under the lock), refused while ``blocked`` says why."""
        return self._master.reset_faults(blocked)

    def _on_set_home(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        with self._lock:
            response.success, response.message = self._master.set_home()
        self._log(response.success, f'~/set_home: {response.message}')
        return response

    # -- the cycle ------------------------------------------------------------------------------

    def _lockstep_cycle(self) -> None:
        self._last_cycle = time.monotonic()
        self._on_tick()

    def _on_kick(self) -> None:
        """Lockstep: cycle when no command does (see the module docstring)."""
        if time.monotonic() - self._last_cycle < self._settings.command_timeout / 4.0:
            return
        with self._lock:
            master = self._master
            # a state is out: its answer advances the clock, unless the controller is gone or
            # the drives are being enabled (the driver's own sequence: no controller answers
            # a plant that is not yet following, so waiting for one would stall it for good)
            waiting = (self._state_out and not master.nodes.enabling
                       and not master.controller_gone())
            if waiting:
                master.keep_alive()
        self._safety.after_tick()
        if not waiting:
            self._lockstep_cycle()
        else:  # a lost sample: send the state again
            self._face.resend_state()

    def _on_tick(self) -> None:
        with self._lock:
            feedback = self._master.cycle()
            fk = self._master.readout.carrier_position(feedback)
            stamp = self._stamp()
            if feedback is not None and feedback.homed:
                self._gate.published(conversions.nanoseconds(stamp))
        self._monitor.tick(time.monotonic())
        self._state_out = feedback is not None and feedback.homed
        if self._state_out:  # lockstep: the graph's time first, then the state at that time
            self._face.publish_state(stamp, feedback.theta, feedback.theta_dot, feedback.torque,
                                     fk[0] if fk is not None else None, feedback)
            if self._lockstep:
                self._published_stamp = conversions.nanoseconds(stamp)
        else:
            self._face.publish_clock(stamp)
        self._safety.after_tick()
        trips = len(self._master.faults)
        if trips != self._trips_seen:
            self._trips_seen = trips
            if trips:
                self._diagnostics.publish()  # at once, not at the next diagnostics period

    def _publish_markers(self) -> None:
        with self._lock:
            feedback = self._master.feedback
            fk = self._master.readout.carrier_position(feedback)
        if fk is None or feedback is None:
            return
        _, _, tensions = self._cable_estimate(feedback)
        self._face.publish_markers(fk[0], np.nan_to_num(tensions),
                                   self.get_clock().now().to_msg())

    def _cable_estimate(self, feedback):
        return cable_estimate(feedback, self._rig, self._master.commands.actuator)

    # -- diagnostics ----------------------------------------------------------------------------

    def _statuses(self):
        with self._lock:
            yield from list(self._collect_statuses())

    def _collect_statuses(self):
        master, settings = self._master, self._settings
        counters = master.counters
        bus_values = {
            'interface': settings.interface, 'channel': settings.channel,
            'bitrate [bit/s]': settings.bitrate, 'mode': settings.mode.name,
            'lifecycle': self._state_machine.current_state[1],
            'bus load worst case': master.bus_load.worst_case,
            'bus load nominal': master.bus_load.nominal, 'syncs': counters.syncs,
            'frames in': counters.frames_in, 'frames out': counters.frames_out,
            'ignored malformed frames': counters.malformed,
            'ignored unknown ids': counters.unknown, 'bus errors': counters.bus_errors,
            'SDO retries': counters.sdo_retries, 'SYNC producer': master.sync.describe(),
            'foreign frames': master.decoder.foreign,
            'foreign senders': ', '.join(f'{who} ({n})' for who, n in
                                         master.decoder.foreign_senders.items())}
        bus_values.update(diagnostics.loop_values(self._monitor.take(), self._rig.control.rate_hz))
        if self._loop is not None and self._loop.error:
            yield 'CAN bus', diagnostics.ERROR, f'SYNC loop died: {self._loop.error}', bus_values
        elif not master.network.booted:
            why = self._transition_error or master.network.error or 'not configured yet'
            yield 'CAN bus', diagnostics.ERROR, f'not booted: {why}', bus_values
        elif any(t.source == 'CAN bus' for t in master.faults):
            text = '; '.join(t.describe() for t in master.faults if t.source == 'CAN bus')
            yield 'CAN bus', diagnostics.ERROR, text, bus_values
        else:
            yield 'CAN bus', diagnostics.OK, master.bus_load.describe(), bus_values
        yield from self._safety.statuses()
        if master.home.offsets is None:
            yield ('homing', diagnostics.WARN, 'not homed: call ~/set_home with the carrier at '
                   f'{settings.home_position.tolist()} m'
                   + (f' ({master.home.message})' if master.home.message else ''), {})
        else:
            yield 'homing', diagnostics.OK, f'homed ({settings.home_file})', {}
        now = master.clock()
        for drive in master.drives:
            faults = [t for t in master.faults if t.source == drive.who]
            config = master.nodes.configs.get(drive.node_id)
            values = {'statusword': f'0x{drive.statusword:04X}',
                      'state': drive.state.value if drive.state else 'unknown',
                      'NMT state': drive.nmt_state,
                      'heartbeat age [s]': (now - drive.last_heartbeat
                                            if drive.last_heartbeat is not None else -1.0),
                      'TPDOs': drive.tpdos, 'lost TPDOs': drive.lost_tpdo,
                      'late TPDOs': drive.late_tpdo, 'late cycles': drive.late_cycles,
                      'late RPDOs': drive.late_rpdo,
                      'EMCY': ', '.join(text for _, text in drive.emcy[-3:])}
            if config is not None and not isinstance(config, Exception):
                values['quick stop option'] = config.quick_stop_option
                values['fail-safe missing'] = '; '.join(config.failsafe_missing)
            name = f'drive {drive.node_id} ({drive.joint})'
            device = f'CANopen node {drive.node_id} on {settings.channel}'  # hardware_id
            if faults:
                yield (name, diagnostics.ERROR, '; '.join(f.describe() for f in faults), values,
                       device)
            elif drive.warnings:
                yield name, diagnostics.WARN, '; '.join(drive.warnings.values()), values, device
            else:
                yield name, diagnostics.OK, values['state'], values, device

    def destroy_node(self) -> None:
        """Stop SYNC, then the clean shutdown of the drives, before the node goes."""
        try:
            self._stop_cycling()
            with self._lock:
                self._master.shutdown()
        finally:
            super().destroy_node()


NODE_CLASS = CanDriverNode


def main(args: list[str] | None = None) -> int:
    """Console script ``can_driver``."""
    return run(NAME, CanDriverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
