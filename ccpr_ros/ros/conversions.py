# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ROS messages to and from the core's numpy arrays. No math here: copying, naming, checking.

Per-winch arrays are always in ``rig.joints`` order. A message is read by joint *name*, never by
position, so a publisher that orders its joints differently cannot swap two winches; a message
whose names, lengths or values are unusable raises :class:`MessageError` naming the problem.
The readers take an rclpy message or the same message decoded by :mod:`ccpr_ros.ros.wire` (named
tuples with the same field names), which is how the control-loop nodes receive theirs. The
builders make rclpy messages, for tools, tests and the topics off the loop; the loop nodes write
theirs as bytes with :mod:`ccpr_ros.ros.wire`.
"""

from __future__ import annotations

import array
import math
from typing import Sequence

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import (Point, PointStamped, PoseStamped, Transform, Twist, Vector3,
                               WrenchStamped)
from nav_msgs.msg import Path
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import (JointTrajectory, JointTrajectoryPoint, MultiDOFJointTrajectory,
                                 MultiDOFJointTrajectoryPoint)

from ccpr_ros.core.rig.errors import CcprError

#: joint name of the carrier in ``carrier_setpoint`` (a point mass: one multi-DOF joint).
CARRIER_JOINT = 'carrier'
_NS = 1_000_000_000


class MessageError(CcprError, ValueError):
    """A received message cannot be used (missing joints, wrong lengths, NaN, wrong frame)."""


def doubles(values: np.ndarray | Sequence[float]) -> array.array:
    """A float sequence as the ``array('d')`` rclpy stores (assigned without element checks)."""
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def time_msg(seconds: float) -> Time:
    """``builtin_interfaces/Time`` of a time in seconds."""
    ns = int(round(seconds * _NS))
    return Time(sec=ns // _NS, nanosec=ns % _NS)


def seconds(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return stamp.sec + stamp.nanosec * 1e-9


def nanoseconds(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * _NS + stamp.nanosec


def clock_msg(t: float) -> Clock:
    """``rosgraph_msgs/Clock`` at time ``t`` [s]."""
    return Clock(clock=time_msg(t))


def vector(msg: Point | Vector3) -> np.ndarray:
    """A ``Point`` or ``Vector3`` as an array of shape (3,)."""
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def disturbance_force(msg: WrenchStamped, world_frame: str) -> np.ndarray:
    """The force of a ``disturbance`` message [N] (3,).

    :raises MessageError: if it is not finite or not in ``world_frame`` ('' counts as world).
    """
    force = vector(msg.wrench.force)
    if msg.header.frame_id not in ('', world_frame) or not np.all(np.isfinite(force)):
        raise MessageError(f'disturbance {force.tolist()} in frame {msg.header.frame_id!r}: it '
                           f'must be finite and in {world_frame!r}')
    return force


def point_stamped(position: np.ndarray, frame_id: str, stamp: Time) -> PointStamped:
    """``PointStamped`` of a position [m]."""
    x, y, z = (float(c) for c in position)
    return PointStamped(header=Header(stamp=stamp, frame_id=frame_id), point=Point(x=x, y=y, z=z))


def carrier_setpoint_msg(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                         frame_id: str, stamp: Time) -> MultiDOFJointTrajectory:
    """``carrier_setpoint``: one point; translation p, velocities.linear v, accelerations a.

    (trajectory_generator writes the same message as bytes: :class:`ccpr_ros.ros.wire.
    MultiDOFJointTrajectoryWriter`.)
    """
    point = MultiDOFJointTrajectoryPoint(
        transforms=[Transform()], velocities=[Twist()], accelerations=[Twist()],
        time_from_start=Duration())
    for target, values in ((point.transforms[0].translation, position),
                           (point.velocities[0].linear, velocity),
                           (point.accelerations[0].linear, acceleration)):
        target.x, target.y, target.z = (float(c) for c in values)
    return MultiDOFJointTrajectory(header=Header(stamp=stamp, frame_id=frame_id),
                                   joint_names=[CARRIER_JOINT], points=[point])


def carrier_setpoint_from_msg(msg: MultiDOFJointTrajectory,
                              frame_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference ``(p, v, a)`` of a ``carrier_setpoint``; a missing velocity/acceleration is 0.

    :raises MessageError: for a wrong joint, frame, point count or a non-finite value.
    """
    if list(msg.joint_names) != [CARRIER_JOINT]:
        raise MessageError(f'carrier_setpoint joint_names must be [{CARRIER_JOINT!r}], got '
                           f'{list(msg.joint_names)}')
    if msg.header.frame_id not in ('', frame_id):
        raise MessageError(f'carrier_setpoint frame {msg.header.frame_id!r} is not {frame_id!r}')
    if len(msg.points) != 1 or len(msg.points[0].transforms) != 1:
        raise MessageError(f'carrier_setpoint must hold one point with one transform, got '
                           f'{len(msg.points)} points')
    point = msg.points[0]
    numbers = [c for vec in (point.transforms[0].translation,
                             point.velocities[0].linear if point.velocities else None,
                             point.accelerations[0].linear if point.accelerations else None)
               for c in ((vec.x, vec.y, vec.z) if vec is not None else (0.0, 0.0, 0.0))]
    if not all(map(math.isfinite, numbers)):
        raise MessageError(f'carrier_setpoint is not finite: p={numbers[:3]}, v={numbers[3:6]}, '
                           f'a={numbers[6:]}')
    p, v, a = np.array(numbers).reshape(3, 3)
    return p, v, a


def winch_setpoint_msg(joints: Sequence[str], theta: np.ndarray, theta_dot: np.ndarray,
                       theta_ddot: np.ndarray, stamp: Time) -> JointTrajectory:
    """``winch_setpoint``: one point with positions, velocities, accelerations per winch
    (inverse_kinematics writes it as bytes: :class:`ccpr_ros.ros.wire.JointTrajectoryWriter`)."""
    point = JointTrajectoryPoint(positions=doubles(theta), velocities=doubles(theta_dot),
                                 accelerations=doubles(theta_ddot), time_from_start=Duration())
    return JointTrajectory(header=Header(stamp=stamp), joint_names=list(joints), points=[point])


def _order(names: Sequence[str], joints: Sequence[str], topic: str,
           strict: bool) -> np.ndarray | slice:
    """Index of each of ``joints`` in ``names``; strict: no other names allowed."""
    if len(names) == len(joints) and all(a == b for a, b in zip(names, joints)):
        return slice(None)  # the usual case at 500 Hz: already in order, nothing to look up
    index = {name: i for i, name in enumerate(names)}
    missing = [j for j in joints if j not in index]
    if missing:
        raise MessageError(f'{topic} lacks joints {missing}; expected {list(joints)}, '
                           f'got {list(names)}')
    if len(index) != len(names):
        raise MessageError(f'{topic} repeats a joint name: {list(names)}')
    if strict and len(names) != len(joints):
        unknown = [n for n in names if n not in joints]
        raise MessageError(f'{topic} has unknown joints {unknown}; expected {list(joints)}')
    return np.array([index[j] for j in joints])


def _field(values: Sequence[float], n_names: int, order: np.ndarray | slice, topic: str,
           field: str, required: bool) -> np.ndarray | None:
    if len(values) == 0 and not required:
        return None
    if len(values) != n_names:
        raise MessageError(f'{topic}.{field} has {len(values)} values for {n_names} names')
    if not all(map(math.isfinite, values)):  # a few floats: cheaper in Python than in numpy
        raise MessageError(f'{topic}.{field} is not finite: {list(values)}')
    return np.asarray(values, dtype=float)[order]


def winch_setpoint_from_msg(msg: JointTrajectory, joints: Sequence[str]
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference ``(theta, theta_dot, theta_ddot)`` in ``joints`` order; missing rates are 0.

    :raises MessageError: for missing joints, a wrong point count or length, or a NaN.
    """
    topic = 'winch_setpoint'
    order = _order(msg.joint_names, joints, topic, strict=False)
    if len(msg.points) != 1:
        raise MessageError(f'{topic} must hold one point, got {len(msg.points)}')
    point = msg.points[0]
    n = len(msg.joint_names)
    theta = _field(point.positions, n, order, topic, 'positions', True)
    rate = _field(point.velocities, n, order, topic, 'velocities', False)
    accel = _field(point.accelerations, n, order, topic, 'accelerations', False)
    zero = np.zeros(len(joints))
    return theta, zero if rate is None else rate, zero if accel is None else accel


def joint_state_msg(names: Sequence[str], stamp: Time, position: np.ndarray | None = None,
                    velocity: np.ndarray | None = None, effort: np.ndarray | None = None
                    ) -> JointState:
    """A named, stamped ``JointState``; fields left out stay empty (the loop nodes write theirs
    as bytes: :class:`ccpr_ros.ros.wire.JointStateWriter`)."""
    msg = JointState(header=Header(stamp=stamp), name=list(names))
    if position is not None:
        msg.position = doubles(position)
    if velocity is not None:
        msg.velocity = doubles(velocity)
    if effort is not None:
        msg.effort = doubles(effort)
    return msg


def joint_state_values(msg: JointState, joints: Sequence[str], fields: Sequence[str],
                       topic: str, strict: bool = False) -> list[np.ndarray]:
    """Fields (``'position'``, ``'velocity'``, ``'effort'``) of a ``JointState``, ``joints`` order.

    :param strict: refuse names other than ``joints`` (a command must not name unknown joints).
    :raises MessageError: for missing or unknown joints, wrong lengths or a non-finite value.
    """
    order = _order(msg.name, joints, topic, strict)
    n = len(msg.name)
    return [_field(getattr(msg, field), n, order, topic, field, True) for field in fields]


def motor_voltages(msg: JointState, joints: Sequence[str]) -> np.ndarray:
    """The control signals u [V] of a ``motor_commands`` message, in ``joints`` order.

    The one check both sim_plant and can_driver apply before a command may move a motor.

    :raises MessageError: for missing or unknown joints, a wrong length or a non-finite value.
    """
    (u,) = joint_state_values(msg, joints, ('effort',), 'motor_commands', strict=True)
    return u


def path_msg(positions: np.ndarray, frame_id: str, stamp: Time) -> Path:
    """``nav_msgs/Path`` through positions of shape (K, 3)."""
    header = Header(stamp=stamp, frame_id=frame_id)
    poses = []
    for x, y, z in np.asarray(positions, dtype=float).tolist():
        pose = PoseStamped(header=header)
        pose.pose.position = Point(x=x, y=y, z=z)
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    return Path(header=header, poses=poses)
