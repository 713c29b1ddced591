# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_replay FOLDER``: fly a recording of ``ccpr_record`` again.

Publishes the recorded commands (``carrier_goal``, ``carrier_path``, ``cmd_vel``,
``camera_target``) in their recorded order and spacing (``--speed`` scales it), each header stamp
moved by the same offset (the time between recording and replay), so a tracked subject keeps the
spacing of its stamps, and a goal sent without a stamp stays without. Every subscriber gets every
command: it starts once its publishers have matched every subscriber the graph names (the
trajectory generator, a recorder) and the trajectory generator reports on ``/diagnostics`` that it
has matched them too (a command sent before that would be lost to it; a graph without one is waited
for ``--wait`` seconds, with a warning), keeps every command in their history for a subscriber that
falls behind, and leaves once all are acknowledged. The same commands give the same reference
(``ccpr_ros.core.motion.commands``). ``--use-sim-time`` paces the replay on the graph's clock
(``/<namespace>/clock``) and moves the stamps into it: for a graph on sim time (lockstep), whose
clock runs at whatever pace the host allows, with a recording made with ``ccpr_record
--use-sim-time``; a stamped command then goes out half a second before its moved stamp and the
trajectory generator holds it to the tick its stamp names (plus its ``command_delay``), so the
replay repeats the recorded reference tick for tick.

The bag is read twice, one message at a time (nothing is loaded whole or decoded: stamps are moved
in the CDR bytes): a first pass checks it and counts the commands, the second sends them. A bag
cut short in a write is read in file order up to its first torn record; a path that is not a
regular file (a FIFO) or not MCAP, or an MCAP whose records cannot be read, is refused with one
line, as are a gap between two commands longer than ``--max-gap`` (600 s of replay) and a stamp
that cannot be moved (the moved stamp's seconds must fit a ROS time, 0 .. 2**31 - 1). Exit codes:
0 replayed, 2 bad arguments, no commands in the file, or a file refused, 4 when nothing subscribes
(no graph in this ROS domain)."""

from __future__ import annotations

import argparse
from collections import Counter
import dataclasses
import heapq
import os
import struct
import sys
import time
from typing import Iterator, Sequence

from ccpr_ros.ros.graph import namespace_argument
from ccpr_ros.tools.record import COMMAND_TOPICS

EXIT_NO_GRAPH = 4
_SAME_CLOCK = 10_000_000_000  # [ns] a stamp this close before its log time is of its clock
_LEAD = 500_000_000  # [ns] sim time: a stamped command goes out this long before its stamp
_SETTLE = 1.0  # [s] after the subscribers are seen, before the first command
_MATCH = 2.0  # [s] at least, for the publishers to match the subscribers the graph names
_ACKED = 5.0  # [s] at the end, for the subscribers to acknowledge the last commands
_HISTORY = 1000  # most commands of one topic a publisher keeps for a reader that falls behind
MAX_GAP = 600.0  # [s] of replay between two commands, at most (--max-gap)
_READ_AHEAD = 10_000  # commands held to send a stamped one ahead of its log time (sim time)
_STAMP = struct.Struct('<iI'), struct.Struct('>iI')  # header stamp (sec, nanosec), LE / BE CDR
_MAX_STAMP = (2**31 - 1) * 1_000_000_000 + 999_999_999  # [ns] the latest ROS time (int32 sec)


class BagRefused(Exception):
    """The bag cannot be replayed; the message says why in one line."""


def commands(folder: str, namespace: str) -> Iterator[tuple[str, int, bytes, str]]:
    """The recorded commands, one at a time: ``(relative topic, log time [ns], CDR bytes,
    type)``, in log-time order (file order for a bag cut short in a write)."""
    from ccpr_ros.ros.bag.reader import raw_messages

    prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
    wanted = {f'{prefix}/{name}': name for name in COMMAND_TOPICS}
    for topic, type_name, log_time, data in raw_messages(folder, list(wanted)):
        yield wanted[topic], log_time, data, type_name


def load(folder: str, namespace: str) -> list[tuple[str, int, bytes, str]]:
    """All recorded commands as a list sorted by log time (for tests and small bags; the replay
    itself streams, :func:`commands`)."""
    return sorted(commands(folder, namespace), key=lambda m: m[1])


def stamp_of(data: bytes) -> int:
    """The header stamp [ns] of a stamped message's CDR bytes (the header comes first)."""
    sec, nanosec = _STAMP[data[1] == 0].unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def with_stamp(data: bytes, stamp: int) -> bytes:
    """``data`` with its header stamp set to ``stamp`` [ns] (0 .. :data:`_MAX_STAMP`)."""
    sec, nanosec = divmod(stamp, 1_000_000_000)
    return data[:4] + _STAMP[data[1] == 0].pack(sec, nanosec) + data[12:]


@dataclasses.dataclass
class Scan:
    """What the first pass over a bag found."""

    counts: Counter = dataclasses.field(default_factory=Counter)  # commands by topic
    types: dict = dataclasses.field(default_factory=dict)  # topic -> type name
    stamped: dict = dataclasses.field(default_factory=dict)  # topic -> header first
    first_log: int | None = None  # [ns] the earliest log time
    zero: int | None = None  # [ns] the replay's zero: first log time or an earlier stamp
    stamps: tuple[int, int] | None = None  # [ns] the earliest and latest nonzero stamp
    gap: tuple[int, int] = (0, 0)  # [ns] the longest gap between commands, and where it ends

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def _has_header(type_name: str) -> bool:
    from ccpr_ros.ros.bag.schema import message_class

    fields = message_class(type_name).get_fields_and_field_types()
    return bool(fields) and next(iter(fields.items())) == ('header', 'std_msgs/Header')


def scan(folder: str, namespace: str) -> Scan:
    """Read the bag once, keeping only counts and extremes (:class:`Scan`).

    :raises BagRefused: if the file is not a readable bag, or a message cannot be read.
    """
    from mcap.exceptions import McapError

    from ccpr_ros.ros.bag.reader import READ_ERRORS
    from ccpr_ros.ros.bag.rosbag2 import NotABagError

    found = Scan()
    latest = None
    try:
        for topic, log_time, data, type_name in commands(folder, namespace):
            if topic not in found.types:
                found.types[topic] = type_name
                found.stamped[topic] = _has_header(type_name)
            found.counts[topic] += 1
            if latest is not None and log_time - latest > found.gap[0]:
                found.gap = (log_time - latest, log_time)
            latest = log_time if latest is None else max(latest, log_time)
            if found.first_log is None or log_time < found.first_log:
                found.first_log = log_time
            stamp = stamp_of(data) if found.stamped[topic] else 0
            if stamp:
                low, high = found.stamps or (stamp, stamp)
                found.stamps = (min(low, stamp), max(high, stamp))
                if 0 < log_time - stamp < _SAME_CLOCK:
                    found.zero = stamp if found.zero is None else min(found.zero, stamp)
    except NotABagError as exc:
        raise BagRefused(str(exc)) from None
    except (McapError, ImportError, AttributeError) + READ_ERRORS as exc:
        raise BagRefused(f'{folder} is not a readable bag: {type(exc).__name__}: '
                         f'{str(exc)[:200]}') from None
    if found.first_log is not None:
        found.zero = found.first_log if found.zero is None else min(found.zero, found.first_log)
    return found


def replay(folder: str, namespace: str = 'ccpr', speed: float = 1.0, wait: float = 10.0,
           quiet: bool = False, use_sim_time: bool = False, max_gap: float = MAX_GAP) -> int:
    """Publish the recording (module docstring); return the exit code."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile

    from ccpr_ros.ros import diagnostics, qos
    from ccpr_ros.ros.graph import clock_topic
    from ccpr_ros.ros.bag.schema import message_class

    try:
        found = scan(folder, namespace)
    except BagRefused as exc:
        print(f'ccpr_replay: error: {exc}', file=sys.stderr)
        return 2
    if not found.total:
        print(f'ccpr_replay: error: no {", ".join(COMMAND_TOPICS)} in {folder}', file=sys.stderr)
        return 2
    if found.gap[0] / speed > max_gap * 1e9:
        print(f'ccpr_replay: error: {found.gap[0] * 1e-9:.6g} s between two commands (the '
              f'later at log time {found.gap[1] * 1e-9:.3f} s) would take '
              f'{found.gap[0] * 1e-9 / speed:.6g} s to replay, more than --max-gap '
              f'{max_gap:g} s', file=sys.stderr)
        return 2
    clock = ['-r', f'/clock:={clock_topic(namespace)}'] if use_sim_time else []
    rclpy.init(args=['--ros-args', '--disable-rosout-logs', *clock])
    node = rclpy.create_node(f'ccpr_replay_{os.getpid()}', namespace=namespace,
                             start_parameter_services=False, parameter_overrides=[
                                 Parameter('use_sim_time', value=use_sim_time)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        types = {topic: message_class(type_name) for topic, type_name in found.types.items()}
        deadline = time.monotonic() + wait
        # The trajectory generator reports how many publishers each of its command topics has
        # matched: heard before the publishers exist, it confirms it has matched each of them
        # (a command sent before it has is lost to it, see diagnostics.ConsumerMatch).
        consumer = diagnostics.ConsumerMatch(node)
        while not consumer.heard() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not consumer.heard():
            print(f'ccpr_replay: warning: no /diagnostics from /{consumer.consumer} after '
                  f'{wait:.0f} s: cannot confirm that it hears every command', file=sys.stderr)
        # the command QoS with a history for each topic's commands (at most _HISTORY, the
        # recorder's depth, so a long recording does not hold them all): a reliable reader that
        # falls behind (a recorder on a loaded host) is re-sent what it missed, not only the newest
        counts = found.counts
        publishers = {}
        for topic, cls in types.items():
            if topic in consumer.counts:
                consumer.expect(topic)
            publishers[topic] = node.create_publisher(cls, topic, QoSProfile(
                history=qos.COMMAND_PUB.history, depth=min(counts[topic], _HISTORY),
                reliability=qos.COMMAND_PUB.reliability, durability=qos.COMMAND_PUB.durability))

        # publishers created after a consumer that never reported still get a moment to match
        deadline = max(deadline, time.monotonic() + _MATCH)

        def unmatched() -> list[str]:  # topics with a subscriber not matched yet, either way
            return [p.topic_name for p in publishers.values() if p.get_subscription_count()
                    < max(1, node.count_subscribers(p.topic_name))] + [
                        f'{node.resolve_topic_name(t)} (by /{consumer.consumer})'
                        for t in consumer.unmatched()]

        # every subscriber the graph names (the trajectory generator, a recorder ...), or, at
        # the deadline, at least one on each topic
        while missing := unmatched():
            if time.monotonic() > deadline:
                if all(p.get_subscription_count() for p in publishers.values()):
                    print(f'ccpr_replay: warning: not every subscriber of {", ".join(missing)} '
                          f'matched after {wait:.0f} s: replaying to those that did',
                          file=sys.stderr)
                    break
                missing = [p.topic_name for p in publishers.values()
                           if not p.get_subscription_count()]
                print(f'ccpr_replay: error: nothing subscribes to {", ".join(missing)} after '
                      f'{wait:.0f} s: is the graph running in namespace {namespace!r} and '
                      f"ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}?", file=sys.stderr)
                return EXIT_NO_GRAPH
            executor.spin_once(timeout_sec=0.05)
        clock = node.get_clock()
        while use_sim_time and clock.now().nanoseconds == 0:  # the graph's clock not yet heard
            if time.monotonic() > deadline:
                print(f'ccpr_replay: error: no clock on {clock_topic(namespace)} after '
                      f'{wait:.0f} s: is the graph on sim time?', file=sys.stderr)
                return EXIT_NO_GRAPH
            executor.spin_once(timeout_sec=0.05)
        # the same for the subscribers that do not report (a recorder): a moment for them to
        # match the publishers they were matched by
        settle = time.monotonic() + _SETTLE
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        # The replay's zero: the first log time, or an earlier stamp of the same clock (a
        # recorder logs after the sender stamps), so no moved stamp lies before the start.
        first = found.zero
        lead = _LEAD if use_sim_time and speed == 1.0 else 0
        start_ns = clock.now().nanoseconds + lead
        offset = start_ns - first  # recorded stamps move by this
        if found.stamps is not None:
            for stamp in found.stamps:
                if not 0 <= stamp + offset <= _MAX_STAMP:
                    sec, nanosec = divmod(stamp, 1_000_000_000)
                    print(f'ccpr_replay: error: the stamp {sec}.{nanosec:09d} s cannot be moved '
                          f'by {offset * 1e-9:+.3f} s (to the replay\'s clock): a ROS time\'s '
                          f'seconds must lie in 0 .. {2**31 - 1}; nothing was sent',
                          file=sys.stderr)
                    return 2
        if use_sim_time:  # the graph's clock: a lockstep graph runs at the host's pace
            def now() -> int:
                return clock.now().nanoseconds
        else:  # the wall clock, monotonic (a system clock step must not bunch the commands)
            mono = time.monotonic_ns() - start_ns

            def now() -> int:
                return time.monotonic_ns() - mono
        total = found.total
        sent = 0

        def send(due: int, topic: str, data: bytes) -> None:
            nonlocal sent
            while (left := due - now()) > 0:
                executor.spin_once(timeout_sec=0.001 if use_sim_time else min(0.01, left * 1e-9))
            publishers[topic].publish(data)
            sent += 1
            if not quiet and (sent % 50 == 1 or sent == total):
                print(f'{sent}/{total} commands', file=sys.stderr)

        # Sent in order of their due times: a stamped command may be due before commands
        # logged earlier (``lead``), so a bounded window of commands read ahead is kept sorted.
        window: list[tuple[int, int, str, bytes]] = []
        behind = lead + _SAME_CLOCK if lead else 0  # [ns] how much earlier a later one is due
        for k, (topic, log_time, data, _) in enumerate(commands(folder, namespace)):
            due = start_ns + int((log_time - first) / speed)
            if found.stamped.get(topic) and (stamp := stamp_of(data)):
                moved = stamp + offset
                data = with_stamp(data, moved)
                if lead:
                    # out ahead of its stamp: the trajectory generator holds it to its stamp
                    # plus ``command_delay``, the tick it took it at in the recording, however
                    # late the recorder logged it and however this process lags the clock
                    due = min(due, moved - lead)
            heapq.heappush(window, (due, k, topic, data))
            horizon = start_ns + int((log_time - first) / speed) - behind
            while window and (window[0][0] <= horizon or len(window) > _READ_AHEAD):
                entry = heapq.heappop(window)
                send(entry[0], entry[2], entry[3])
        while window:
            entry = heapq.heappop(window)
            send(entry[0], entry[2], entry[3])
        # every matched subscriber has every command before this process leaves
        for publisher in publishers.values():
            if not publisher.wait_for_all_acked(Duration(seconds=_ACKED)):
                print(f'ccpr_replay: warning: a subscriber of {publisher.topic_name} did not '
                      f'acknowledge every command within {_ACKED:.0f} s', file=sys.stderr)
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ccpr_replay``."""
    parser = argparse.ArgumentParser(prog='ccpr_replay', description=__doc__.split('\n\n')[0])
    parser.add_argument('folder', help='a bag folder (or .mcap file) of ccpr_record')
    parser.add_argument('--namespace', default='ccpr', type=namespace_argument,
                        help='graph namespace (default: ccpr)')
    parser.add_argument('--speed', type=float, default=1.0, help='replay speed (default 1)')
    parser.add_argument('--wait', type=float, default=10.0,
                        help='seconds to wait for subscribers (default 10)')
    parser.add_argument('--quiet', action='store_true')
    parser.add_argument('--max-gap', type=float, default=MAX_GAP, metavar='S',
                        help='refuse a recording with a longer wait between two commands, in '
                        'seconds of replay (default %(default)g)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help="pace on the graph's clock /<namespace>/clock (a graph on sim time; "
                        'record it with ccpr_record --use-sim-time)')
    args = parser.parse_args(argv)
    if not args.speed > 0.0 or args.speed == float('inf'):
        print(f'ccpr_replay: error: --speed must be > 0 and finite, got {args.speed}',
              file=sys.stderr)
        return 2
    if not args.max_gap > 0.0:
        print(f'ccpr_replay: error: --max-gap must be > 0 s, got {args.max_gap}', file=sys.stderr)
        return 2
    try:
        return replay(args.folder, args.namespace, args.speed, args.wait, args.quiet,
                      args.use_sim_time, args.max_gap)
    except FileNotFoundError as exc:
        print(f'ccpr_replay: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
