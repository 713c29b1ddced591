# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""teleop_joy: a gamepad (``sensor_msgs/Joy``) flies the carrier through ``cmd_vel``.

Each ``joy`` message becomes one ``cmd_vel`` (geometry_msgs/TwistStamped, frame ``frame_id``,
``linear`` = ``scale * axes`` in m/s) while the dead-man button is held. When it is let go one
zero command goes out, so the carrier stops at once; nothing is sent while it stays released,
and the trajectory generator's own dead-man timeout stops a carrier whose commands stop coming
(a gamepad unplugged, this node killed). Settings (``/**/teleop_joy`` in ccpr.yaml): ``axes``
(which Joy axis drives x, y, z; -1 = none), ``scale`` (speed at full stick, negative flips),
``deadman_button`` (-1: none), ``frame_id``.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import Joy

from ccpr_ros.ros import params, qos
from ccpr_ros.ros.node_settings import teleop_joy_settings
from ccpr_ros.nodes.common import run

NAME = 'teleop_joy'


class TeleopJoyNode(Node):
    """``joy`` -> ``cmd_vel``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        self._settings = teleop_joy_settings(params.declare_node_settings(self, NAME))
        self._pub = self.create_publisher(TwistStamped, 'cmd_vel', qos.COMMAND_PUB)
        self.create_subscription(Joy, 'joy', self._on_joy, qos.GOAL_SUB)
        self._moving = False
        self._warned = False
        s = self._settings
        self.get_logger().info(f'joy axes {list(s.axes)} x {s.scale.tolist()} m/s -> cmd_vel '
                               f'in {s.frame_id!r}, dead man: button {s.deadman_button}')

    def _value(self, msg: Joy, index: int) -> float:
        if index < 0:
            return 0.0
        if index >= len(msg.axes):
            if not self._warned:
                self._warned = True
                self.get_logger().error(f'joy has {len(msg.axes)} axes, axis {index} is mapped: '
                                        f'it counts as 0 (set teleop_joy axes)')
            return 0.0
        value = float(msg.axes[index])
        return value if -1.0 <= value <= 1.0 else 0.0  # NaN and out-of-range sticks: no motion

    def _on_joy(self, msg: Joy) -> None:
        button = self._settings.deadman_button
        held = button < 0 or (button < len(msg.buttons) and msg.buttons[button] == 1)
        if not held and not self._moving:
            return
        out = TwistStamped()
        out.header.stamp = self.get_clock().now().to_msg()
        out.header.frame_id = self._settings.frame_id
        if held:
            out.twist.linear.x, out.twist.linear.y, out.twist.linear.z = (
                float(scale * self._value(msg, axis))
                for axis, scale in zip(self._settings.axes, self._settings.scale))
        self._moving = held
        self._pub.publish(out)


def main(args: list[str] | None = None) -> int:
    """Console script ``teleop_joy``."""
    return run(NAME, TeleopJoyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
