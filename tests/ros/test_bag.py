# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The bag modules without a graph: a flush the disk refuses (the write patched to fail as a full
or read-only disk does) leaves the bag of the flush before, whose summary, statistics and
``metadata.yaml`` count only what is in the file; a path that is not a bag is refused before it
is read (a FIFO would block its reader for ever)."""

from __future__ import annotations

import errno
import os
from pathlib import Path
import threading

import pytest
import yaml

pytest.importorskip('mcap')
pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from ccpr_ros.ros.bag import mcap_file  # noqa: E402
from ccpr_ros.ros.bag.reader import is_whole, raw_messages, read_messages, topic_summary  # noqa
from ccpr_ros.ros.bag.rosbag2 import bag_file, BagWriter, NotABagError  # noqa: E402

TOPIC = '/bag/carrier_goal'
TYPE = 'geometry_msgs/msg/PointStamped'


def _goal(k: int) -> bytes:
    msg = PointStamped()
    msg.header.frame_id = 'world'
    msg.point.x = float(k)
    return serialize_message(msg)


def _writer(folder: Path, flushes: int, per_flush: int) -> BagWriter:
    writer = BagWriter(folder)
    writer.add_topic(TOPIC, TYPE)
    k = 0
    for _ in range(flushes):
        for _ in range(per_flush):
            writer.write(TOPIC, _goal(k), 1_000 + k, 1_000 + k)
            k += 1
        writer.flush()
    return writer


def _fail_writes(monkeypatch, code: int, partial: bool) -> list[int]:
    """Make the next MCAP write fail with ``code`` (after writing half of it if ``partial``), as
    a full disk does; the writes after it (the restore) go through."""
    real = os.pwrite
    calls = []

    def pwrite(fd, data, offset):
        calls.append(len(data))
        if len(calls) == 1 and partial:
            return real(fd, bytes(data[:len(data) // 2]), offset)
        if len(calls) <= 2:
            raise OSError(code, os.strerror(code))
        return real(fd, data, offset)
    monkeypatch.setattr(mcap_file.os, 'pwrite', pwrite)
    return calls


def _summary_count(folder: Path) -> int:
    from mcap.reader import make_reader

    with bag_file(folder).open('rb') as stream:
        return make_reader(stream).get_summary().statistics.message_count


@pytest.mark.parametrize('code, partial', [(errno.ENOSPC, True), (errno.ENOSPC, False),
                                           (errno.EROFS, False)])
def test_a_refused_flush_leaves_the_bag_of_the_flush_before(tmp_path, monkeypatch, code, partial):
    folder = tmp_path / 'bag'
    writer = _writer(folder, flushes=3, per_flush=100)
    size = bag_file(folder).stat().st_size
    for k in range(300, 400):
        writer.write(TOPIC, _goal(k), 1_000 + k, 1_000 + k)
    calls = _fail_writes(monkeypatch, code, partial)
    with pytest.raises(OSError) as raised:
        writer.flush()
    assert raised.value.errno == code
    assert writer.failed is raised.value and writer.written_count == 300
    writer.write(TOPIC, _goal(400), 1_400, 1_400)  # taken no more
    writer.close()
    assert len(calls) >= 2  # the failed write, then the old trailer put back
    assert bag_file(folder).stat().st_size == size
    assert is_whole(folder)
    # every reader agrees with the file: 300 messages, all readable, nothing indexed beyond
    assert _summary_count(folder) == 300
    assert topic_summary(folder) == {TOPIC: (TYPE, 300)}
    assert [m.point.x for _, _, m in read_messages(folder)] == [float(k) for k in range(300)]
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 300
    assert info['topics_with_message_count'][0]['message_count'] == 300


def test_a_topic_added_after_the_last_flush_is_not_in_the_metadata(tmp_path, monkeypatch):
    folder = tmp_path / 'bag'
    writer = _writer(folder, flushes=1, per_flush=10)
    writer.add_topic('/bag/cmd_vel', 'geometry_msgs/msg/TwistStamped')
    _fail_writes(monkeypatch, errno.ENOSPC, partial=True)
    with pytest.raises(OSError):
        writer.flush()
    writer.close()
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [t['topic_metadata']['name'] for t in info['topics_with_message_count']] == [TOPIC]
    assert topic_summary(folder) == {TOPIC: (TYPE, 10)}


def test_a_bag_cut_short_is_read_in_file_order(tmp_path):
    folder = tmp_path / 'bag'
    _writer(folder, flushes=3, per_flush=50).close()
    file = bag_file(folder)
    data = file.read_bytes()
    file.write_bytes(data[:len(data) - 200])  # into the last chunk's indexes and the summary
    assert not is_whole(folder)
    got = [data for _, _, _, data in raw_messages(folder)]
    assert 100 <= len(got) <= 150
    assert got == [_goal(k) for k in range(len(got))]


def test_a_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / 'x.mcap'
    os.mkfifo(fifo)
    result = {}

    def read() -> None:
        try:
            bag_file(fifo)
        except NotABagError as exc:
            result['error'] = str(exc)
    for path in (fifo, tmp_path):  # the file itself, and a folder holding it
        result.clear()
        thread = threading.Thread(target=read, daemon=True)
        thread.start()
        thread.join(5.0)
        assert not thread.is_alive(), 'bag_file blocked on a FIFO'
        assert 'not a regular file' in result['error']


def test_a_file_that_is_not_mcap_is_refused(tmp_path):
    path = tmp_path / 'random.mcap'
    path.write_bytes(os.urandom(4096))
    with pytest.raises(NotABagError, match='is not an MCAP file'):
        list(raw_messages(path))
    with pytest.raises(NotABagError):
        topic_summary(path)
    with pytest.raises(FileNotFoundError, match='no .mcap file'):
        bag_file(tmp_path / 'missing')
