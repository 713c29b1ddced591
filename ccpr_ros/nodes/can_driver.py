# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""can_driver: the four Heinzmann drives on CAN (CANopen, CiA 402), a drop-in for sim_plant.

Same topics, types, QoS and services as sim_plant: ``motor_commands`` in (effort = PD voltage
u [V]); ``joint_states`` (winch theta [rad], theta_dot [rad/s], effort = drum torque [N m]),
``cable_states`` and ``carrier_position`` (forward kinematics) out; ``safety_state``;
``~/enable`` (std_srvs/SetBool), ``~/reset_faults`` (std_srvs/Trigger), plus ``~/set_home``
(std_srvs/Trigger) and ``/diagnostics``. In ``can.mode`` csp and csv the drives close the loop
themselves from ``winch_setpoint`` (trajectory_msgs/JointTrajectory).

A managed (lifecycle) node, as ros2_canopen's driver is:

* **configure**: open the bus, boot the drives (NMT reset, checks, PDO mapping, heartbeats, the
  drive-side fail-safe; :meth:`~ccpr_ros.core.can.master.CanMaster.boot`); a failure says why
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

All protocol logic is :class:`ccpr_ros.core.can.master.CanMaster`; every command and state
passes through its :class:`~ccpr_ros.core.safety.SafetySupervisor`, with
:class:`~ccpr_ros.supervision.SupervisorAdapter` for the graph (command source, ``safety_state``,
throttled logs), as in sim_plant. Before ``~/set_home`` the winch angles are relative (encoder
counts since power-on), so the state topics are published only after homing.
"""

from __future__ import annotations

import time
from typing import Any

from geometry_msgs.msg import PointStamped
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ccpr_ros import conversions, diagnostics, markers, params, qos, wire
from ccpr_ros.core import safety
from ccpr_ros.core.can.master import cable_estimate, CanMaster
from ccpr_ros.core.can.settings import CAN_PARAMETERS, CanSettings, default_can_bus_path, \
    settings_from_params, shipped_can_defaults
from ccpr_ros.core.config import ParamSpec, Rig
from ccpr_ros.core.errors import CcprError
from ccpr_ros.core.loop_monitor import LoopMonitor
from ccpr_ros.nodes.common import LoopThread, run
from ccpr_ros.supervision import SupervisorAdapter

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


class CanDriverNode(LifecycleNode):
    """Run the CANopen master at the control rate and publish the drives' state."""

    def __init__(self, node_name: str = NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._rig: Rig = params.declare_rig(self)
        self._settings = declare_can_settings(self, self._setting_overrides())
        source = params.declare_table(self, (COMMAND_SOURCE,), {'command_source': ''},
                                      'can_driver')['command_source']
        self.realtime_priority = self._settings.realtime_priority  # run() applies it
        rig = self._rig
        self._master = self._make_master(rig, self._settings)  # checks the config, no bus yet
        master = self._master
        self._monitor = LoopMonitor(rig.control.period)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._loop: LoopThread | None = None
        self._transition_error = ''
        self._trips_seen = 0
        self._joint_pub = self.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
        self._cable_pub = self.create_publisher(JointState, 'cable_states', qos.STATE_PUB)
        self._position_pub = self.create_publisher(PointStamped, 'carrier_position',
                                                   qos.STATE_PUB)
        self._markers_pub = self.create_publisher(MarkerArray, 'markers', qos.STATE_PUB)
        # The loop topics travel as bytes (ccpr_ros.wire), as between sim_plant and the controller.
        self._joint_writer = wire.JointStateWriter(rig.joints, ('position', 'velocity', 'effort'))
        self._cable_writer = wire.JointStateWriter(rig.cables, ('position', 'velocity', 'effort'))
        self._position_writer = wire.PointStampedWriter(rig.world_frame)
        self.create_subscription(JointState, 'motor_commands', self._on_command, qos.LOOP_SUB,
                                 raw=True)
        self.create_subscription(JointTrajectory, 'winch_setpoint', self._on_setpoint,
                                 qos.LOOP_SUB, raw=True)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset_faults', self._on_reset_faults)
        self.create_service(Trigger, '~/set_home', self._on_set_home)
        topic = 'winch_setpoint' if master.uses_setpoint else 'motor_commands'
        self._safety = SupervisorAdapter(
            self, master.supervisor, topic,
            source or ('inverse_kinematics' if master.uses_setpoint else 'pd_controller'),
            enabling=self._enabling)
        self._lock = self._safety.lock  # the master and the supervisor behind one lock
        self._gate = safety.CommandGate(self._settings.command_timeout, rig.control.period)
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        self._markers_timer = self.create_timer(MARKERS_PERIOD, self._publish_markers,
                                                clock=self._steady)
        self.get_logger().info(f'{master.bus_load.describe()}; unconfigured: the configure '
                               f'transition boots the drives')

    # -- construction hooks (sim_can) -----------------------------------------------------------

    def _enabling(self) -> bool:
        """Whether the drives are being enabled (the graph then sees the plant ``waiting``)."""
        return self._master.enabling

    def _setting_overrides(self) -> dict[str, Any]:
        return {}

    def _make_master(self, rig: Rig, settings: CanSettings) -> CanMaster:
        return CanMaster(rig, settings)

    def _start_cycling(self) -> None:
        self._loop = LoopThread(self, 'can_driver SYNC loop', self._rig.control.period,
                                self._on_tick)
        self._loop.start()

    def _stop_cycling(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None

    def _stamp(self):
        """Stamp of this cycle's state messages."""
        return self.get_clock().now().to_msg()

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
                + ('' if master.offsets is not None else
                   f'; not homed: call ~/set_home with the carrier at '
                   f'{settings.home_position.tolist()} m'))
        result = self._transition('configure', configure)
        self._diagnostics.publish()
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start SYNC; ``~/enable`` is allowed from now on."""
        def activate() -> None:
            with self._lock:
                self._master.unpark()
            self._start_cycling()
        return self._transition('activate', activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Controlled stop, disable, then SYNC stops (the drives parked: no EMCY)."""
        def deactivate() -> None:
            with self._lock:
                self._master.stop_and_disable()
            deadline = time.monotonic() + DEACTIVATE_TIMEOUT
            while time.monotonic() < deadline and self._loop is not None:
                with self._lock:
                    if not self._master.enabled and not self._master.supervisor.trips \
                            or self._master.supervisor.state is safety.State.FAULTED:
                        break
                time.sleep(self._rig.control.period)
            self._stop_cycling()
            with self._lock:
                self._master.park()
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
        return self._loop is not None

    def _log(self, ok: bool, message: str) -> None:
        # rclpy wants one severity per call site
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)

    # -- inputs ---------------------------------------------------------------------------------

    def _on_command(self, data: bytes) -> wire.JointState | None:
        """Hand a valid command to the master; returns it, or None if it was not applied."""
        try:
            msg = wire.read_joint_state(data)
            u = conversions.motor_voltages(msg, self._rig.joints)
        except conversions.MessageError as exc:
            self._safety.log('warning', 'malformed', f'dropped motor_commands (never applied): '
                             f'{exc}')
            return None
        if self._master.uses_setpoint:
            return msg  # csp/csv: the drives follow winch_setpoint; the voltages are unused
        stamp = conversions.nanoseconds(msg.header.stamp)
        with self._lock:
            reason = self._gate.rejection(stamp)
            if reason is None:
                self._master.set_voltage_command(u)
        if reason is not None:
            self._safety.log('warning', 'stamp', f'ignored motor_commands: {reason}')
            return None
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

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        if request.data and not self.active:
            why = f'; {self._transition_error}' if self._transition_error else ''
            response.success = False
            response.message = (f'cannot enable: {self.get_name()} is not active (lifecycle '
                                f'state {self._state_machine.current_state[1]}): configure '
                                f'and activate it first{why}')
        else:
            with self._lock:
                response.success, response.message = self._master.request_enable(
                    bool(request.data))
        self._safety.after_tick()
        self._log(response.success, f'~/enable {bool(request.data)}: {response.message}')
        return response

    def _on_reset_faults(self, request: Trigger.Request, response: Trigger.Response
                         ) -> Trigger.Response:
        blocked = self._safety.reset_blocker()
        with self._lock:
            response.success, response.message = self._master.reset_faults(blocked)
        self._safety.after_tick()
        self._log(response.success, f'~/reset_faults: {response.message}')
        return response

    def _on_set_home(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        with self._lock:
            response.success, response.message = self._master.set_home()
        self._log(response.success, f'~/set_home: {response.message}')
        return response

    # -- the cycle ------------------------------------------------------------------------------

    def _on_tick(self) -> None:
        rig = self._rig
        with self._lock:
            feedback = self._master.cycle()
            fk = self._master.carrier_position() if feedback is not None else None
            stamp = self._stamp()
            if feedback is not None and feedback.homed:
                self._gate.published(conversions.nanoseconds(stamp))
        self._monitor.tick(time.monotonic())
        if feedback is not None and feedback.homed:
            self._joint_pub.publish(self._joint_writer.write(
                stamp, feedback.theta, feedback.theta_dot, feedback.torque))
            if self._cable_pub.get_subscription_count() > 0:  # nobody listening: skip the work
                lengths, rates, tensions = cable_estimate(feedback, rig, self._master.actuator)
                self._cable_pub.publish(self._cable_writer.write(stamp, lengths, rates,
                                                                 tensions))
            if fk is not None:
                self._position_pub.publish(self._position_writer.write(stamp, fk[0]))
        self._safety.after_tick()
        trips = len(self._master.faults)
        if trips != self._trips_seen:
            self._trips_seen = trips
            if trips:
                self._diagnostics.publish()  # at once, not at the next diagnostics period

    def _publish_markers(self) -> None:
        with self._lock:
            fk = self._master.carrier_position()
            feedback = self._master.feedback
        if fk is None or feedback is None:
            return
        _, _, tensions = cable_estimate(feedback, self._rig, self._master.actuator)
        self._markers_pub.publish(markers.rig_markers(
            self._rig, fk[0], np.nan_to_num(tensions), self.get_clock().now().to_msg()))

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
            'SDO retries': counters.sdo_retries}
        bus_values.update(diagnostics.loop_values(self._monitor.take(), self._rig.control.rate_hz))
        if self._loop is not None and self._loop.error:
            yield 'CAN bus', diagnostics.ERROR, f'SYNC loop died: {self._loop.error}', bus_values
        elif not master.booted:
            why = self._transition_error or master.boot_error or 'not configured yet'
            yield 'CAN bus', diagnostics.ERROR, f'not booted: {why}', bus_values
        elif any(t.source == 'CAN bus' for t in master.faults):
            text = '; '.join(t.describe() for t in master.faults if t.source == 'CAN bus')
            yield 'CAN bus', diagnostics.ERROR, text, bus_values
        else:
            yield 'CAN bus', diagnostics.OK, master.bus_load.describe(), bus_values
        yield from self._safety.statuses()
        if master.offsets is None:
            yield ('homing', diagnostics.WARN, 'not homed: call ~/set_home with the carrier at '
                   f'{settings.home_position.tolist()} m'
                   + (f' ({master.home_message})' if master.home_message else ''), {})
        else:
            yield 'homing', diagnostics.OK, f'homed ({settings.home_file})', {}
        now = master.clock()
        for drive in master.drives:
            faults = master.faults_of(drive)
            config = master.configs.get(drive.node_id)
            values = {'statusword': f'0x{drive.statusword:04X}',
                      'state': drive.state.value if drive.state else 'unknown',
                      'NMT state': drive.nmt_state,
                      'heartbeat age [s]': (now - drive.last_heartbeat
                                            if drive.last_heartbeat is not None else -1.0),
                      'TPDOs': drive.tpdos, 'lost TPDOs': drive.lost_tpdo,
                      'late TPDOs': drive.late_tpdo,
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
