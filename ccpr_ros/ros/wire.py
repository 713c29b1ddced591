# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The serialized (CDR) form of the control-loop messages, read and written without rclpy's
message conversion.

Why: at 500 Hz, rclpy turning messages into Python objects and back cost more than the math.
Taking a ``JointState`` from a raw subscription and reading it here costs about a third of what
rclpy's conversion does, a ``MultiDOFJointTrajectory`` (five nested message objects per point)
a fifth; publishing bytes packed here skips rclpy's conversion too. The nodes on the loop
subscribe with ``raw=True`` and publish ``bytes``; every other topic keeps rclpy's messages.

Format: the payload rmw_fastrtps puts on the wire, i.e. a 4-byte encapsulation header
(``00 01 00 00``: plain CDR, little endian) and then the fields in declaration order, each
primitive aligned to its own size counted from the end of that header. A string is a ``uint32``
length that includes the terminating NUL, then its bytes; a sequence is a ``uint32`` count, then
its elements (an empty sequence adds no padding). rmw may append a few unused bytes, since it
sizes the buffer before writing; readers ignore them. A message in another encapsulation (big
endian, XCDR2) is handed to ``rclpy.serialization`` instead. The tests check every reader and
writer here against ``rclpy.serialization`` on many message shapes.

A decoded message is a tree of named tuples with the field names of the ROS message
(``msg.header.stamp.sec``, ``msg.points[0].positions``, ...), so that :mod:`ccpr_ros.ros.conversions`
checks it exactly like an rclpy message.
"""

from __future__ import annotations

from collections import namedtuple
import struct
from typing import Sequence

from geometry_msgs.msg import PointStamped as _PointStampedMsg
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState as _JointStateMsg
from trajectory_msgs.msg import JointTrajectory as _JointTrajectoryMsg
from trajectory_msgs.msg import MultiDOFJointTrajectory as _MultiDOFMsg

from ccpr_ros.ros.conversions import MessageError

_ENCAPSULATION = b'\x00\x01\x00\x00'  # CDR_LE, no options
_HEADER = len(_ENCAPSULATION)
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')

Time = namedtuple('Time', 'sec nanosec')
Header = namedtuple('Header', 'stamp frame_id')
JointState = namedtuple('JointState', 'header name position velocity effort')
JointTrajectoryPoint = namedtuple(
    'JointTrajectoryPoint', 'positions velocities accelerations effort time_from_start')
JointTrajectory = namedtuple('JointTrajectory', 'header joint_names points')
Vector3 = namedtuple('Vector3', 'x y z')
Point = namedtuple('Point', 'x y z')
PointStamped = namedtuple('PointStamped', 'header point')
Quaternion = namedtuple('Quaternion', 'x y z w')
Transform = namedtuple('Transform', 'translation rotation')
Twist = namedtuple('Twist', 'linear angular')
MultiDOFJointTrajectoryPoint = namedtuple(
    'MultiDOFJointTrajectoryPoint', 'transforms velocities accelerations time_from_start')
MultiDOFJointTrajectory = namedtuple('MultiDOFJointTrajectory', 'header joint_names points')


# --- reading -------------------------------------------------------------------------------------

class _Reader:
    """Sequential CDR reader over one serialized message."""

    __slots__ = ('_data', '_pos')

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._pos = 0  # counted from the end of the encapsulation header, as CDR aligns

    def _take(self, fmt: struct.Struct, align: int) -> tuple:
        pos = self._pos + (-self._pos % align)
        self._pos = pos + fmt.size
        return fmt.unpack_from(self._data, _HEADER + pos)

    def u32(self) -> int:
        return self._take(_U32, 4)[0]

    def time(self) -> Time:
        return Time(*self._take(_STAMP, 4))

    def string(self) -> str:
        (size,) = self._take(_U32, 4)
        start = _HEADER + self._pos
        self._pos += size
        if size == 0 or start + size > len(self._data):
            raise MessageError(f'string of {size} bytes at byte {start} does not fit the message')
        return str(self._data[start:start + size - 1], 'utf-8')

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.u32())]

    def doubles(self, count: int) -> tuple[float, ...]:
        if 8 * count > len(self._data) - _HEADER - self._pos:
            raise MessageError(f'{count} float64 values at byte {_HEADER + self._pos} do not '
                               f'fit the message of {len(self._data)} bytes')
        return self._take(_doubles(count), 8 if count else 1)

    def double_sequence(self) -> tuple[float, ...]:
        return self.doubles(self.u32())

    def header_and_names(self, cache: list) -> tuple[Header, list[str]]:
        """The header and the names sequence that follows it in every message here.

        A stream repeats its frame and names: when the bytes they took in the last message of
        this ``cache`` are the same again, their decoding is too (reading is a function of the
        bytes read), so they are not decoded again. Writers here pad with zeros; a publisher
        whose padding bytes vary only misses the cache.
        """
        stamp = self.time()
        start = self._pos
        if cache:
            end, raw, frame_id, names = cache[0]
            if self._data[_HEADER + start:_HEADER + end] == raw:
                self._pos = end
                return Header(stamp, frame_id), names
        frame_id, names = self.string(), tuple(self.strings())
        cache[:] = [(self._pos, bytes(self._data[_HEADER + start:_HEADER + self._pos]),
                     frame_id, names)]
        return Header(stamp, frame_id), names

    def header(self) -> Header:
        return Header(self.time(), self.string())


_DOUBLES: dict[int, struct.Struct] = {}


def _doubles(count: int) -> struct.Struct:
    fmt = _DOUBLES.get(count)
    if fmt is None:
        fmt = struct.Struct(f'<{count}d')
        if count <= 64:  # the lengths a stream uses, not every count a bad message claims
            _DOUBLES[count] = fmt
    return fmt


def _decode(kind: str, data: bytes, read, msg_type):
    if data[:2] != _ENCAPSULATION[:2]:
        # Another encapsulation (big endian, XCDR2, ...): rclpy reads it, into its own message
        # type, which ccpr_ros.ros.conversions checks the same way.
        try:
            return deserialize_message(data, msg_type)
        except Exception as exc:  # noqa: BLE001 (rclpy raises RMWError, or others, on bad bytes)
            raise MessageError(f'{kind} of {len(data)} bytes cannot be deserialized: '
                               f'{exc}') from None
    try:
        return read(_Reader(data))
    except (struct.error, UnicodeDecodeError, MemoryError) as exc:
        raise MessageError(f'{kind} of {len(data)} bytes is not valid CDR: {exc}') from None


_JOINT_STATE_NAMES: list = []
_JOINT_TRAJECTORY_NAMES: list = []
_MULTI_DOF_NAMES: list = []


def _read_joint_state(r: _Reader) -> JointState:
    header, names = r.header_and_names(_JOINT_STATE_NAMES)
    return JointState(header, names, r.double_sequence(), r.double_sequence(),
                      r.double_sequence())


def _read_joint_trajectory(r: _Reader) -> JointTrajectory:
    header, names = r.header_and_names(_JOINT_TRAJECTORY_NAMES)
    points = [JointTrajectoryPoint(r.double_sequence(), r.double_sequence(),
                                   r.double_sequence(), r.double_sequence(), r.time())
              for _ in range(r.u32())]
    return JointTrajectory(header, names, points)


def _read_transform(r: _Reader) -> Transform:
    tx, ty, tz, qx, qy, qz, qw = r.doubles(7)
    return Transform(Vector3(tx, ty, tz), Quaternion(qx, qy, qz, qw))


def _read_twist(r: _Reader) -> Twist:
    lx, ly, lz, ax, ay, az = r.doubles(6)
    return Twist(Vector3(lx, ly, lz), Vector3(ax, ay, az))


def _read_multi_dof_point(r: _Reader) -> MultiDOFJointTrajectoryPoint:
    transforms = [_read_transform(r) for _ in range(r.u32())]
    velocities = [_read_twist(r) for _ in range(r.u32())]
    accelerations = [_read_twist(r) for _ in range(r.u32())]
    return MultiDOFJointTrajectoryPoint(transforms, velocities, accelerations, r.time())


def _read_multi_dof(r: _Reader) -> MultiDOFJointTrajectory:
    header, names = r.header_and_names(_MULTI_DOF_NAMES)
    return MultiDOFJointTrajectory(header, names,
                                   [_read_multi_dof_point(r) for _ in range(r.u32())])


def _read_point_stamped(r: _Reader) -> PointStamped:
    return PointStamped(r.header(), Point(*r.doubles(3)))


def read_point_stamped(data: bytes) -> PointStamped:
    """``geometry_msgs/PointStamped`` from its serialized bytes."""
    return _decode('PointStamped', data, _read_point_stamped, _PointStampedMsg)


def read_joint_state(data: bytes) -> JointState:
    """``sensor_msgs/JointState`` from its serialized bytes.

    :raises MessageError: if the bytes are not a serialized ``JointState``.
    """
    return _decode('JointState', data, _read_joint_state, _JointStateMsg)


def read_joint_trajectory(data: bytes) -> JointTrajectory:
    """``trajectory_msgs/JointTrajectory`` from its serialized bytes (any number of points)."""
    return _decode('JointTrajectory', data, _read_joint_trajectory, _JointTrajectoryMsg)


def read_multi_dof_joint_trajectory(data: bytes) -> MultiDOFJointTrajectory:
    """``trajectory_msgs/MultiDOFJointTrajectory`` from its serialized bytes."""
    return _decode('MultiDOFJointTrajectory', data, _read_multi_dof, _MultiDOFMsg)


# --- writing -------------------------------------------------------------------------------------

class _Layout:
    """The ``struct`` format of one message shape: constants (names, counts) fixed, the stamp
    and the float64 values left as slots to fill per message."""

    def __init__(self) -> None:
        self._fmt = ['<4s']
        self.args: list = [_ENCAPSULATION]
        self._pos = 0

    def _align(self, size: int) -> None:
        pad = -self._pos % size
        if pad:
            self._fmt.append(f'{pad}x')
            self._pos += pad

    def u32(self, value: int) -> None:
        self._align(4)
        self._fmt.append('I')
        self.args.append(value)
        self._pos += 4

    def string(self, text: str) -> None:
        data = text.encode() + b'\0'
        self.u32(len(data))
        self._fmt.append(f'{len(data)}s')
        self.args.append(data)
        self._pos += len(data)

    def strings(self, texts: Sequence[str]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def slot(self, count: int, code: str, align: int) -> slice:
        """``count`` values of struct type ``code``, filled per message; returns their slice."""
        self._align(align)
        self._fmt.append(f'{count}{code}')
        start = len(self.args)
        self.args.extend([0] * count)
        self._pos += struct.calcsize(f'<{count}{code}')
        return slice(start, start + count)

    def stamp(self) -> slice:
        """``builtin_interfaces/Time``: sec (int32), nanosec (uint32)."""
        self._align(4)
        self._fmt.append('iI')
        start = len(self.args)
        self.args.extend([0, 0])
        self._pos += 8
        return slice(start, start + 2)

    def double_sequence(self, count: int) -> slice:
        self.u32(count)
        return self.slot(count, 'd', 8 if count else 1)

    def struct(self) -> struct.Struct:
        return struct.Struct(''.join(self._fmt))


class _Writer:
    """A message that starts with a ``std_msgs/Header``; subclasses lay out the rest, keeping
    in ``_slots`` the slices :meth:`_write` fills with the values of one message, in order."""

    def __init__(self, frame_id: str) -> None:
        self._layout = _Layout()
        self._stamp = self._layout.stamp()
        self._layout.string(frame_id)
        self._slots: list[slice] = []

    def _done(self) -> None:
        self._args = self._layout.args
        self._struct = self._layout.struct()
        del self._layout

    def _write(self, stamp, values) -> bytes:
        """``stamp``: a ``builtin_interfaces/Time`` or a :class:`Time`."""
        args = self._args.copy()
        args[self._stamp] = stamp.sec, stamp.nanosec
        for slot, value in zip(self._slots, values):
            # a numpy array as a list first: packing numpy scalars one by one costs 3x more
            args[slot] = value.tolist() if hasattr(value, 'tolist') else value
        return self._struct.pack(*args)


class JointStateWriter(_Writer):
    """Serialized ``sensor_msgs/JointState`` for fixed joint names and fields (empty ones left
    out, as :func:`ccpr_ros.ros.conversions.joint_state_msg` does)."""

    def __init__(self, names: Sequence[str], fields: Sequence[str], frame_id: str = '') -> None:
        all_fields = ('position', 'velocity', 'effort')
        unknown = set(fields) - set(all_fields)
        if unknown:
            raise ValueError(f'JointState has no fields {sorted(unknown)}')
        super().__init__(frame_id)
        self._layout.strings(names)
        slots = {f: self._layout.double_sequence(len(names) if f in fields else 0)
                 for f in all_fields}
        self._slots = [slots[f] for f in fields]
        self._done()

    def write(self, stamp, *values: Sequence[float]) -> bytes:
        """The message with ``stamp`` and one array per field given to the constructor."""
        return self._write(stamp, values)


class JointTrajectoryWriter(_Writer):
    """Serialized ``trajectory_msgs/JointTrajectory`` with one point (positions, velocities,
    accelerations; no effort; ``time_from_start`` 0), as ``winch_setpoint`` carries."""

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        super().__init__(frame_id)
        layout = self._layout
        layout.strings(names)
        layout.u32(1)  # points
        self._slots = [layout.double_sequence(len(names)) for _ in range(3)]
        layout.double_sequence(0)  # effort
        layout.stamp()  # time_from_start (a Duration: the same two fields), 0
        self._done()

    def write(self, stamp, positions: Sequence[float], velocities: Sequence[float],
              accelerations: Sequence[float]) -> bytes:
        return self._write(stamp, (positions, velocities, accelerations))


class MultiDOFJointTrajectoryWriter(_Writer):
    """Serialized ``trajectory_msgs/MultiDOFJointTrajectory`` with one joint and one point: the
    translation, linear velocity and linear acceleration given, rotation identity, angular
    parts 0, ``time_from_start`` 0 (the shape of ``carrier_setpoint``)."""

    def __init__(self, joint: str, frame_id: str) -> None:
        super().__init__(frame_id)
        layout = self._layout
        layout.strings([joint])
        layout.u32(1)  # points
        layout.u32(1)  # transforms
        translation = layout.slot(3, 'd', 8)
        layout.args[layout.slot(4, 'd', 8)] = (0.0, 0.0, 0.0, 1.0)  # rotation
        layout.u32(1)  # velocities
        velocity = layout.slot(6, 'd', 8)  # linear, then angular (0)
        layout.u32(1)  # accelerations
        acceleration = layout.slot(6, 'd', 8)
        layout.stamp()  # time_from_start, 0
        self._slots = [translation, slice(velocity.start, velocity.start + 3),
                       slice(acceleration.start, acceleration.start + 3)]
        self._done()

    def write(self, stamp, position: Sequence[float], velocity: Sequence[float],
              acceleration: Sequence[float]) -> bytes:
        return self._write(stamp, (position, velocity, acceleration))


class PointStampedWriter(_Writer):
    """Serialized ``geometry_msgs/PointStamped`` in a fixed frame."""

    def __init__(self, frame_id: str) -> None:
        super().__init__(frame_id)
        self._slots = [self._layout.slot(3, 'd', 8)]
        self._done()

    def write(self, stamp, point: Sequence[float]) -> bytes:
        return self._write(stamp, (point,))
