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
replay repeats the recorded reference tick for tick. Exit codes: 0 replayed, 2 bad arguments or no
commands in the file, 4 when nothing subscribes (no graph in this ROS domain)."""

from __future__ import annotations

import argparse
from collections import Counter
import os
import sys
import time
from typing import Sequence

from ccpr_ros.tools.record import COMMAND_TOPICS

EXIT_NO_GRAPH = 4
_SAME_CLOCK = 10_000_000_000  # [ns] a stamp this close before its log time is of its clock
_LEAD = 500_000_000  # [ns] sim time: a stamped command goes out this long before its stamp
_SETTLE = 1.0  # [s] after the subscribers are seen, before the first command
_MATCH = 2.0  # [s] at least, for the publishers to match the subscribers the graph names
_ACKED = 5.0  # [s] at the end, for the subscribers to acknowledge the last commands
_HISTORY = 1000  # most commands of one topic a publisher keeps for a reader that falls behind


def load(folder: str, namespace: str) -> list[tuple[str, int, bytes, str]]:
    """The recorded commands: ``(relative topic, log time [ns], CDR bytes, type)``, in order."""
    from mcap.reader import make_reader

    from ccpr_ros.ros.bag.rosbag2 import bag_file
    prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
    wanted = {f'{prefix}/{name}': name for name in COMMAND_TOPICS}
    out = []
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(topics=list(wanted)):
            out.append((wanted[channel.topic], message.log_time, message.data, schema.name))
    return sorted(out, key=lambda m: m[1])


def replay(folder: str, namespace: str = 'ccpr', speed: float = 1.0, wait: float = 10.0,
           quiet: bool = False, use_sim_time: bool = False) -> int:
    """Publish the recording (module docstring); return the exit code."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rclpy.serialization import deserialize_message

    from ccpr_ros.ros import conversions, diagnostics, qos
    from ccpr_ros.ros.graph import clock_topic
    from ccpr_ros.ros.bag.schema import message_class

    messages = load(folder, namespace)
    if not messages:
        print(f'ccpr_replay: error: no {", ".join(COMMAND_TOPICS)} in {folder}', file=sys.stderr)
        return 2
    clock = ['-r', f'/clock:={clock_topic(namespace)}'] if use_sim_time else []
    rclpy.init(args=['--ros-args', '--disable-rosout-logs', *clock])
    node = rclpy.create_node(f'ccpr_replay_{os.getpid()}', namespace=namespace,
                             start_parameter_services=False, parameter_overrides=[
                                 Parameter('use_sim_time', value=use_sim_time)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        types = {topic: message_class(type_name) for topic, _, _, type_name in messages}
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
        counts = Counter(topic for topic, _, _, _ in messages)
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
        loaded = []  # (topic, log time, message, its stamp [ns] or 0)
        for topic, log_time, data, _ in messages:
            msg = deserialize_message(data, types[topic])
            header = getattr(msg, 'header', None)
            stamp = conversions.nanoseconds(header.stamp) if header else 0
            loaded.append((topic, log_time, msg, stamp))
        # The replay's zero: the first log time, or an earlier stamp of the same clock (a
        # recorder logs after the sender stamps), so no moved stamp lies before the start.
        first = min([messages[0][1]] + [stamp for _, log_time, _, stamp in loaded
                                        if 0 < log_time - stamp < _SAME_CLOCK])
        lead = _LEAD if use_sim_time and speed == 1.0 else 0
        start_ns = clock.now().nanoseconds + lead
        offset = start_ns - first  # recorded stamps move by this
        if use_sim_time:  # the graph's clock: a lockstep graph runs at the host's pace
            def now() -> int:
                return clock.now().nanoseconds
        else:  # the wall clock, monotonic (a system clock step must not bunch the commands)
            mono = time.monotonic_ns() - start_ns

            def now() -> int:
                return time.monotonic_ns() - mono
        schedule = []
        for topic, log_time, msg, stamp in loaded:
            due = start_ns + int((log_time - first) / speed)
            if stamp:
                moved = stamp + offset
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(moved, 1_000_000_000)
                if lead:
                    # out ahead of its stamp: the trajectory generator holds it to its stamp
                    # plus ``command_delay``, the tick it took it at in the recording, however
                    # late the recorder logged it and however this process lags the clock
                    due = min(due, moved - lead)
            schedule.append((due, len(schedule), topic, msg))
        schedule.sort(key=lambda entry: entry[:2])
        for k, (due, _, topic, msg) in enumerate(schedule):
            while (left := due - now()) > 0:
                executor.spin_once(timeout_sec=0.001 if use_sim_time else min(0.01, left * 1e-9))
            publishers[topic].publish(msg)
            if not quiet and (k % 50 == 0 or k == len(messages) - 1):
                print(f'{k + 1}/{len(messages)} commands', file=sys.stderr)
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
    parser.add_argument('--namespace', default='ccpr', help='graph namespace (default: ccpr)')
    parser.add_argument('--speed', type=float, default=1.0, help='replay speed (default 1)')
    parser.add_argument('--wait', type=float, default=10.0,
                        help='seconds to wait for subscribers (default 10)')
    parser.add_argument('--quiet', action='store_true')
    parser.add_argument('--use-sim-time', action='store_true',
                        help="pace on the graph's clock /<namespace>/clock (a graph on sim time; "
                        'record it with ccpr_record --use-sim-time)')
    args = parser.parse_args(argv)
    if not args.speed > 0.0:
        print(f'ccpr_replay: error: --speed must be > 0, got {args.speed}', file=sys.stderr)
        return 2
    try:
        return replay(args.folder, args.namespace, args.speed, args.wait, args.quiet,
                      args.use_sim_time)
    except FileNotFoundError as exc:
        print(f'ccpr_replay: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
