# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Record the graph to a ROS 2 bag in MCAP format: the recorder node and its command line.

Recording is what ``ros2 bag record -a -s mcap`` does on Jazzy, without the ``ros2`` CLI: every
topic is found by graph discovery, subscribed with a QoS that matches its publishers, received as
the serialized CDR bytes (``raw=True``, no deserialization) and written as it came to a rosbag2
folder (:mod:`ccpr_ros.ros.bag.rosbag2`). A message's log time is when the recorder received
it (the middleware's receive timestamp; with ``--use-sim-time`` the sim time of the last clock
message received, as ``ros2 bag record --use-sim-time``), its publish time the publisher's
source timestamp.

Crash safety: every ``--flush-period`` (0.5 s) the open chunk, its indexes and a new summary and
footer go to the file in one write, and ``metadata.yaml`` is replaced to match, so a recorder
killed at any instant leaves a complete bag of all it had taken before its last flush. A clean
stop (SIGINT, SIGTERM, SIGHUP) first writes what the middleware had received by then::

Bounded: free space is checked before the first write and after every flush; below
``--min-free`` (100 MB), or on a write the disk refuses (``ENOSPC``, ``EROFS``, any ``OSError``),
the recording stops at once (:class:`RecordingStopped`) with the bag of the last whole flush: its
summary and ``metadata.yaml`` index only what is in the file::

    python -m ccpr_ros.ros.bag.recorder out/recording       # until Ctrl-C / SIGTERM / SIGHUP
    python -m ccpr_ros.ros.bag.recorder out/recording --use-sim-time --clock-topic /clock
    ros2 bag info out/recording                          # on a ROS machine
"""

from __future__ import annotations

import argparse
import errno
import os
from pathlib import Path
import shutil
import signal
import sys
import threading
import time
from typing import Any, Iterable, Mapping, Sequence

from ccpr_ros.ros.bag.rosbag2 import BagWriter, qos_profiles
from ccpr_ros.ros.bag.schema import message_class

RECORDER_NODE = 'ccpr_recorder'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
FLUSH_PERIOD = 0.5  # [s] between writes to disk: a crash loses this and the executor's backlog
DRAIN_LIMIT = 10.0  # [s] at most spent at a stop on messages received before it
DRAIN_QUIET = 0.5   # [s] without such a message: the backlog is done
NOT_STOPPED = 2**64  # [ns] GraphRecorder.stop_ns until a stop: after every receive time
EXIT_STOPPED = 3  # the disk filled or turned read-only: the bag holds what was written before
MIN_FREE = 100 * 2**20  # [bytes] free on the recording's file system, else the recording stops


class RecordingStopped(Exception):
    """The recording stopped before it was asked to (the disk full or read-only, or its free
    space below the limit); the bag is whole and holds what was flushed before.

    :ivar folder: the bag.
    :ivar messages: how many messages it holds.
    """

    def __init__(self, text: str, folder: Path, messages: int) -> None:
        super().__init__(text)
        self.folder, self.messages = folder, messages


def _existing(folder: str | Path) -> Path:
    """``folder`` or its nearest existing parent."""
    path = Path(folder).absolute()
    while not path.exists():
        path = path.parent
    return path


def free_bytes(folder: str | Path) -> int:
    """Bytes free for an unprivileged writer on the file system of ``folder`` (or of its
    nearest existing parent)."""
    return shutil.disk_usage(_existing(folder)).free


def _describe(exc: OSError) -> str:
    names = {errno.ENOSPC: 'the disk is full', errno.EROFS: 'the file system is read-only',
             errno.EDQUOT: 'the disk quota is used up'}
    return names.get(exc.errno, exc.strerror or str(exc))


def subscription_qos(profiles: Sequence[Any]) -> Any:
    """A QoS that receives from every publisher (rosbag2's adaptive rule).

    Reliable only if every publisher is reliable (a reliable reader gets nothing from a
    best-effort writer); transient-local only if every publisher is, so latched topics
    (``robot_description``-like) still deliver their last sample. Deep queue: nothing dropped.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(profiles) and all(q.reliability == ReliabilityPolicy.RELIABLE
                                      for q in profiles)
    latched = bool(profiles) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                     for q in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class GraphRecorder:
    """Subscribes to every topic the graph offers (rediscovered periodically) and records it.

    Time stamps as ``ros2 bag record`` on Jazzy: log time is the middleware's receive time, or
    with ``use_sim_time`` the sim time of the last message on ``clock_topic`` received (0 before
    the first, as rosbag2); publish time is the publisher's source timestamp.

    :param node: an rclpy node (not on sim time itself) whose executor passes message info
        (rclpy's ``SingleThreadedExecutor``; the EventsExecutor of rclpy 7.1 cannot).
    :param writer: where the messages go.
    :param topics: record only these fully qualified topic names (default: all); the clock topic
        is added when ``use_sim_time``.
    :param discovery_period: how often to look for new topics [s].
    :param use_sim_time: log on the graph's sim time (``rosgraph_msgs/msg/Clock`` on
        ``clock_topic``).
    :param clock_topic: the fully qualified clock topic (a lockstep graph may publish its clock in
        its namespace).
    """

    def __init__(self, node: Any, writer: BagWriter, topics: Iterable[str] | None = None,
                 discovery_period: float = 0.25, use_sim_time: bool = False,
                 clock_topic: str = '/clock') -> None:
        if not clock_topic.startswith('/'):
            raise ValueError(f'clock topic {clock_topic!r} must be fully qualified (start with /)')
        self.node = node
        self.writer = writer
        self.only = set(topics) if topics else None
        self.use_sim_time = use_sim_time
        self.clock_topic = clock_topic
        if self.only is not None and use_sim_time:
            self.only.add(clock_topic)
        self.sim_time_ns = 0
        # Messages the middleware received after this instant [ns, system clock] are not
        # recorded: set at a stop, so the backlog of a lagging recorder is still written.
        self.stop_ns = NOT_STOPPED
        self._subscriptions: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._timer = node.create_timer(discovery_period, self.discover)

    @property
    def recorded_topics(self) -> list[str]:
        return sorted(self._subscriptions)

    def discover(self) -> None:
        """Subscribe to topics seen for the first time."""
        # The clock first: messages before it have no sim time to be logged at.
        topics = sorted(self.node.get_topic_names_and_types(),
                        key=lambda entry: entry[0] != self.clock_topic)
        for name, types in topics:
            if name in self._subscriptions or name in self._skipped:
                continue
            if self.only is not None and name not in self.only:
                continue
            publishers = [p for p in self.node.get_publishers_info_by_topic(name)
                          if p.node_name != self.node.get_name()]
            if not publishers:
                continue  # a subscription only; nothing to record yet
            type_name = types[0]
            if self.use_sim_time and name == self.clock_topic and type_name != CLOCK_TYPE:
                self.node.get_logger().error(
                    f'clock topic {name} is {type_name}, not {CLOCK_TYPE}: no sim time to log '
                    f'at (messages are logged at 0)')
            try:
                cls = message_class(type_name)
                profiles = [p.qos_profile for p in publishers]
                type_hash = str(publishers[0].topic_type_hash or '')
                self.writer.add_topic(name, type_name, qos_profiles(profiles), type_hash)
            except (ImportError, AttributeError, FileNotFoundError, ValueError) as exc:
                self.node.get_logger().warning(f'not recording {name} ({type_name}): {exc}')
                self._skipped.add(name)
                continue
            self._subscriptions[name] = self.node.create_subscription(
                cls, name, self._callback(name, type_name), subscription_qos(profiles), raw=True)
            self.node.get_logger().debug(f'recording {name} ({type_name})')

    def _callback(self, topic: str, type_name: str):
        write = self.writer.write
        if self.use_sim_time and topic == self.clock_topic and type_name == CLOCK_TYPE:
            from rclpy.serialization import deserialize_message
            from rosgraph_msgs.msg import Clock

            def on_clock(data: bytes, info: Mapping[str, Any]) -> None:
                if info['received_timestamp'] <= self.stop_ns:
                    stamp = deserialize_message(data, Clock).clock
                    self.sim_time_ns = stamp.sec * 10**9 + stamp.nanosec
                    write(topic, data, self.sim_time_ns, info['source_timestamp'])
            return on_clock
        if self.use_sim_time:
            def on_message(data: bytes, info: Mapping[str, Any]) -> None:
                if info['received_timestamp'] <= self.stop_ns:
                    write(topic, data, self.sim_time_ns, info['source_timestamp'])
            return on_message

        def on_message_wall(data: bytes, info: Mapping[str, Any]) -> None:
            received = info['received_timestamp']
            if received <= self.stop_ns:
                write(topic, data, received, info['source_timestamp'])
        return on_message_wall


def record(folder: str | Path, topics: Iterable[str] | None = None,
           stop: threading.Event | None = None, ready_file: str | Path | None = None,
           use_sim_time: bool = False, clock_topic: str = '/clock',
           flush_period: float = FLUSH_PERIOD, drain_limit: float = DRAIN_LIMIT,
           min_free: int = MIN_FREE) -> Path:
    """Record until ``stop`` is set or SIGINT/SIGTERM/SIGHUP arrives; return the bag folder.

    At the stop, what the middleware had received by then but the executor had not yet taken
    (a recorder that lags on a loaded machine) is still written, for up to ``drain_limit``
    seconds; a second signal cuts that short.

    :param ready_file: written (with the pid) once the first message is recorded.
    :param flush_period: wall-clock seconds between writes to disk (a crash loses at most this,
        plus what the executor had not yet taken).
    :param min_free: bytes that must stay free on the folder's file system (checked before the
        first write and after every flush).
    :raises RecordingStopped: when the disk fills, turns read-only or falls below ``min_free``
        (after the bag is closed: whole, with what was flushed before).
    :raises OSError: when the folder cannot be made or written at the start.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    if not flush_period > 0:
        raise ValueError(f'flush period must be > 0 s, got {flush_period!r}')
    if not clock_topic.startswith('/'):
        raise ValueError(f'clock topic {clock_topic!r} must be fully qualified (start with /)')
    if min_free < 0:
        raise ValueError(f'min free space must be >= 0 bytes, got {min_free!r}')
    system = _existing(folder)
    if os.statvfs(system).f_flag & os.ST_RDONLY:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(folder))
    free = free_bytes(folder)
    if free < min_free:
        raise OSError(errno.ENOSPC, f'{free / 2**20:.1f} MB free on the file system of {folder}, '
                      f'less than the {min_free / 2**20:.1f} MB the recording keeps free')
    stop = stop or threading.Event()
    hurry = threading.Event()
    writer = BagWriter(folder)
    stopped: str | None = None
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'],
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(RECORDER_NODE, start_parameter_services=False)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, lambda *_: (hurry if stop.is_set() else stop).set())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    next_flush = time.monotonic() + flush_period

    def spin() -> None:
        nonlocal next_flush, stopped
        executor.spin_once(timeout_sec=min(0.1, flush_period))
        if time.monotonic() >= next_flush:
            try:
                writer.flush()
            except OSError as exc:
                stopped = f'{_describe(exc)} ({exc})'
                return
            free = free_bytes(writer.folder)
            if free < min_free:
                stopped = (f'{free / 2**20:.1f} MB left free, less than the '
                           f'{min_free / 2**20:.1f} MB the recording keeps free')
            next_flush = time.monotonic() + flush_period

    try:
        recorder = GraphRecorder(node, writer, topics, use_sim_time=use_sim_time,
                                 clock_topic=clock_topic)
        while not stop.is_set() and rclpy.ok() and stopped is None:
            spin()
            if ready_file and writer.message_count:
                Path(ready_file).write_text(str(os.getpid()))
                ready_file = None
        # The backlog: taken until nothing received before the stop has come for a while.
        recorder.stop_ns = time.time_ns()
        deadline = time.monotonic() + drain_limit
        count, quiet_since = writer.message_count, time.monotonic()
        while (not hurry.is_set() and rclpy.ok() and time.monotonic() < deadline
               and stopped is None):
            spin()
            if writer.message_count != count:
                count, quiet_since = writer.message_count, time.monotonic()
            elif time.monotonic() - quiet_since > DRAIN_QUIET:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            writer.close()
        except OSError as exc:
            stopped = stopped or f'{_describe(exc)} ({exc})'
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
    if stopped is not None:
        raise RecordingStopped(
            f'stopped recording: {stopped}; {writer.folder} is a whole bag of the '
            f'{writer.written_count} messages written before', writer.folder,
            writer.written_count)
    return writer.folder


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ccpr_ros.ros.bag.recorder FOLDER [...]``: record until Ctrl-C/SIGTERM/SIGHUP."""
    parser = argparse.ArgumentParser(prog='python -m ccpr_ros.ros.bag.recorder',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('folder', help='bag folder to create (must not exist or be empty)')
    parser.add_argument('--topics', nargs='*', help='fully qualified topics (default: all)')
    parser.add_argument('--ready-file', help='write the pid here once the first message is in')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='log time is the sim time of the clock topic (as ros2 bag record '
                             '--use-sim-time)')
    parser.add_argument('--clock-topic', default='/clock',
                        help='clock topic followed with --use-sim-time (default: %(default)s)')
    parser.add_argument('--flush-period', type=float, default=FLUSH_PERIOD,
                        help='seconds between writes to disk; a crash loses at most about this '
                             '(default: %(default)s)')
    parser.add_argument('--min-free', type=float, default=MIN_FREE / 2**20, metavar='MB',
                        help='stop when less is free on the disk (default: %(default)g MB)')
    args = parser.parse_args(argv)
    try:
        folder = record(args.folder, args.topics, ready_file=args.ready_file,
                        use_sim_time=args.use_sim_time, clock_topic=args.clock_topic,
                        flush_period=args.flush_period, min_free=int(args.min_free * 2**20))
    except (FileExistsError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except RecordingStopped as exc:
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_STOPPED
    except OSError as exc:
        print(f'error: cannot write the recording: {exc}', file=sys.stderr)
        return 1
    print(f'recorded {folder}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
