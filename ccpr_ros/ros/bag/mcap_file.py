# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The MCAP file of a bag: chunked, lz4, and complete (summary and footer) after every flush."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import struct
from typing import Any, Mapping
import zlib


def _record_bytes(record: Any) -> bytes:
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


# An MCAP Message record up to its data: opcode 0x05, record length, channel id, sequence, log
# time, publish time. Packed here, in one call, as it is the per-message path (mcap.records'
# Message.write takes six stream writes for the same bytes).
_MESSAGE_HEADER = struct.Struct('<BQHIQQ')
_MESSAGE_OPCODE = 0x05
_NO_TIME = 2**64


@dataclasses.dataclass(frozen=True)
class Written:
    """What the file holds as of its last whole flush (what its summary indexes)."""

    message_count: int = 0
    first_time: int = _NO_TIME  # [ns] log time
    last_time: int = -1
    channel_counts: Mapping[int, int] = dataclasses.field(default_factory=dict)
    channel_count: int = 0  # channels 1 .. channel_count are in the file


class McapFile:
    """A chunked MCAP file that is complete, summary and footer included, after every flush.

    mcap's ``Writer`` writes the summary once, in ``finish()``: a file whose writer was killed has
    no footer, and readers that need one (``rosbags``; anything that seeks) refuse it. Here
    :meth:`flush` closes the open chunk and writes it, its message indexes, a data-end record, a
    new summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets) and
    the footer in one ``pwrite`` at the offset where the previous summary began. The file is thus
    a whole indexed MCAP at every instant but during that one system call. The records are
    serialized by :mod:`mcap.records`, but for the message records.

    A flush that fails (``ENOSPC``, ``EROFS``, any ``OSError``) puts back the previous trailer
    and length, so the file stays the whole MCAP of the last flush that succeeded (:attr:`written`;
    its summary indexes nothing that is not in the file), and raises the error; the file then
    takes no more messages (:attr:`failed`).

    Not thread-safe: :class:`ccpr_ros.ros.bag.rosbag2.BagWriter` serializes the calls.
    """

    def __init__(self, path: str | Path, compression: str = 'lz4', profile: str = 'ros2',
                 library: str = 'ccpr_ros.ros.bag') -> None:
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header
        from mcap.writer import MCAP0_MAGIC

        if compression not in ('lz4', ''):
            raise ValueError(f"compression must be 'lz4' or '' (none), got {compression!r}")
        self.path = Path(path)
        self._compression = compression
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._data_end = 0                # file offset where the next data record goes
        self._pending = RecordBuilder()   # data-section records not yet in the file
        self._pending.write(MCAP0_MAGIC)
        Header(profile=profile, library=library).write(self._pending)
        self._chunk = bytearray()         # the open chunk's records, uncompressed
        self._chunk_indexes: dict[int, list] = {}  # channel -> [(log time, offset in chunk)]
        self._chunk_first, self._chunk_last = _NO_TIME, -1
        self._summary = {'schemas': bytearray(), 'channels': bytearray(),
                         'chunk_indexes': bytearray(), 'metadata_indexes': bytearray()}
        self.schema_count = self.channel_count = self.metadata_count = self.chunk_count = 0
        self.message_count = 0
        self.channel_counts: dict[int, int] = {}
        self.first_time, self.last_time = _NO_TIME, -1  # log times, over the flushed chunks
        self._dirty = True
        self.closed = False
        self.failed: OSError | None = None
        self.written = Written()
        self._trailer_bytes = b''  # the trailer in the file, from self._data_end on

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        from mcap.records import Schema

        self.schema_count += 1
        record = _record_bytes(Schema(id=self.schema_count, name=name, encoding=encoding,
                                      data=data))
        self._pending.write(record)
        self._summary['schemas'] += record
        self._dirty = True
        return self.schema_count

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: Mapping[str, str]) -> int:
        from mcap.records import Channel

        self.channel_count += 1
        record = _record_bytes(Channel(id=self.channel_count, topic=topic,
                                       message_encoding=message_encoding, schema_id=schema_id,
                                       metadata=dict(metadata)))
        self._pending.write(record)
        self._summary['channels'] += record
        self.channel_counts[self.channel_count] = 0
        self._dirty = True
        return self.channel_count

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex

        record = _record_bytes(Metadata(name=name, metadata=dict(data)))
        offset = self._data_end + self._pending.count
        self._pending.write(record)
        self._summary['metadata_indexes'] += _record_bytes(
            MetadataIndex(offset=offset, length=len(record), name=name))
        self.metadata_count += 1
        self._dirty = True

    def add_message(self, channel_id: int, log_time: int, publish_time: int, data: bytes,
                    sequence: int = 0) -> None:
        chunk = self._chunk
        index = self._chunk_indexes.get(channel_id)
        if index is None:
            index = self._chunk_indexes[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE_HEADER.pack(_MESSAGE_OPCODE, 22 + len(data), channel_id,
                                      sequence & 0xFFFFFFFF, log_time, publish_time)
        chunk += data
        if log_time < self._chunk_first:
            self._chunk_first = log_time
        if log_time > self._chunk_last:
            self._chunk_last = log_time
        self.channel_counts[channel_id] += 1
        self.message_count += 1
        self._dirty = True

    def flush(self) -> None:
        """Write what came since the last flush, with a new summary and footer.

        :raises OSError: if the write fails; the file is then as after the previous flush.
        """
        if not self._dirty or self.failed is not None:
            return
        data = bytearray(self._pending.end())
        if self._chunk_indexes:
            data += self._close_chunk(self._data_end + len(data))
        data_end = self._data_end + len(data)
        trailer = self._trailer(data_end)
        data += trailer
        try:
            self._write_at(data, self._data_end)
        except OSError as exc:
            self.failed = exc
            self._restore()
            raise
        self._data_end = data_end
        self._trailer_bytes = trailer
        self._dirty = False
        self.written = Written(self.message_count, self.first_time, self.last_time,
                               dict(self.channel_counts), self.channel_count)

    def _write_at(self, data: bytes | bytearray, offset: int) -> None:
        view = memoryview(data)
        while view:
            written = os.pwrite(self._fd, view, offset)
            view, offset = view[written:], offset + written
        os.ftruncate(self._fd, offset)  # a longer old trailer never survives behind the footer

    def _restore(self) -> None:
        """The previous trailer back where it was (its blocks are the file's already, so it fits
        on a full disk) and the file cut to its length: the last whole flush again."""
        try:
            if self._data_end:
                self._write_at(self._trailer_bytes, self._data_end)
            else:  # nothing whole yet: an empty file (a reader refuses it as not a bag)
                os.ftruncate(self._fd, 0)
        except OSError:
            pass  # a torn tail: readers take it in file order up to the first torn record

    def close(self) -> None:
        """Flush and close the file (it is complete either way).

        :raises OSError: if the last flush fails (the file is then as after the one before).
        """
        if not self.closed:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self.closed = True

    def _close_chunk(self, chunk_offset: int) -> bytes:
        """The open chunk and its message indexes as file bytes starting at ``chunk_offset``."""
        import lz4.frame
        from mcap.records import Chunk, ChunkIndex, MessageIndex

        raw = bytes(self._chunk)
        compressed = lz4.frame.compress(raw) if self._compression == 'lz4' else raw
        first, last = self._chunk_first, self._chunk_last
        chunk = _record_bytes(Chunk(compression=self._compression, data=compressed,
                                    message_start_time=first, message_end_time=last,
                                    uncompressed_crc=zlib.crc32(raw),
                                    uncompressed_size=len(raw)))
        indexes = bytearray()
        offsets = {}
        for channel_id, records in self._chunk_indexes.items():
            offsets[channel_id] = chunk_offset + len(chunk) + len(indexes)
            indexes += _record_bytes(MessageIndex(channel_id=channel_id, records=records))
        self._summary['chunk_indexes'] += _record_bytes(ChunkIndex(
            message_start_time=first, message_end_time=last, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk), message_index_offsets=offsets,
            message_index_length=len(indexes), compression=self._compression,
            compressed_size=len(compressed), uncompressed_size=len(raw)))
        self.chunk_count += 1
        self.first_time, self.last_time = min(self.first_time, first), max(self.last_time, last)
        self._chunk = bytearray()
        self._chunk_indexes = {}
        self._chunk_first, self._chunk_last = _NO_TIME, -1
        return chunk + bytes(indexes)

    def _trailer(self, data_end: int) -> bytes:
        """Data end, summary, summary offsets, footer and magic for a data section ending at
        ``data_end`` (the layout of mcap's ``Writer.finish``)."""
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
        from mcap.writer import MCAP0_MAGIC

        statistics = Statistics(
            message_count=self.message_count, schema_count=self.schema_count,
            channel_count=self.channel_count, attachment_count=0,
            metadata_count=self.metadata_count, chunk_count=self.chunk_count,
            message_start_time=self.first_time if self.message_count else 0,
            message_end_time=self.last_time if self.message_count else 0,
            channel_message_counts=self.channel_counts)
        out = bytearray(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = data_end + len(out)
        groups = [(Opcode.SCHEMA, self._summary['schemas']),
                  (Opcode.CHANNEL, self._summary['channels']),
                  (Opcode.STATISTICS, _record_bytes(statistics)),
                  (Opcode.CHUNK_INDEX, self._summary['chunk_indexes']),
                  (Opcode.METADATA_INDEX, self._summary['metadata_indexes'])]
        summary = bytearray()
        offsets = bytearray()
        for opcode, group in groups:
            if group:
                offsets += _record_bytes(SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + len(summary),
                    group_length=len(group)))
                summary += group
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), zlib.crc32(summary))
        out += summary
        out += _record_bytes(Footer(summary_start=summary_start,
                                    summary_offset_start=summary_offset_start, summary_crc=crc))
        out += MCAP0_MAGIC
        return bytes(out)

