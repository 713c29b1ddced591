# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""look_at: aim a camera on a pan-tilt head at ``camera_target`` from where the carrier is.

Inputs: ``camera_target`` (geometry_msgs/PointStamped in ``world``: the subject) and
``carrier_position``. Outputs, at ``rate_hz`` while there is a target: ``camera_head``
(sensor_msgs/JointState ``camera_pan``, ``camera_tilt`` [rad], within the head's limits) and the
camera frame ``camera_mount -> camera`` on ``/tf`` (:mod:`ccpr_ros.core.model.frames`). A target in
another frame or not finite is refused with an error and the last one kept. The carrier comes
from the plant only (:mod:`ccpr_ros.ros.source_guard`): any other publisher of
``carrier_position`` is ignored and named.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ccpr_ros.ros import conversions, params, qos, wire
from ccpr_ros.core.model import frames
from ccpr_ros.ros.node_settings import check_node_params
from ccpr_ros.ros.source_guard import SourceGuard
from ccpr_ros.nodes.common import run
from ccpr_ros.ros.tf import RigTf

NAME = 'look_at'


class LookAtNode(Node):
    """``camera_target`` + ``carrier_position`` -> ``camera_head`` and the camera in TF."""

    def __init__(self, sources: Mapping[str, Sequence[str] | str] | None = None,
                 **kwargs: Any) -> None:
        """:param sources: who may publish ``carrier_position``, for tests (``SourceGuard``);
        default the graph table."""
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self)
        settings = check_node_params(NAME, params.declare_node_settings(self, NAME))
        self._period_ns = int(1e9 / settings['rate_hz'])
        self._target: np.ndarray | None = None
        self._last_ns: int | None = None
        self.aim: frames.Aim | None = None
        self._head_pub = self.create_publisher(JointState, 'camera_head', qos.STATE_PUB)
        self._tf = RigTf(self, self._rig, static=False)
        self.create_subscription(PointStamped, 'camera_target', self._on_target, qos.GOAL_SUB)
        self.sources = SourceGuard(self, sources)
        self.sources.subscribe(PointStamped, 'carrier_position', self._on_position,
                               qos.LOOP_SUB, raw=True)

    def _on_target(self, msg: PointStamped) -> None:
        p = conversions.vector(msg.point)
        if msg.header.frame_id != self._rig.world_frame or not np.all(np.isfinite(p)):
            self.get_logger().error(
                f'camera_target {p.tolist()} in frame {msg.header.frame_id!r} refused: it must '
                f'be finite and in {self._rig.world_frame!r}; keeping the last target')
            return
        self._target = p
        self._last_ns = None  # aim at the new subject with the next carrier position

    def _on_position(self, data: bytes) -> None:
        if self._target is None:
            return
        try:
            msg = wire.read_point_stamped(data)
        except conversions.MessageError:
            return
        ns = conversions.nanoseconds(msg.header.stamp)
        if self._last_ns is not None and ns - self._last_ns < self._period_ns:
            return
        carrier = conversions.vector(msg.point)
        if not np.all(np.isfinite(carrier)):
            return
        self._last_ns = ns
        self.aim = frames.look_at(carrier, self._target, self._rig)
        stamp = Time(sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec)
        self._head_pub.publish(conversions.joint_state_msg(
            [frames.PAN_JOINT, frames.TILT_JOINT], stamp,
            position=np.array([self.aim.pan, self.aim.tilt])))
        self._tf.send(stamp, [frames.camera_transform(self.aim.pan, self.aim.tilt, self._rig)])


def main(args: list[str] | None = None) -> int:
    """Console script ``look_at``."""
    return run(NAME, LookAtNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
