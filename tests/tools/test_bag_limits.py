# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_record`` and ``ccpr_replay`` at the edges of their files:

* recording into a read-only folder is one line and exit 1; onto a disk that fills (a real 2 MB
  tmpfs, skipped where mounting is not permitted) or falls below ``--min-free``, the recording
  stops with one line and exit 3, and the bag is whole: its summary, the messages a reader gets
  and ``metadata.yaml`` all count the same;
* replay refuses with one line what is not a bag (random bytes, an MCAP of garbage, a FIFO named
  ``x.mcap``: at once, not hanging), a 1e9 s gap, a stamp at 2**31 - 1 s it cannot move (nothing
  sent); replays a bag cut short in file order; and streams: both passes over 100,000 ``cmd_vel``
  grow the resident memory by about 1 MB, one list of the same commands by 24 MB."""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import threading
import sys
import time

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')
pytest.importorskip('mcap')

from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from ccpr_ros.ros import qos  # noqa: E402
from ccpr_ros.ros.bag.reader import is_whole, raw_messages, topic_summary  # noqa: E402
from ccpr_ros.ros.bag.rosbag2 import bag_file, BagWriter  # noqa: E402
from ccpr_ros.tools import replay  # noqa: E402
from ccpr_ros.tools.graph_session import executable, ros_environment, stop_process  # noqa: E402

NAMESPACE = 'lim'
GOAL_TOPIC = f'/{NAMESPACE}/carrier_goal'
POINT = 'geometry_msgs/msg/PointStamped'


def _mount(path: Path, options: str) -> None:
    path.mkdir()
    result = subprocess.run(['mount', '-t', 'tmpfs', '-o', options, 'tmpfs', str(path)],
                            capture_output=True, text=True)
    if result.returncode:
        pytest.skip(f'cannot mount a small tmpfs here: {result.stderr.strip()}')


@pytest.fixture
def small_disk(tmp_path):
    """A real 2 MB file system."""
    disk = tmp_path / 'disk'
    _mount(disk, 'size=2m')
    yield disk
    subprocess.run(['umount', '-l', str(disk)], capture_output=True)


@pytest.fixture
def read_only_disk(tmp_path):
    disk = tmp_path / 'ro'
    _mount(disk, 'ro,size=1m')
    yield disk
    subprocess.run(['umount', '-l', str(disk)], capture_output=True)


def _one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and 'Traceback' not in text, text
    return lines[0]


# -- ccpr_record ---------------------------------------------------------------------------------

def test_record_into_a_read_only_folder_is_one_line(read_only_disk):
    result = subprocess.run([executable('ccpr_record'), str(read_only_disk / 'bag')],
                            env=ros_environment(), capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stderr
    assert 'Read-only file system' in _one_line(result.stderr)


def test_record_into_a_read_only_folder_is_one_line_without_mounting(tmp_path, monkeypatch,
                                                                     capsys):
    import errno

    from ccpr_ros.tools import record

    def refuse(self, *args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))
    monkeypatch.setattr(Path, 'mkdir', refuse)
    assert record.main([str(tmp_path / 'bag')]) == 1
    assert 'Read-only file system' in _one_line(capsys.readouterr().err)


def _big_path(rng) -> PathMsg:
    """A carrier_path of 1000 random poses (~90 kB that lz4 cannot shrink)."""
    msg = PathMsg()
    msg.header.frame_id = 'world'
    for x, y, z in rng.uniform(-1.0, 1.0, (1000, 3)):
        pose = PoseStamped()
        pose.header.frame_id = 'world'
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
        msg.poses.append(pose)
    return msg


def _record_until_it_stops(ros, folder: Path, tmp_path: Path, *options: str
                           ) -> subprocess.CompletedProcess:
    """Run ccpr_record into ``folder`` and publish big paths until it exits by itself."""
    ready = tmp_path / 'ready'
    recorder = subprocess.Popen(
        [executable('ccpr_record'), str(folder), '--namespace', NAMESPACE, '--commands-only',
         '--ready-file', str(ready), *options], env=ros_environment(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        paths = ros.probe.create_publisher(PathMsg, f'/{NAMESPACE}/carrier_path',
                                           qos.COMMAND_PUB)
        rng = np.random.default_rng(3)
        sent = [serialize_message(_big_path(rng)) for _ in range(40)]  # 3.6 MB, all different
        deadline = time.monotonic() + 90.0
        k = 0
        while recorder.poll() is None:
            assert time.monotonic() < deadline, 'the recorder did not stop by itself'
            paths.publish(sent[k % len(sent)])
            k += 1
            ros.spin_for(0.05)
        out, err = recorder.communicate(timeout=10)
        return subprocess.CompletedProcess(recorder.args, recorder.returncode, out, err)
    finally:
        stop_process(recorder)


def _assert_whole(folder: Path) -> int:
    """The bag's readers agree; return its message count."""
    assert is_whole(folder)
    count = sum(1 for _ in raw_messages(folder))
    from mcap.reader import make_reader
    with bag_file(folder).open('rb') as stream:
        assert make_reader(stream).get_summary().statistics.message_count == count
    assert sum(n for _, n in topic_summary(folder).values()) == count
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == count
    return count


def test_a_full_disk_stops_the_recording_with_a_whole_bag(ros, small_disk, tmp_path):
    result = _record_until_it_stops(ros, small_disk / 'bag', tmp_path, '--min-free', '0')
    assert result.returncode == 3, result.stderr
    line = _one_line(result.stderr)
    assert 'the disk is full' in line, line
    count = _assert_whole(small_disk / 'bag')
    assert count >= 1 and f'of the {count} messages written before' in line


def test_free_space_below_the_limit_stops_the_recording(ros, small_disk, tmp_path):
    result = _record_until_it_stops(ros, small_disk / 'bag', tmp_path, '--min-free', '1')
    assert result.returncode == 3, result.stderr
    line = _one_line(result.stderr)
    assert 'MB left free, less than the 1.0 MB' in line, line
    _assert_whole(small_disk / 'bag')
    assert os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize > 0


# -- ccpr_replay: what is not a bag --------------------------------------------------------------

def _goal(x: float, stamp_ns: int = 0) -> bytes:
    msg = PointStamped()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.point.x, msg.point.y, msg.point.z = x, 0.9, -0.9
    return serialize_message(msg)


def _bag(folder: Path, goals: list[tuple[int, bytes]], per_flush: int = 1000) -> Path:
    writer = BagWriter(folder)
    writer.add_topic(GOAL_TOPIC, POINT)
    for k, (log_time, data) in enumerate(goals):
        writer.write(GOAL_TOPIC, data, log_time, log_time)
        if k % per_flush == per_flush - 1:
            writer.flush()
    writer.close()
    return folder


def test_random_bytes_are_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / 'random.mcap'
    path.write_bytes(os.urandom(100_000))
    assert replay.main([str(path), '--namespace', NAMESPACE]) == 2
    assert 'is not an MCAP file' in _one_line(capsys.readouterr().err)


def test_an_mcap_of_garbage_is_refused_in_one_line(tmp_path, capsys):
    from mcap.writer import MCAP0_MAGIC

    rng = np.random.default_rng(1)
    path = tmp_path / 'garbage.mcap'  # the magic, then garbage
    path.write_bytes(MCAP0_MAGIC + rng.bytes(100_000))
    assert replay.main([str(path), '--namespace', NAMESPACE]) == 2
    assert 'no carrier_goal' in _one_line(capsys.readouterr().err)
    # a whole bag (its summary intact) whose chunks were overwritten
    folder = _bag(tmp_path / 'bag', [(10**9 + k, _goal(k)) for k in range(3000)])
    file = bag_file(folder)
    data = bytearray(file.read_bytes())
    data[200:len(data) // 2] = rng.bytes(len(data) // 2 - 200)
    file.write_bytes(bytes(data))
    assert replay.main([str(folder), '--namespace', NAMESPACE]) == 2
    assert 'is not a readable bag' in _one_line(capsys.readouterr().err)


def test_a_fifo_named_x_mcap_is_refused_at_once(tmp_path):
    fifo = tmp_path / 'x.mcap'
    os.mkfifo(fifo)
    for path in (fifo, tmp_path):
        started = time.monotonic()
        result = subprocess.run([executable('ccpr_replay'), str(path)], env=ros_environment(),
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stderr
        assert 'not a regular file' in _one_line(result.stderr)
        assert time.monotonic() - started < 30.0


def test_a_gap_of_1e9_s_is_refused(tmp_path, capsys):
    folder = _bag(tmp_path / 'bag', [(10**9, _goal(1.0)), (10**9 + 10**18, _goal(1.1))])
    assert replay.main([str(folder), '--namespace', NAMESPACE]) == 2
    line = _one_line(capsys.readouterr().err)
    assert '1e+09 s between two commands' in line and 'more than --max-gap 600 s' in line
    # at 2e6 times the speed it is 500 s: taken (nothing subscribes here: exit 4, not 2)
    assert replay.scan(str(folder), NAMESPACE).gap[0] == 10**18


# -- ccpr_replay through DDS ---------------------------------------------------------------------

def _replay_to_probe(ros, folder: Path) -> tuple[int, list]:
    received = ros.listen(PointStamped, GOAL_TOPIC, qos.STATE_SUB)
    result = {}
    thread = threading.Thread(target=lambda: result.update(code=replay.replay(
        str(folder), NAMESPACE, wait=2.0, quiet=True)))
    thread.start()
    deadline = time.monotonic() + 60.0
    while thread.is_alive():
        assert time.monotonic() < deadline, 'the replay did not end'
        ros.spin_for(0.05)
    ros.spin_for(0.5)
    return result['code'], received


def test_a_stamp_it_cannot_move_is_refused_and_nothing_sent(ros, tmp_path, capsys):
    now = time.time_ns()
    folder = _bag(tmp_path / 'bag', [(now - 10**10, _goal(1.0)),
                                     (now - 10**10 + 10**8, _goal(1.1, (2**31 - 1) * 10**9))])
    code, received = _replay_to_probe(ros, folder)
    assert code == 2
    err = capsys.readouterr().err
    assert 'the stamp 2147483647.000000000 s cannot be moved' in err, err
    assert 'nothing was sent' in err and 'Traceback' not in err
    assert received == []


def test_a_bag_cut_short_is_replayed_in_file_order(ros, tmp_path):
    folder = _bag(tmp_path / 'bag', [(10**9 + k * 10**7, _goal(0.01 * k)) for k in range(30)],
                  per_flush=10)
    file = bag_file(folder)
    data = file.read_bytes()
    file.write_bytes(data[:len(data) - 150])  # into the summary: read in file order
    assert not is_whole(folder)
    code, received = _replay_to_probe(ros, folder)
    assert code == 0
    xs = [m.point.x for m in received]
    assert 20 <= len(xs) <= 30 and xs == sorted(xs), xs
    assert xs == pytest.approx([0.01 * k for k in range(len(xs))])


# -- ccpr_replay streams -------------------------------------------------------------------------

_MEASURE = """
import os, sys, threading, time
from ccpr_ros.tools import replay
folder, namespace = sys.argv[1:]
next(replay.commands(folder, namespace))  # every module and type support the reading takes,
replay.scan(folder + '/small', namespace)  # loaded first
page, highest = os.sysconf('SC_PAGE_SIZE'), [0]

def resident():
    with open('/proc/self/statm') as statm:
        return int(statm.read().split()[1]) * page

def sample():  # the resident set's high-water mark since the last reset, every 5 ms
    while True:
        highest[0] = max(highest[0], resident())
        time.sleep(0.005)
threading.Thread(target=sample, daemon=True).start()
time.sleep(0.05)
before = highest[0] = resident()
found = replay.scan(folder, namespace)
count = sum(1 for _ in replay.commands(folder, namespace))
time.sleep(0.05)
streamed = highest[0] - before
before = highest[0] = resident()
listed = len(replay.load(folder, namespace))  # all of them in one list, sorted
time.sleep(0.05)
print(found.total, count, listed, streamed, highest[0] - before)
"""


def test_replay_streams_a_long_recording(tmp_path):
    folder = tmp_path / 'bag'
    writer = BagWriter(folder)
    topic = f'/{NAMESPACE}/cmd_vel'
    writer.add_topic(topic, 'geometry_msgs/msg/TwistStamped')
    stick = TwistStamped()
    stick.header.frame_id = 'world'
    stick.twist.linear.x = 0.1
    base = 1_700_000_000 * 10**9
    n = 100_000
    for k in range(n):  # 500 Hz, stamped 1 ms before logged
        stick.header.stamp.sec, stick.header.stamp.nanosec = divmod(base + 2 * k * 10**6 - 10**6,
                                                                    10**9)
        writer.write(topic, serialize_message(stick), base + 2 * k * 10**6, base + 2 * k * 10**6)
        if k % 1000 == 999:
            writer.flush()
    writer.close()
    small = BagWriter(folder / 'small')
    small.add_topic(topic, 'geometry_msgs/msg/TwistStamped')
    small.write(topic, serialize_message(stick), base, base)
    small.close()
    found = replay.scan(str(folder), NAMESPACE)
    assert found.total == n and found.zero == base - 10**6 and found.gap[0] == 2 * 10**6
    # the resident memory of a process of its own, sampled
    result = subprocess.run([sys.executable, '-c', _MEASURE, str(folder), NAMESPACE],
                            env=ros_environment(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    total, count, listed, streamed, as_list = map(int, result.stdout.split())
    assert total == count == listed == n
    assert streamed < 4 * 2**20, streamed / 2**20  # both passes
    assert as_list > 4 * max(streamed, 2**20), (as_list / 2**20, streamed / 2**20)
