# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The graph side of a plant node, shared by sim_plant, sim_can and can_driver.

The three plant nodes are drop-in replacements for one another, so what the graph sees of them
is one :class:`PlantFace`; each node only wires its own model (the simulated plant, the CANopen
master) to it:

* out: ``joint_states`` (winch theta [rad], theta_dot [rad/s], effort = drum torque [N m]),
  ``cable_states`` (rope length [m], rate [m/s], effort = tension [N]; built only while someone
  subscribes), ``carrier_position``, ``markers`` (sensor_msgs/JointState,
  geometry_msgs/PointStamped, visualization_msgs/MarkerArray;
  :data:`~ccpr_ros.ros.qos.STATE_PUB`), ``/tf`` (``world -> carrier``, rate-limited) and
  ``/tf_static`` (:class:`~ccpr_ros.ros.tf.RigTf`),
  ``/clock`` before each state when the node runs the graph's time
  (:data:`~ccpr_ros.ros.qos.CLOCK_PUB`), ``/diagnostics``
  (:class:`~ccpr_ros.ros.diagnostics.DiagnosticsPublisher`) and ``safety_state``
  (:class:`~ccpr_ros.ros.supervision.SupervisorAdapter`, which also enforces the one command
  source);
* in: ``motor_commands`` (sensor_msgs/JointState, effort = PD voltage u [V];
  :data:`~ccpr_ros.ros.qos.LOOP_SUB`, raw CDR read by :mod:`ccpr_ros.ros.wire`), checked by
  :meth:`PlantFace.read_command` (names, lengths, finite) and :meth:`PlantFace.admits` (the stamp
  answers a state this plant published, :class:`~ccpr_ros.core.safety.checks.CommandGate`),
  from the command source only (:mod:`ccpr_ros.ros.source_guard`);
  optionally ``disturbance`` (geometry_msgs/WrenchStamped, the simulated plants);
* services ``~/enable`` (std_srvs/SetBool) and ``~/reset_faults`` (std_srvs/Trigger), each
  calling the node's action under the supervisor's lock and logging the answer.

The loop topics travel as bytes written in place (:mod:`ccpr_ros.ros.wire`): rclpy's message
conversion costs more than a plant step, so :meth:`PlantFace.publish_state` allocates nothing
beyond the serialized messages themselves.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.safety import checks
from ccpr_ros.core.safety.supervisor import SafetySupervisor
from ccpr_ros.ros import conversions, diagnostics, markers, qos, wire
from ccpr_ros.ros.source_guard import SourceGuard
from ccpr_ros.ros.supervision import log_result, SupervisorAdapter
from ccpr_ros.ros.tf import RigTf

COMMAND_TOPIC = 'motor_commands'
_STATE_FIELDS = ('position', 'velocity', 'effort')

#: ``(lengths [m], rates [m/s], tensions [N])`` of the four ropes
CableReadout = tuple[np.ndarray, np.ndarray, np.ndarray]


class PlantFace:
    """Create a plant node's topics and services and publish its state (module docstring).

    :param node: the plant node.
    :param supervisor: the safety supervisor every command and state passes through.
    :param command_source: the one node allowed to publish ``supervised_topic`` (relative to
        the namespace, or absolute).
    :param command_timeout: [s] how old a state a command may answer.
    :param on_command: the ``motor_commands`` callback, given the serialized message; it reads
        it with :meth:`read_command` (a plain callable so that it can be timed where it runs).
    :param enable: ``~/enable``'s action, ``enable(on) -> (success, message)``, called under
        :attr:`lock`.
    :param reset_faults: ``~/reset_faults``' action, ``reset_faults(blocker) -> (success,
        message)`` with what blocks a reset (a foreign command publisher) or None, under
        :attr:`lock`.
    :param cable_readout: the rope readout of the ``sample`` given to :meth:`publish_state`,
        called only while ``cable_states`` has a subscriber.
    :param statuses: the node's ``/diagnostics`` collector
        (:data:`~ccpr_ros.ros.diagnostics.StatusTuple`).
    :param markers_period: [s] of steady time between two calls of ``on_markers``, which
        publishes with :meth:`publish_markers`.
    :param tf_rate_hz: most ``world -> carrier`` transforms per second (0: every state).
    :param clock: publish ``/clock`` before each state (the node runs the graph's time).
    :param supervised_topic: the command topic whose publishers the supervisor checks
        (can_driver in csp and csv: ``winch_setpoint``).
    :param enabling: whether the drives are being enabled (the graph then sees ``waiting``).
    :param hardware_id: the ``hardware_id`` of the node's statuses that name none themselves.
    """

    def __init__(self, node: Node, rig: Rig, supervisor: SafetySupervisor, *,
                 command_source: str, command_timeout: float,
                 on_command: Callable[[bytes], Any],
                 enable: Callable[[bool], tuple[bool, str]],
                 reset_faults: Callable[[str | None], tuple[bool, str]],
                 cable_readout: Callable[[Any], CableReadout],
                 statuses: Callable[[], Iterable[diagnostics.StatusTuple]],
                 markers_period: float, on_markers: Callable[[], None],
                 tf_rate_hz: float, clock: bool = False,
                 supervised_topic: str = COMMAND_TOPIC,
                 enabling: Callable[[], bool] | None = None,
                 hardware_id: str | None = None) -> None:
        self._node, self._rig = node, rig
        self._joints = rig.joints
        self._enable, self._reset_faults = enable, reset_faults
        self._cable_readout = cable_readout
        self._joint_pub = node.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
        self._cable_pub = node.create_publisher(JointState, 'cable_states', qos.STATE_PUB)
        self._position_pub = node.create_publisher(PointStamped, 'carrier_position',
                                                   qos.STATE_PUB)
        self._markers_pub = node.create_publisher(MarkerArray, 'markers', qos.STATE_PUB)
        # world -> carrier (the plant's carrier, or the drives' forward kinematics) at
        # tf_rate_hz of the state stamps, and the static camera mount once (transient local)
        self.tf = RigTf(node, rig, rate_hz=tf_rate_hz)
        self._clock_pub = (node.create_publisher(ClockMsg, '/clock', qos.CLOCK_PUB)
                           if clock else None)
        #: whether the node publishes ``/clock`` (it runs the graph's time)
        self.publishes_clock = clock
        self._joint_writer = wire.JointStateWriter(rig.joints, _STATE_FIELDS)
        self._cable_writer = wire.JointStateWriter(rig.cables, _STATE_FIELDS)
        self._position_writer = wire.PointStampedWriter(rig.world_frame)
        #: the serialized ``joint_states`` and ``carrier_position`` (None: not sent) last sent
        self.sent_joint: bytes | None = None
        self.sent_position: bytes | None = None
        # only the command source's messages reach on_command (source_guard); the supervisor
        # also trips on any other publisher of the command topic (stricter: the plant's input)
        self.sources = SourceGuard(node, {COMMAND_TOPIC: command_source})
        self.command_subscription = self.sources.subscribe(
            JointState, COMMAND_TOPIC, on_command, qos.LOOP_SUB, raw=True)
        self._disturbance_subscription = None
        self.disturbance = np.zeros(3)  # [N] the held force from the disturbance topic
        node.create_service(SetBool, '~/enable', self._on_enable)
        node.create_service(Trigger, '~/reset_faults', self._on_reset_faults)
        self.safety = SupervisorAdapter(node, supervisor, supervised_topic, command_source,
                                        enabling=enabling)
        self.safety.sources = self.sources
        self.lock = self.safety.lock
        self.gate = checks.CommandGate(command_timeout, rig.control.period)
        self._markers_timer = node.create_timer(markers_period, on_markers,
                                                clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics = diagnostics.DiagnosticsPublisher(node, statuses,
                                                            hardware_id=hardware_id)

    # -- in -------------------------------------------------------------------------------------

    def read_command(self, data: bytes) -> tuple[wire.JointState, np.ndarray] | None:
        """The ``motor_commands`` message and its voltages u [V] in joint order, or None (logged,
        throttled) if it is malformed (names, lengths, not finite)."""
        try:
            msg = wire.read_joint_state(data)
            u = conversions.motor_voltages(msg, self._joints)
        except conversions.MessageError as exc:
            self.safety.log('warning', 'malformed', f'dropped {COMMAND_TOPIC} (never applied): '
                            f'{exc}')
            return None
        return msg, u

    def admits(self, stamp_ns: int) -> bool:
        """Whether a command stamped ``stamp_ns`` answers a state this plant published within
        the command timeout; a refusal is logged (throttled). Call it under :attr:`lock` and
        apply the command under the same hold."""
        reason = self.gate.rejection(stamp_ns)
        if reason is None:
            return True
        self.safety.log('warning', 'stamp', f'ignored {COMMAND_TOPIC}: {reason}')
        return False

    def subscribe_disturbance(self, on_force: Callable[[np.ndarray], None]) -> None:
        """Take ``disturbance`` (geometry_msgs/WrenchStamped in the world frame): a force within
        ``safety.max_disturbance`` is held in :attr:`disturbance` and handed to ``on_force``;
        anything else is refused (logged, throttled), keeping the force held."""
        def on_disturbance(msg: WrenchStamped) -> None:
            try:
                force = conversions.disturbance_force(msg, self._rig.world_frame)
            except conversions.MessageError as exc:
                self.safety.log('warning', 'disturbance', f'ignored {exc}')
                return
            reason = checks.disturbance_rejection(force, self._rig)
            if reason is not None:
                self.safety.log('warning', 'disturbance', f'refused disturbance, keeping '
                                f'{self.disturbance.tolist()} N: {reason}')
                return
            self.disturbance = force
            on_force(force)
        self._disturbance_subscription = self._node.create_subscription(
            WrenchStamped, 'disturbance', on_disturbance, qos.STATE_SUB)

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        with self.lock:
            response.success, response.message = self._enable(bool(request.data))
        self.safety.after_tick()
        log_result(self._node.get_logger(), response.success,
                   f'~/enable {bool(request.data)}: {response.message}')
        return response

    def _on_reset_faults(self, request: Trigger.Request, response: Trigger.Response
                         ) -> Trigger.Response:
        blocked = self.safety.reset_blocker()
        with self.lock:
            response.success, response.message = self._reset_faults(blocked)
        self.safety.after_tick()
        log_result(self._node.get_logger(), response.success,
                   f'~/reset_faults: {response.message}')
        return response

    # -- out ------------------------------------------------------------------------------------

    def publish_clock(self, stamp) -> None:
        """``/clock`` at ``stamp`` (nothing unless the node runs the graph's time)."""
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp))

    def publish_state(self, stamp, theta: np.ndarray, theta_dot: np.ndarray,
                      effort: np.ndarray, position: np.ndarray | None, sample: Any) -> None:
        """One state: ``/clock`` (if published) first, then the state at that time.

        :param stamp: ``builtin_interfaces/Time`` of the state.
        :param theta: [rad], ``theta_dot`` [rad/s], ``effort`` drum torque [N m], per winch.
        :param position: [m] the carrier, or None (unknown: no ``carrier_position``, no tf).
        :param sample: what ``cable_readout`` reads, if anyone listens to ``cable_states``.
        """
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp))
        joint = self.sent_joint = self._joint_writer.write(stamp, theta, theta_dot, effort)
        self._joint_pub.publish(joint)
        if self._cable_pub.get_subscription_count() > 0:  # 2 us to ask, ~60 us to build and send
            lengths, rates, tensions = self._cable_readout(sample)
            self._cable_pub.publish(self._cable_writer.write(stamp, lengths, rates, tensions))
        if position is None:
            self.sent_position = None
            return
        self.sent_position = self._position_writer.write(stamp, position)
        self._position_pub.publish(self.sent_position)
        self.tf.carrier(stamp, position)

    def resend_state(self) -> None:
        """Send the last ``joint_states`` and ``carrier_position`` again as they were (a lost
        sample in lockstep); nothing before the first state."""
        if self.sent_joint is not None:
            self._joint_pub.publish(self.sent_joint)
        if self.sent_position is not None:
            self._position_pub.publish(self.sent_position)

    def publish_markers(self, position: np.ndarray, tensions: np.ndarray, stamp) -> None:
        """The rig for viewers: anchors, ropes coloured by tension [N], the carrier [m]."""
        self._markers_pub.publish(markers.rig_markers(self._rig, position, tensions, stamp))


__all__ = ['COMMAND_TOPIC', 'CableReadout', 'PlantFace']
