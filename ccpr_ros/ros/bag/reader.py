# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Messages and topic counts from a bag's MCAP file, without ROS (mcap, mcap_ros2).

A whole file is read through its summary, in log-time order; a file cut short inside a write
(the recorder killed during a flush) is read from the start up to its first torn record. A path
that is not a regular file, or a file that does not start as MCAP, is refused
(:class:`~ccpr_ros.ros.bag.rosbag2.NotABagError`) before anything is read from it.
"""

from __future__ import annotations

import os
from pathlib import Path
import struct
from typing import Any, Iterable, Iterator
import zlib

from ccpr_ros.ros.bag.rosbag2 import bag_file, NotABagError

#: what reading a damaged MCAP raises (mcap's own errors, and what its parsers let through)
READ_ERRORS: tuple[type[Exception], ...] = (EOFError, struct.error, ValueError, RuntimeError,
                                             KeyError, IndexError, OverflowError)


def _summary_is_whole(stream: Any) -> bool:
    """Whether the file ends in a footer whose summary's CRC checks (else a write was cut short:
    the recorder died inside a flush)."""
    from mcap.opcode import Opcode
    from mcap.writer import MCAP0_MAGIC

    size = stream.seek(0, os.SEEK_END)
    if size < 2 * len(MCAP0_MAGIC) + 29:
        return False
    stream.seek(size - 37)
    tail = stream.read(37)
    if tail[-8:] != MCAP0_MAGIC or tail[0] != Opcode.FOOTER:
        return False
    summary_start, _, crc = struct.unpack('<QQI', tail[9:29])
    if not 0 < summary_start <= size - 37:
        return False
    stream.seek(summary_start)
    return crc == 0 or zlib.crc32(stream.read(size - 12 - summary_start)) == crc


def _messages(path: str | Path, topics: Iterable[str] | None = None, decode: bool = True
              ) -> Iterator[tuple[Any, Any, Any, Any]]:
    """``(schema, channel, message, decoded or None)`` from a bag's MCAP file (no ROS needed).

    Through the summary, in log-time order; a file cut short inside a write (the recorder killed
    during a flush: rare, one system call a flush period) is read from the start, in file order,
    up to the first record that is not whole: everything of the flushes before.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap_ros2.decoder import DecoderFactory

    factories = [DecoderFactory()] if decode else []
    wanted = list(topics) if topics is not None else None
    file = bag_file(path)
    with file.open('rb') as stream:
        _check_magic(file, stream)
        whole = _summary_is_whole(stream)
        stream.seek(0)
        if whole:
            reader = SeekingReader(stream, decoder_factories=factories)
            order = {}
        else:
            reader = NonSeekingReader(stream, validate_crcs=True, decoder_factories=factories)
            order = {'log_time_order': False}
        records = (reader.iter_decoded_messages(wanted, **order) if decode else
                   ((s, c, m, None) for s, c, m in reader.iter_messages(wanted, **order)))
        try:
            yield from records
        except (McapError,) + READ_ERRORS:
            if whole:
                raise
            # the torn write: nothing after it is whole


def _check_magic(file: Path, stream: Any) -> None:
    from mcap.writer import MCAP0_MAGIC

    start = stream.read(len(MCAP0_MAGIC))
    stream.seek(0)
    if start != MCAP0_MAGIC:
        raise NotABagError(f'{file} is not an MCAP file (it starts with {start[:8]!r})')


def is_whole(path: str | Path) -> bool:
    """Whether the bag's MCAP file ends in a summary whose CRC checks (else it is read in file
    order up to its first torn record)."""
    file = bag_file(path)
    with file.open('rb') as stream:
        _check_magic(file, stream)
        return _summary_is_whole(stream)


def raw_messages(path: str | Path, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, type, log_time_ns, CDR bytes)``, one message at a time (log-time order;
    file order for a file cut short in a write). Nothing is decoded, nothing kept.

    :raises NotABagError: if the path is not a bag.
    :raises mcap.exceptions.McapError: (or one of :data:`READ_ERRORS`) if a whole file's records
        cannot be read.
    """
    for schema, channel, message, _ in _messages(path, topics, decode=False):
        yield channel.topic, schema.name if schema else '', message.log_time, message.data


def read_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded message)`` (log-time order; file order for a file
    cut short in a write)."""
    for _, channel, message, decoded in _messages(path, topics):
        yield channel.topic, message.log_time, decoded


def topic_summary(path: str | Path) -> dict[str, tuple[str, int]]:
    """``{topic: (type, message count)}`` from the MCAP summary section (by reading the messages
    if the file was cut short in a write)."""
    from mcap.reader import make_reader

    file = bag_file(path)
    with file.open('rb') as stream:
        _check_magic(file, stream)
        if _summary_is_whole(stream):
            stream.seek(0)
            summary = make_reader(stream).get_summary()
            counts = summary.statistics.channel_message_counts
            return {c.topic: (summary.schemas[c.schema_id].name, counts.get(c.id, 0))
                    for c in summary.channels.values()}
    found: dict[str, tuple[str, int]] = {}
    for schema, channel, _, _ in _messages(path, decode=False):
        found[channel.topic] = (schema.name, found.get(channel.topic, ('', 0))[1] + 1)
    return found
