# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""can_driver: the four Heinzmann drives on CAN (CANopen, CiA 402), a drop-in for sim_plant.

Same topics, types, QoS and services as sim_plant: ``motor_commands`` in (effort = PD voltage
u [V]); ``joint_states`` (winch theta [rad], theta_dot [rad/s], effort = drum torque [N m]),
``cable_states`` and ``carrier_position`` (forward kinematics) out; ``~/enable``
(std_srvs/SetBool), ``~/reset_faults`` (std_srvs/Trigger), plus ``~/set_home``
(std_srvs/Trigger) and ``/diagnostics``. In ``can.mode`` csp and csv the drives close the loop
themselves from ``winch_setpoint`` (trajectory_msgs/JointTrajectory).

All protocol logic is :class:`ccpr_ros.core.can.master.CanMaster`; this node declares the
parameters (``config/ccpr.yaml`` for the rig, ``config/can_bus.yaml`` for the bus: both are
defaults, a ``--params-file`` overrides them), converts messages and calls
:meth:`~ccpr_ros.core.can.master.CanMaster.cycle` from a steady-clock timer every control period.
The drives boot once in the constructor (blocking, before spinning).

Before ``~/set_home`` the winch angles are relative (encoder counts since power-on), so
``joint_states``, ``cable_states`` and ``carrier_position`` are published only after homing: the
controller never sees a relative angle. Enabling without a home is refused.
"""

from __future__ import annotations

import time
from typing import Any

from geometry_msgs.msg import PointStamped
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ccpr_ros import conversions, diagnostics, markers, params, qos, wire
from ccpr_ros.core.can.master import cable_estimate, CanMaster
from ccpr_ros.core.can.settings import (CAN_PARAMETERS, CanSettings, default_can_bus_path,
                                        settings_from_params)
from ccpr_ros.core.config import read_parameter_file, Rig
from ccpr_ros.core.errors import ConfigError, DriveError
from ccpr_ros.core.loop_monitor import LoopMonitor
from ccpr_ros.nodes.common import run

NAME = 'can_driver'
MARKERS_PERIOD = 0.1  # [s] markers are for viewers only


def declare_can_settings(node: Node, overrides: dict[str, Any] | None = None) -> CanSettings:
    """Declare every ``can.*`` key (read-only, defaults from the shipped can_bus.yaml).

    :param overrides: values that replace the declared ones (sim_can: virtual bus).
    :raises ConfigError: naming the bad key.
    """
    defaults = read_parameter_file(default_can_bus_path())
    values = {}
    for spec in CAN_PARAMETERS:
        default = defaults[spec.key]
        if spec.kind == 'float':
            default = float(default)
        elif spec.kind == 'float_list':
            default = [float(v) for v in default]
        desc = ParameterDescriptor(description=spec.description, read_only=True)
        try:
            value = params.python_value(node.declare_parameter(spec.key, default, desc).value)
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ConfigError(f'{spec.key} must be of type {spec.kind} like the default '
                              f'{default!r}: {exc}') from None
        values[spec.key] = value
    values.update(overrides or {})
    return settings_from_params(values)


class CanDriverNode(Node):
    """Run the CANopen master at the control rate and publish the drives' state."""

    def __init__(self, node_name: str = NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._rig: Rig = params.declare_rig(self)
        self._settings = declare_can_settings(self, self._setting_overrides())
        self.realtime_priority = self._settings.realtime_priority  # run() applies it
        rig = self._rig
        self._master = self._make_master(rig, self._settings)
        log = self.get_logger()
        log.info(self._master.bus_load.describe())
        self._monitor = LoopMonitor(rig.control.period)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._dropped = 0
        self._last_drop = ''
        self._reported: set[tuple] = set()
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
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        try:
            self._master.boot()
            log.info(f'{len(self._settings.node_ids)} drives booted on '
                     f'{self._settings.interface}:{self._settings.channel}, mode '
                     f'{self._settings.mode.name}'
                     + ('' if self._master.offsets is not None else
                        '; not homed: call ~/set_home with the carrier at '
                        f'{self._settings.home_position.tolist()} m'))
        except DriveError as exc:
            log.error(f'boot failed, nothing will enable: {exc}')
        self._after_boot()
        self._timer = self._make_cycle_timer()
        self._markers_timer = self.create_timer(MARKERS_PERIOD, self._publish_markers,
                                                clock=self._steady)

    # -- construction hooks (sim_can) -----------------------------------------------------------

    def _setting_overrides(self) -> dict[str, Any]:
        return {}

    def _make_master(self, rig: Rig, settings: CanSettings) -> CanMaster:
        master = CanMaster(rig, settings)
        master.bus  # open now: a missing or down interface refuses the start, saying which
        return master

    def _after_boot(self) -> None:
        pass

    def _make_cycle_timer(self):
        return self.create_timer(self._rig.control.period, self._on_tick, clock=self._steady)

    def _stamp(self):
        """Stamp of this cycle's state messages."""
        return self.get_clock().now().to_msg()

    # -- inputs ---------------------------------------------------------------------------------

    def _on_command(self, data: bytes) -> wire.JointState | None:
        """Hand a valid command to the master; returns it, or None if it was dropped."""
        try:
            msg = wire.read_joint_state(data)
            u = conversions.motor_voltages(msg, self._rig.joints)
        except conversions.MessageError as exc:
            self._drop(exc)
            return None
        self._master.set_voltage_command(u)
        return msg

    def _on_setpoint(self, data: bytes) -> None:
        try:
            theta, theta_dot, _ = conversions.winch_setpoint_from_msg(
                wire.read_joint_trajectory(data), self._rig.joints)
        except conversions.MessageError as exc:
            self._drop(exc)
            return
        self._master.set_setpoint(theta, theta_dot)

    def _log(self, ok: bool, message: str) -> None:
        # rclpy wants one severity per call site
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)

    def _drop(self, exc: Exception) -> None:
        self._dropped += 1
        self._last_drop = str(exc)
        self.get_logger().warning(f'dropped a command (never applied): {exc}',
                                  throttle_duration_sec=1.0)

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        response.success, response.message = self._master.request_enable(bool(request.data))
        self._log(response.success, response.message)
        return response

    def _on_reset_faults(self, request: Trigger.Request, response: Trigger.Response
                         ) -> Trigger.Response:
        response.success, response.message = self._master.reset_faults()
        self._reported.clear()
        self._dropped = 0
        self.get_logger().info(response.message)
        return response

    def _on_set_home(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        response.success, response.message = self._master.set_home()
        self._log(response.success, response.message)
        return response

    # -- the cycle ------------------------------------------------------------------------------

    def _on_tick(self) -> None:
        feedback = self._master.cycle()
        self._monitor.tick(time.monotonic())
        self._report_faults()
        if feedback is None or not feedback.homed:
            return
        rig = self._rig
        stamp = self._stamp()
        self._joint_pub.publish(self._joint_writer.write(stamp, feedback.theta,
                                                         feedback.theta_dot, feedback.torque))
        if self._cable_pub.get_subscription_count() > 0:  # nobody listening: skip the work
            lengths, rates, tensions = cable_estimate(feedback, rig)
            self._cable_pub.publish(self._cable_writer.write(stamp, lengths, rates, tensions))
        fk = self._master.carrier_position()
        if fk is not None:
            self._position_pub.publish(self._position_writer.write(stamp, fk[0]))

    def _report_faults(self) -> None:
        new = [f for f in self._master.faults
               if (f.node_id, f.cause) not in self._reported]
        if not new:
            return
        for fault in new:
            self._reported.add((fault.node_id, fault.cause))
            self.get_logger().error(f'quick stop of all drives: {fault.describe()}')
        self._diagnostics.publish()  # at once, not at the next diagnostics period

    def _publish_markers(self) -> None:
        fk = self._master.carrier_position()
        feedback = self._master.feedback
        if fk is None or feedback is None:
            return
        _, _, tensions = cable_estimate(feedback, self._rig)
        self._markers_pub.publish(markers.rig_markers(
            self._rig, fk[0], np.nan_to_num(tensions), self.get_clock().now().to_msg()))

    # -- diagnostics ----------------------------------------------------------------------------

    def _statuses(self):
        master, settings = self._master, self._settings
        counters = master.counters
        bus_values = {
            'interface': settings.interface, 'channel': settings.channel,
            'bitrate [bit/s]': settings.bitrate, 'mode': settings.mode.name,
            'bus load worst case': master.bus_load.worst_case,
            'bus load nominal': master.bus_load.nominal, 'syncs': counters.syncs,
            'frames in': counters.frames_in, 'frames out': counters.frames_out,
            'ignored malformed frames': counters.malformed,
            'ignored unknown ids': counters.unknown, 'bus errors': counters.bus_errors,
            'dropped commands': self._dropped}
        bus_values.update(diagnostics.loop_values(self._monitor.take(), self._rig.control.rate_hz))
        if not master.booted:
            yield ('CAN bus', diagnostics.ERROR, f'not booted: {master.boot_error}', bus_values)
        elif any(f.node_id is None for f in master.faults):
            text = '; '.join(f.describe() for f in master.faults if f.node_id is None)
            yield 'CAN bus', diagnostics.ERROR, text, bus_values
        else:
            yield 'CAN bus', diagnostics.OK, master.bus_load.describe(), bus_values
        if master.faults:
            yield ('safety', diagnostics.ERROR, 'quick stop, latched until ~/reset_faults: '
                   + '; '.join(f.describe() for f in master.faults), {})
        elif master.offsets is None:
            yield ('safety', diagnostics.WARN, 'not homed: call ~/set_home with the carrier at '
                   f'{settings.home_position.tolist()} m', {})
        else:
            yield ('safety', diagnostics.OK,
                   'enabled' if master.enabled else f'ready ({master.goal.value})', {})
        now = master.clock()
        for drive in master.drives:
            faults = [f for f in master.faults if f.node_id == drive.node_id]
            values = {'statusword': f'0x{drive.statusword:04X}',
                      'state': drive.state.value if drive.state else 'unknown',
                      'NMT state': drive.nmt_state,
                      'heartbeat age [s]': (now - drive.last_heartbeat
                                            if drive.last_heartbeat is not None else -1.0),
                      'TPDOs': drive.tpdos, 'lost TPDOs': drive.lost_tpdo,
                      'late TPDOs': drive.late_tpdo,
                      'EMCY': ', '.join(f'0x{c:04X} {t}' for c, t in drive.emcy[-3:])}
            name = f'drive {drive.node_id} ({drive.joint})'
            device = f'CANopen node {drive.node_id} on {settings.channel}'  # hardware_id
            if faults:
                yield (name, diagnostics.ERROR, '; '.join(f.describe() for f in faults), values,
                       device)
            else:
                yield name, diagnostics.OK, values['state'], values, device

    def destroy_node(self) -> None:
        """Quick-stop and disable the drives before the node goes."""
        try:
            self._master.shutdown()
        finally:
            super().destroy_node()


NODE_CLASS = CanDriverNode


def main(args: list[str] | None = None) -> int:
    """Console script ``can_driver``."""
    return run(NAME, CanDriverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
