# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""inverse_kinematics: ``carrier_setpoint`` (p, p_dot, p_ddot) -> ``winch_setpoint`` (theta refs).

Each setpoint is converted as it arrives (no timer): theta = l / R, theta_dot = J p_dot (eq. 1),
theta_ddot = J p_ddot + J_dot p_dot (:mod:`ccpr_ros.core.model.kinematics`). With elastic ropes
(``plant.model: elastic``, the physical rig) the references are shortened by the ropes' stretch
under the centred tensions of ``m (p_ddot + g e_z)``
(:func:`~ccpr_ros.core.model.statics.elastic_winch_reference`, the same closed form as the headless
studies), so the carrier rests where it is sent (the rigid inverse kinematics of the paper
leaves it up to 30 mm low where the ropes are nearly horizontal). The output keeps the
input's stamp, so the age of a reference can be traced from the trajectory generator onwards.
A setpoint with the wrong joint, frame or a non-finite value is dropped and counted; one outside
the safety envelope (:class:`~ccpr_ros.core.safety.envelope.Envelope`) or faster than
``safety.max_speed`` is refused and the last good position is held (published with zero rate,
stamped like the refused input, so the controller neither goes stale nor follows it). So is
one that jumps from the last good one further than ``safety.max_speed`` allows in the time
between their stamps (:class:`~ccpr_ros.core.safety.continuity.StepLimit`), unless it restarts at
the measured carrier (``carrier_position``, the trajectory generator's hold and restart). Refusals
are logged at most once a second per cause and shown on ``/diagnostics``.

Both inputs come from their one legitimate publisher only (:mod:`ccpr_ros.ros.source_guard`:
``carrier_setpoint`` from trajectory_generator, ``carrier_position`` from the plant); any other
publisher is ignored and named.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from rclpy.node import Node
from geometry_msgs.msg import PointStamped
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from ccpr_ros.ros import conversions, diagnostics, params, qos, wire
from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.safety.continuity import carrier_step, StepLimit
from ccpr_ros.core.safety.envelope import Envelope
from ccpr_ros.core.model.statics import elastic_winch_reference
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.core.rig.memory import release_library_pages
from ccpr_ros.nodes.common import run
from ccpr_ros.ros.source_guard import SourceGuard
from ccpr_ros.ros.supervision import ThrottledLog

NAME = 'inverse_kinematics'


class InverseKinematicsNode(Node):
    """Map the carrier reference to winch references, one message in, one message out."""

    def __init__(self, sources: Mapping[str, Sequence[str] | str] | None = None,
                 **kwargs: Any) -> None:
        """:param sources: who may publish the inputs, for tests (``SourceGuard``); default
        the graph table."""
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self, NAME)
        params.declare_node_settings(self, NAME)
        self._monitor = LoopMonitor(self._rig.control.period)
        self._dropped = 0
        self._last_error = ''
        self._envelope = Envelope(self._rig)
        self._elastic = self._rig.plant.model == 'elastic'
        self._max_speed = self._rig.safety.max_speed
        self._held = None  # the last good winch angles [rad]
        self._steps = StepLimit.from_rig(self._rig)
        self._last_good: tuple[np.ndarray, int] | None = None  # (p [m], stamp [ns])
        self._measured: tuple[np.ndarray, int] | None = None  # carrier_position (p, stamp)
        self._log = ThrottledLog(self.get_logger())
        # Both loop topics travel as bytes (ccpr_ros.ros.wire): cheaper than rclpy's conversion.
        self._writer = wire.JointTrajectoryWriter(self._rig.joints)
        self._pub = self.create_publisher(JointTrajectory, 'winch_setpoint', qos.COMMAND_PUB)
        self.sources = SourceGuard(self, sources)
        self.sources.subscribe(MultiDOFJointTrajectory, 'carrier_setpoint', self._on_setpoint,
                               qos.LOOP_SUB, raw=True)
        self.sources.subscribe(PointStamped, 'carrier_position', self._on_position,
                               qos.LOOP_SUB, raw=True)
        self._diagnostics = diagnostics.DiagnosticsPublisher(self, self._statuses)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self._elastic:  # load the compiled statics now, not in the first 500 Hz tick
            centre = np.array([self._rig.box[0] / 2, self._rig.box[1] / 2, -self._rig.box[2] / 2])
            elastic_winch_reference(centre, np.zeros(3), np.zeros(3), self._rig)
        release_library_pages('libllvmlite')  # ~65 MB of LLVM pages only the loading touched

    def _on_setpoint(self, data: bytes) -> None:
        try:
            msg = wire.read_multi_dof_joint_trajectory(data)
            p, v, a = conversions.carrier_setpoint_from_msg(msg, self._rig.world_frame)
        except conversions.MessageError as exc:
            self._refuse('malformed', f'dropped carrier_setpoint: {exc}')
            return
        reason = self._envelope.violation(p)
        speed = float(np.sqrt(v @ v))
        if reason is None and not speed <= self._max_speed:
            reason = f'speed {speed:.4g} m/s exceeds safety.max_speed = {self._max_speed:g} m/s'
        cause = 'outside the envelope'
        stamp = conversions.nanoseconds(msg.header.stamp)
        if reason is None:
            reason = self._jump(p, stamp)
            cause = 'jump'
        if reason is not None:
            self._refuse(cause, f'refused carrier_setpoint '
                         f'{np.round(p, 4).tolist()} m, holding the last good one: {reason}')
            if self._held is not None:
                zero = np.zeros(len(self._held))
                self._pub.publish(self._writer.write(msg.header.stamp, self._held, zero, zero))
            return
        if self._elastic:
            reference = elastic_winch_reference(p, v, a, self._rig)
        else:
            reference = kinematics.winch_reference(p, v, a, self._rig)
        self._held = reference[0]
        self._last_good = (p, stamp)
        self._pub.publish(self._writer.write(msg.header.stamp, *reference))
        self._monitor.tick(self.get_clock().now().nanoseconds * 1e-9)

    def _jump(self, p: np.ndarray, stamp: int) -> str | None:
        """Why ``p`` stamped ``stamp`` [ns] jumps too far from the last good set-point (and
        from the measured carrier), or None."""
        if self._last_good is None:
            return None
        last, last_stamp = self._last_good
        measured = None if self._measured is None else self._measured[0]
        return self._steps.rejection(
            carrier_step(p, last), (stamp - last_stamp) * 1e-9,
            None if measured is None else carrier_step(p, measured),
            0.0 if measured is None else (stamp - self._measured[1]) * 1e-9)

    def _on_position(self, data: bytes) -> None:
        try:
            msg = wire.read_point_stamped(data)
        except conversions.MessageError:
            return
        p = conversions.vector(msg.point)
        if msg.header.frame_id == self._rig.world_frame and np.all(np.isfinite(p)):
            self._measured = (p, conversions.nanoseconds(msg.header.stamp))

    def _refuse(self, cause: str, text: str) -> None:
        self._dropped += 1
        self._last_error = text
        self._log('warning', cause, text)

    def _on_set_parameters(self, parameters):
        try:
            self._rig = params.live_rig_update(self._rig, parameters)
        except ConfigError as exc:
            return params.refuse(str(exc))
        return params.accept()

    def _statuses(self):
        stats = self._monitor.take()
        level = diagnostics.OK
        message = 'ok' if stats.count else 'no carrier_setpoint'
        values = diagnostics.loop_values(stats, self._rig.control.rate_hz)
        if self._last_error:
            values['last refusal'] = self._last_error
        values['dropped setpoints'] = self._dropped
        for cause, count in sorted(self._log.counts.items()):
            values[f'refused: {cause}'] = count
        refused = self._log.take_recent()
        if refused:
            level = diagnostics.WARN
            message = f'refused since the last report: {refused}'
        yield 'setpoints', level, message, values
        yield from self.sources.statuses()


def main(args: list[str] | None = None) -> int:
    """Console script ``inverse_kinematics``."""
    return run(NAME, InverseKinematicsNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
