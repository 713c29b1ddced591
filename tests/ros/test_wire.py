# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ros.ros.wire against rclpy's own serialization: every shape reads back what rclpy wrote, and
rclpy reads back what wire wrote."""

from __future__ import annotations

import random

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, PointStamped, Transform, Twist
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import (JointTrajectory, JointTrajectoryPoint, MultiDOFJointTrajectory,
                                 MultiDOFJointTrajectoryPoint)

from ccpr_ros.ros import conversions, wire

# Shapes vary what moves the alignment: string lengths (0 to 8 bytes, multi-byte UTF-8), the
# number of names, empty and non-empty double sequences in every position, several points.
SEEDS = range(30)


def _text(rng: random.Random) -> str:
    return ''.join(rng.choice('abz_9é') for _ in range(rng.randrange(0, 9)))


def _values(rng: random.Random, n: int) -> list[float]:
    return [rng.uniform(-1e3, 1e3) for _ in range(n)]


def _header(rng: random.Random) -> Header:
    return Header(stamp=Time(sec=rng.randrange(-2**31, 2**31), nanosec=rng.randrange(10**9)),
                  frame_id=_text(rng))


def _same_header(decoded: wire.Header, header: Header) -> bool:
    return (decoded.stamp.sec, decoded.stamp.nanosec, decoded.frame_id) \
        == (header.stamp.sec, header.stamp.nanosec, header.frame_id)


def _transform(rng: random.Random) -> Transform:
    t = Transform()
    (t.translation.x, t.translation.y, t.translation.z,
     t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w) = _values(rng, 7)
    return t


def _twist(rng: random.Random) -> Twist:
    t = Twist()
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = _values(rng, 6)
    return t


@pytest.mark.parametrize('seed', SEEDS)
def test_joint_state_reads_what_rclpy_wrote(seed):
    rng = random.Random(seed)
    n = rng.randrange(0, 6)
    msg = JointState(header=_header(rng), name=[_text(rng) for _ in range(n)],
                     position=_values(rng, rng.choice([0, n])),
                     velocity=_values(rng, rng.choice([0, n, 2])),
                     effort=_values(rng, rng.choice([0, n])))
    decoded = wire.read_joint_state(serialize_message(msg))
    assert _same_header(decoded.header, msg.header)
    assert list(decoded.name) == list(msg.name)
    for field in ('position', 'velocity', 'effort'):
        assert list(getattr(decoded, field)) == list(getattr(msg, field)), field


@pytest.mark.parametrize('seed', SEEDS)
def test_joint_trajectory_reads_what_rclpy_wrote(seed):
    rng = random.Random(seed)
    points = [JointTrajectoryPoint(positions=_values(rng, rng.randrange(4)),
                                   velocities=_values(rng, rng.randrange(4)),
                                   accelerations=_values(rng, rng.randrange(4)),
                                   effort=_values(rng, rng.randrange(3)),
                                   time_from_start=Duration(sec=rng.randrange(-5, 5),
                                                            nanosec=rng.randrange(10**9)))
              for _ in range(rng.randrange(3))]
    msg = JointTrajectory(header=_header(rng),
                          joint_names=[_text(rng) for _ in range(rng.randrange(5))],
                          points=points)
    decoded = wire.read_joint_trajectory(serialize_message(msg))
    assert _same_header(decoded.header, msg.header)
    assert list(decoded.joint_names) == list(msg.joint_names)
    assert len(decoded.points) == len(points)
    for got, want in zip(decoded.points, points):
        for field in ('positions', 'velocities', 'accelerations', 'effort'):
            assert list(getattr(got, field)) == list(getattr(want, field)), field
        assert tuple(got.time_from_start) == (want.time_from_start.sec,
                                              want.time_from_start.nanosec)


@pytest.mark.parametrize('seed', SEEDS)
def test_multi_dof_trajectory_reads_what_rclpy_wrote(seed):
    rng = random.Random(seed)
    points = [MultiDOFJointTrajectoryPoint(
        transforms=[_transform(rng) for _ in range(rng.randrange(3))],
        velocities=[_twist(rng) for _ in range(rng.randrange(3))],
        accelerations=[_twist(rng) for _ in range(rng.randrange(3))],
        time_from_start=Duration(sec=3, nanosec=rng.randrange(10**9)))
        for _ in range(rng.randrange(3))]
    msg = MultiDOFJointTrajectory(header=_header(rng),
                                  joint_names=[_text(rng) for _ in range(rng.randrange(4))],
                                  points=points)
    decoded = wire.read_multi_dof_joint_trajectory(serialize_message(msg))
    assert _same_header(decoded.header, msg.header)
    assert list(decoded.joint_names) == list(msg.joint_names)
    assert len(decoded.points) == len(points)
    for got, want in zip(decoded.points, points):
        assert [tuple(t.translation) + tuple(t.rotation) for t in got.transforms] == [
            (t.translation.x, t.translation.y, t.translation.z,
             t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w) for t in want.transforms]
        for got_twists, want_twists in ((got.velocities, want.velocities),
                                        (got.accelerations, want.accelerations)):
            assert [tuple(t.linear) + tuple(t.angular) for t in got_twists] == [
                (t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z)
                for t in want_twists]
        assert tuple(got.time_from_start) == (3, want.time_from_start.nanosec)


@pytest.mark.parametrize('seed', SEEDS[:20])
def test_point_stamped_reads_what_rclpy_wrote(seed):
    rng = random.Random(seed)
    x, y, z = _values(rng, 3)
    msg = PointStamped(header=_header(rng), point=Point(x=x, y=y, z=z))
    decoded = wire.read_point_stamped(serialize_message(msg))
    assert _same_header(decoded.header, msg.header)
    assert tuple(decoded.point) == (x, y, z)


@pytest.mark.parametrize('seed', SEEDS)
def test_rclpy_reads_what_the_writers_wrote(seed):
    rng = random.Random(seed)
    header = _header(rng)
    names = [_text(rng) for _ in range(rng.randrange(6))]
    for fields in (('position', 'velocity', 'effort'), ('effort',), ('position', 'velocity')):
        arrays = [_values(rng, len(names)) for _ in fields]
        data = wire.JointStateWriter(names, fields, header.frame_id).write(header.stamp, *arrays)
        assert deserialize_message(data, JointState) == JointState(
            header=header, name=names, **dict(zip(fields, arrays)))

    arrays = [np.array(_values(rng, len(names))) for _ in range(3)]  # numpy, as the nodes pass
    data = wire.JointTrajectoryWriter(names, header.frame_id).write(header.stamp, *arrays)
    assert deserialize_message(data, JointTrajectory) == JointTrajectory(
        header=header, joint_names=names,
        points=[JointTrajectoryPoint(positions=arrays[0].tolist(),
                                     velocities=arrays[1].tolist(),
                                     accelerations=arrays[2].tolist())])

    p, v, a = (np.array(_values(rng, 3)) for _ in range(3))
    data = wire.PointStampedWriter(header.frame_id).write(header.stamp, p)
    assert deserialize_message(data, PointStamped) == PointStamped(
        header=header, point=Point(x=p[0], y=p[1], z=p[2]))

    joint = _text(rng)
    data = wire.MultiDOFJointTrajectoryWriter(joint, header.frame_id).write(header.stamp, p, v, a)
    want = conversions.carrier_setpoint_msg(p, v, a, header.frame_id, header.stamp)
    want.joint_names = [joint]
    assert deserialize_message(data, MultiDOFJointTrajectory) == want


def test_writers_and_readers_round_trip_the_loop_messages():
    joints = ['winch_1', 'winch_2', 'winch_3', 'winch_4']
    stamp = wire.Time(1765620000, 123456789)
    theta = (0.5, -1.25, 2.0, 1e-9)
    data = wire.JointStateWriter(joints, ('position', 'velocity', 'effort')).write(
        stamp, theta, theta, theta)
    state = wire.read_joint_state(data)
    assert state.header.stamp == stamp and list(state.name) == joints
    assert state.position == state.velocity == state.effort == theta
    command = wire.read_joint_state(wire.JointStateWriter(joints, ('effort',)).write(stamp, theta))
    assert command.position == command.velocity == () and command.effort == theta
    assert conversions.motor_voltages(command, joints).tolist() == list(theta)


@pytest.mark.parametrize('data, problem', [
    (b'', 'cannot be deserialized'),  # not even an encapsulation header
    (b'\x00\x01\x00\x00\x01\x00\x00\x00', 'is not valid CDR'),  # cut off after the stamp sec
    (b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\x7f', 'does not fit the message'),
    # stamp, frame '' (length 1, NUL, padding), no names, then 268 million positions claimed
    (b'\x00\x01\x00\x00' + bytes(8) + b'\x01' + bytes(7) + bytes(4) + b'\xff\xff\xff\x0f',
     'do not fit the message'),
])
def test_malformed_bytes_are_a_message_error(data, problem):
    with pytest.raises(conversions.MessageError, match=problem):
        wire.read_joint_state(data)


def test_another_encapsulation_is_read_by_rclpy_and_checked_alike():
    big_endian = b'\x00\x00\x00\x00' + bytes(40)  # an empty JointState, CDR big endian
    msg = wire.read_joint_state(big_endian)
    assert isinstance(msg, JointState) and list(msg.name) == []
    with pytest.raises(conversions.MessageError, match='lacks joints'):
        conversions.motor_voltages(msg, ['winch_1'])


def test_any_uint32_nanosec_is_written_back():
    stamp = wire.Time(-5, 2**32 - 1)  # out of the normal range, but what the field can hold
    data = wire.JointTrajectoryWriter(['a'], '').write(stamp, [1.0], [2.0], [3.0])
    assert tuple(wire.read_joint_trajectory(data).header.stamp) == (-5, 2**32 - 1)


def test_a_writer_refuses_an_unknown_field():
    with pytest.raises(ValueError, match=r"no fields \['torque'\]"):
        wire.JointStateWriter(['winch_1'], ('position', 'torque'))


def test_names_are_decoded_again_when_their_bytes_change():
    """The names cache holds only while the bytes repeat: same length, other names, other frame."""
    stamp = wire.Time(5, 6)
    first = wire.JointStateWriter(['winch_1', 'winch_2'], ('effort',)).write(stamp, (1.0, 2.0))
    again = wire.JointStateWriter(['winch_1', 'winch_2'], ('effort',)).write(stamp, (3.0, 4.0))
    other = wire.JointStateWriter(['winch_2', 'winch_1'], ('effort',)).write(stamp, (5.0, 6.0))
    framed = wire.JointStateWriter(['winch_2', 'winch_1'], ('effort',), 'x').write(stamp, (7.0,
                                                                                        8.0))
    a, b, c, d = (wire.read_joint_state(data) for data in (first, again, other, framed))
    assert b.name is a.name and b.effort == (3.0, 4.0)
    assert c.name == ('winch_2', 'winch_1') and c.effort == (5.0, 6.0)
    assert d.header.frame_id == 'x' and d.name == ('winch_2', 'winch_1')
    assert conversions.motor_voltages(c, ['winch_1', 'winch_2']).tolist() == [6.0, 5.0]
