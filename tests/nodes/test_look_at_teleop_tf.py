# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""TF, look_at and teleop_joy through real rclpy nodes over DDS on localhost.

The TF subscriber uses the standard ``tf2_msgs/msg/TFMessage`` (in the wheel environment built
from its definition by scripts/build_interfaces.sh; on a ROS machine the installed package),
whose type hash must be the one ROS 2 Jazzy publishes, so that rviz, Foxglove and tf2 on
another machine accept it.
"""

import json
from pathlib import Path
import sys

import pytest

pytest.importorskip('rclpy')

from ament_index_python.packages import get_package_share_directory  # noqa: E402
from geometry_msgs.msg import PointStamped, TwistStamped  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState, Joy  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from ccpr_ros.ros import conversions, qos  # noqa: E402
from ccpr_ros.core.model import frames  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.look_at import LookAtNode  # noqa: E402
from ccpr_ros.nodes.teleop_joy import TeleopJoyNode  # noqa: E402
from ccpr_ros.ros.tf import RigTf, TF_QOS, TF_STATIC_QOS  # noqa: E402

#: tf2_msgs/msg/TFMessage in ROS 2 Jazzy (RIHS01 of its type description)
JAZZY_TF_MESSAGE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'


def test_tf_message_is_the_standard_type():
    try:  # a ROS machine (AMENT_PREFIX_PATH), else the venv the wheels install into
        share = Path(get_package_share_directory('tf2_msgs'))
    except (LookupError, OSError):
        share = Path(sys.prefix) / 'share' / 'tf2_msgs'
    description = json.loads((share / 'msg' / 'TFMessage.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in description['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == JAZZY_TF_MESSAGE_HASH


def test_a_standard_subscriber_receives_tf_and_the_late_static_mount(ros):
    rig = load_rig()
    node = ros.add(Node('plant_like', context=ros.context))
    tf = RigTf(node, rig, rate_hz=100.0)  # sends the static mount now
    dynamic = ros.listen(TFMessage, '/tf', TF_QOS)
    assert ros.spin_until(lambda: node.count_subscribers('/tf') >= 1)
    sent = [tf.carrier(conversions.time_msg(1.0 + 0.002 * k), [1.5, 0.6, -0.6 - 0.001 * k])
            for k in range(20)]
    assert sent == [k % 5 == 0 for k in range(20)]  # 100 Hz of 500 Hz calls
    assert ros.spin_until(lambda: len(dynamic) == 4)
    t = dynamic[-1].transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ('world', 'carrier')
    assert t.header.stamp == conversions.time_msg(1.03)
    np.testing.assert_allclose([t.transform.translation.x, t.transform.translation.y,
                                t.transform.translation.z], [1.5, 0.6, -0.615])
    # a viewer that subscribes later still gets the static mount (transient local)
    static = ros.listen(TFMessage, '/tf_static', TF_STATIC_QOS)
    assert ros.spin_until(lambda: len(static) == 1)
    mount = static[0].transforms[0]
    assert (mount.header.frame_id, mount.child_frame_id) == ('carrier', 'camera_mount')
    assert mount.transform.translation.z == pytest.approx(rig.camera.mount[2])
    assert mount.transform.rotation.w == pytest.approx(1.0)


def test_look_at_aims_the_head_from_the_carrier(ros):
    rig = load_rig()
    # the probe plays the plant
    node = ros.add(LookAtNode(sources={'carrier_position': 'probe'}, context=ros.context))
    head = ros.listen(JointState, 'camera_head')
    tf = ros.listen(TFMessage, '/tf', TF_QOS)
    target = ros.probe.create_publisher(PointStamped, 'camera_target', 10)
    carrier = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    assert ros.spin_until(lambda: target.get_subscription_count() and
                          carrier.get_subscription_count() and node.count_subscribers('/tf'))
    subject = np.array([0.5, 1.0, -1.2])
    target.publish(conversions.point_stamped(subject, 'world', conversions.time_msg(0.0)))
    bad = conversions.point_stamped(np.array([0.0, 0.0, 0.0]), 'map', conversions.time_msg(0.0))
    ros.spin_for(0.1)
    target.publish(bad)  # refused: the first target stays
    ros.spin_for(0.1)
    for k in range(5):
        p = np.array([1.8 - 0.1 * k, 0.3, -0.3])
        carrier.publish(conversions.point_stamped(p, 'world', conversions.time_msg(2.0 + k)))
        assert ros.spin_until(lambda: len(head) == k + 1)
        expected = frames.look_at(p, subject, rig)
        assert list(head[-1].name) == ['camera_pan', 'camera_tilt']
        np.testing.assert_allclose(head[-1].position, [expected.pan, expected.tilt], atol=1e-12)
    assert ros.spin_until(lambda: len(tf) >= 5)
    camera = tf[-1].transforms[0]
    assert (camera.header.frame_id, camera.child_frame_id) == ('camera_mount', 'camera')
    q = [camera.transform.rotation.x, camera.transform.rotation.y, camera.transform.rotation.z,
         camera.transform.rotation.w]
    np.testing.assert_allclose(q, frames.quaternion(frames.head_rotation(
        expected.pan, expected.tilt)), atol=1e-12)


def _joy(axes, buttons):
    msg = Joy()
    msg.axes = [float(a) for a in axes]
    msg.buttons = list(buttons)
    return msg


def test_teleop_joy_maps_axes_with_the_dead_man(ros):
    node = ros.add(TeleopJoyNode(context=ros.context, parameter_overrides=[
        Parameter('axes', value=[1.0, 0.0, -1.0]), Parameter('scale', value=[0.3, -0.2, 0.1]),
        Parameter('deadman_button', value=2)]))
    out = ros.listen(TwistStamped, 'cmd_vel')
    joy = ros.probe.create_publisher(Joy, 'joy', 10)
    assert ros.spin_until(lambda: joy.get_subscription_count() and
                          node.count_subscribers('cmd_vel'))
    joy.publish(_joy([0.5, -1.0, 0.0, 0.0], [0, 0, 0]))  # dead man not held: nothing
    ros.spin_for(0.2)
    assert out == []
    joy.publish(_joy([0.5, -1.0, 0.0, 0.0], [0, 0, 1]))
    assert ros.spin_until(lambda: len(out) == 1)
    twist = out[0]
    assert twist.header.frame_id == 'world'
    assert (twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z) == \
        pytest.approx((-0.3, -0.1, 0.0))
    joy.publish(_joy([0.5, -1.0, 0.0, 0.0], [0, 0, 0]))  # let go: one zero, then silence
    assert ros.spin_until(lambda: len(out) == 2)
    assert (out[1].twist.linear.x, out[1].twist.linear.y) == (0.0, 0.0)
    joy.publish(_joy([0.5, -1.0, 0.0, 0.0], [0, 0, 0]))
    ros.spin_for(0.2)
    assert len(out) == 2
    joy.publish(_joy([float('nan')], [0, 0, 1]))  # a broken stick moves nothing
    assert ros.spin_until(lambda: len(out) == 3)
    assert (out[2].twist.linear.x, out[2].twist.linear.y) == (0.0, 0.0)


def test_teleop_joy_refuses_bad_settings():
    from ccpr_ros.core.rig.errors import ConfigError
    from ccpr_ros.ros.node_settings import teleop_joy_settings
    with pytest.raises(ConfigError, match='whole axis indices'):
        teleop_joy_settings({'axes': [0.5, 1.0, 2.0], 'scale': [1.0, 1.0, 1.0],
                             'deadman_button': 0, 'frame_id': 'world'})
    with pytest.raises(ConfigError, match='scale must have 3 elements'):
        teleop_joy_settings({'axes': [0.0, 1.0, 2.0], 'scale': [1.0],
                             'deadman_button': 0, 'frame_id': 'world'})
