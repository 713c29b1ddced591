# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""TF for the rig: ``/tf`` and ``/tf_static`` as tf2 publishes them (tf2_msgs/TFMessage).

The transforms come from :mod:`ccpr_ros.core.model.frames`. QoS as tf2_ros's broadcasters: ``/tf``
reliable, volatile, depth 100; ``/tf_static`` reliable, **transient local**, depth 1, one
message holding every static transform, so a viewer that starts later still gets the mount.
The topics are absolute (``/tf``), as tf2 expects, whatever the node's namespace.

For the plant nodes (sim_plant: the plant's carrier; can_driver: forward kinematics), the hook
is one object and one call per tick::

    self._tf = RigTf(self, self._rig, rate_hz=...)        # in __init__: sends the static mount
    self._tf.carrier(stamp, position)                        # every tick (rate-limited inside)
"""

from __future__ import annotations

from typing import Iterable

from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from ccpr_ros.core.model import frames
from ccpr_ros.core.rig.config import Rig

TF_TOPIC, TF_STATIC_TOPIC = '/tf', '/tf_static'
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def transform_msg(transform: frames.Transform, stamp: Time) -> TransformStamped:
    """A core :class:`~ccpr_ros.core.model.frames.Transform` as ``geometry_msgs/TransformStamped``."""
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = transform.parent
    msg.child_frame_id = transform.child
    t, q = transform.translation, transform.rotation
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        float(t[0]), float(t[1]), float(t[2]))
    (msg.transform.rotation.x, msg.transform.rotation.y, msg.transform.rotation.z,
     msg.transform.rotation.w) = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    return msg


class RigTf:
    """Publishes the rig's transforms from a node (module docstring).

    :param rate_hz: most ``world -> carrier`` messages per second (0: every call).
    :param static: send ``carrier -> camera_mount`` on ``/tf_static`` now.
    """

    def __init__(self, node: Node, rig: Rig, rate_hz: float = 0.0, static: bool = True) -> None:
        self._node, self._rig = node, rig
        self._pub = node.create_publisher(TFMessage, TF_TOPIC, TF_QOS)
        self._period_ns = int(1e9 / rate_hz) if rate_hz > 0.0 else 0
        self._last_ns: int | None = None
        self._static_pub = None
        if static:
            self._static_pub = node.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_QOS)
            self.send_static(node.get_clock().now().to_msg())

    def send_static(self, stamp: Time) -> None:
        """(Re)send the static transforms (the camera mount)."""
        self._static_pub.publish(TFMessage(
            transforms=[transform_msg(frames.mount_transform(self._rig), stamp)]))

    def carrier(self, stamp: Time, position) -> bool:
        """Send ``world -> carrier`` unless the last one is less than a period old; returns
        whether it went out."""
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        if self._period_ns and self._last_ns is not None and ns - self._last_ns < self._period_ns:
            return False
        self._last_ns = ns
        self.send(stamp, [frames.carrier_transform(position, self._rig)])
        return True

    def send(self, stamp: Time, transforms: Iterable[frames.Transform]) -> None:
        """Send dynamic transforms on ``/tf``."""
        self._pub.publish(TFMessage(transforms=[transform_msg(t, stamp) for t in transforms]))


__all__ = ['RigTf', 'TF_QOS', 'TF_STATIC_QOS', 'transform_msg']
