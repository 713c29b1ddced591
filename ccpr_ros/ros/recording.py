# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Record the graph to a ROS 2 bag in MCAP format, and rebuild a run's time series from it.

Recording is what ``ros2 bag record -a -s mcap`` does on Jazzy, without the ``ros2`` CLI: every
topic is found by graph discovery, subscribed with a QoS that matches its publishers, received as
the serialized CDR bytes (``raw=True``, no deserialization) and written as it came. The folder is
a rosbag2 bag (metadata version 9) with one ``<name>_0.mcap``, written as rosbag2's MCAP storage
plugin writes it:

* each channel carries ``offered_qos_profiles`` (the publishers' QoS, YAML) and
  ``topic_type_hash`` (the RIHS01 type description hash the publishers announce); each schema is
  the type's full ``ros2msg`` definition (its ``.msg`` text, then every type it uses after an
  80-``=`` line and ``MSG: pkg/Type``), so Foxglove, ``ros2 bag``, :mod:`mcap_ros2` and
  ``rosbags`` read the bag without the message packages;
* a message's log time is when the recorder received it (the middleware's receive timestamp;
  with ``--use-sim-time`` the sim time of the last clock message received, as
  ``ros2 bag record --use-sim-time``), its publish time the publisher's source timestamp;
* ``metadata.yaml`` lists every topic with its message count, type hash and QoS.

Crash safety: every ``--flush-period`` (0.5 s) the open chunk, its indexes and a new summary and
footer go to the file in one write, and ``metadata.yaml`` is replaced to match, so a recorder
killed at any instant leaves a complete bag of all it had taken before its last flush. A clean
stop (SIGINT, SIGTERM, SIGHUP) first writes what the middleware had received by then::

    python -m ccpr_ros.ros.recording out/recording          # until Ctrl-C / SIGTERM / SIGHUP
    python -m ccpr_ros.ros.recording out/recording --use-sim-time --clock-topic /clock
    ros2 bag info out/recording                          # on a ROS machine

:func:`read_timeseries` turns a recording of the sim or hardware graph into the columns of
:data:`ccpr_ros.core.studies.report.COLUMNS`, so the demo writes the same CSV and figures as the headless
scenario runner.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
from pathlib import Path
import re
import signal
import struct
import sys
import threading
import time
from typing import Any, Iterable, Iterator, Mapping, Sequence
import zlib

import numpy as np
import yaml

DELIMITER = '=' * 80
PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
RECORDER_NODE = 'ccpr_recorder'
METADATA_VERSION = 9  # rosbag2 on Jazzy
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
FLUSH_PERIOD = 0.5  # [s] between writes to disk: a crash loses this and the executor's backlog
DRAIN_LIMIT = 10.0  # [s] at most spent at a stop on messages received before it
DRAIN_QUIET = 0.5   # [s] without such a message: the backlog is done
# rosbag2_storage_mcap's message_definition_cache: the first word of a line is a field's type.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')


# --- message definitions ------------------------------------------------------------------------

def _share_dirs() -> list[Path]:
    """Where ``share/<pkg>/msg/*.msg`` live: the ament prefixes, then this interpreter's prefix."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [Path(sys.prefix), Path(sys.base_prefix), Path('/opt/ros/jazzy')]
    return [p / 'share' for p in prefixes]


def _split_type(name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``."""
    parts = name.split('/')
    if len(parts) not in (2, 3):
        raise ValueError(f'message type {name!r} is not pkg/msg/Type or pkg/Type')
    return parts[0], parts[-1]


def _share_file(package: str, kind: str, name: str) -> Path:
    for share in _share_dirs():
        path = share / package / kind / name
        if path.is_file():
            return path
    raise FileNotFoundError(
        f'no {package}/{kind}/{name} under any of {[str(s) for s in _share_dirs()]}')


def _dependencies(text: str, package: str) -> set[str]:
    """The message types a ``.msg`` text uses, as written (``pkg/Type``; bare names in
    ``package``; the old bare ``Header`` is ``std_msgs/Header``)."""
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVES:
            continue
        if '/' not in name:
            name = 'std_msgs/Header' if name == 'Header' else f'{package}/{name}'
        found.add(name)
    return found


def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``).

    Byte for byte what rosbag2's MCAP plugin stores: the type's ``.msg`` file, then for each type
    it uses (in sorted order, depth first, each once) a newline, the 80-``=`` delimiter,
    ``MSG: pkg/Type`` and that type's definition.

    :raises FileNotFoundError: if a ``.msg`` file is not installed.
    """
    seen: set[str] = set()

    def full_text(name: str) -> str:
        package, short = _split_type(name)
        text = _share_file(package, 'msg', f'{short}.msg').read_text()
        for dep in sorted(_dependencies(text, package)):
            if dep not in seen:
                seen.add(dep)
                text += f'\n{DELIMITER}\nMSG: {dep}\n' + full_text(dep)
        return text

    return full_text(type_name)


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


# --- the MCAP file ------------------------------------------------------------------------------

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


class McapFile:
    """A chunked MCAP file that is complete, summary and footer included, after every flush.

    mcap's ``Writer`` writes the summary once, in ``finish()``: a file whose writer was killed has
    no footer, and readers that need one (``rosbags``; anything that seeks) refuse it. Here
    :meth:`flush` closes the open chunk and writes it, its message indexes, a data-end record, a
    new summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets) and
    the footer in one ``pwrite`` at the offset where the previous summary began. The file is thus
    a whole indexed MCAP at every instant but during that one system call. The records are
    serialized by :mod:`mcap.records`, but for the message records.

    Not thread-safe: :class:`BagWriter` serializes the calls.
    """

    def __init__(self, path: str | Path, compression: str = 'lz4', profile: str = 'ros2',
                 library: str = 'ccpr_ros.ros.recording') -> None:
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
        """Write what came since the last flush, with a new summary and footer."""
        if not self._dirty:
            return
        data = bytearray(self._pending.end())
        if self._chunk_indexes:
            data += self._close_chunk(self._data_end + len(data))
        data_end = self._data_end + len(data)
        data += self._trailer(data_end)
        view = memoryview(data)
        offset = self._data_end
        while view:
            written = os.pwrite(self._fd, view, offset)
            view, offset = view[written:], offset + written
        os.ftruncate(self._fd, offset)  # a longer old trailer never survives behind the footer
        self._data_end = data_end
        self._dirty = False

    def close(self) -> None:
        """Flush and close the file (it is complete either way)."""
        if not self.closed:
            self.flush()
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


# --- the rosbag2 folder -------------------------------------------------------------------------

def _duration(duration: Any) -> dict:
    """An rclpy ``Duration`` as rosbag2 writes an ``rmw_time_t`` (infinite: 9223372036 s
    854775807 ns, ``RMW_DURATION_INFINITE``)."""
    sec, nsec = divmod(int(duration.nanoseconds), 10**9)
    return {'sec': sec, 'nsec': nsec}


def qos_profiles(profiles: Sequence[Any]) -> list[dict]:
    """The publishers' QoS as rosbag2 (metadata version 9) writes ``offered_qos_profiles``:
    policies by their rmw names (``keep_last``, ``reliable``, ``transient_local``, ``unknown``
    ...), durations as ``{sec, nsec}``."""
    return [{
        'history': q.history.name.lower(), 'depth': int(q.depth),
        'reliability': q.reliability.name.lower(), 'durability': q.durability.name.lower(),
        'deadline': _duration(q.deadline), 'lifespan': _duration(q.lifespan),
        'liveliness': q.liveliness.name.lower(),
        'liveliness_lease_duration': _duration(q.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions),
    } for q in profiles]


def _dump_yaml(doc: Any) -> str:
    return yaml.dump(doc, Dumper=getattr(yaml, 'CSafeDumper', yaml.SafeDumper), sort_keys=False,
                     default_flow_style=False)


@dataclasses.dataclass
class _Topic:
    name: str
    type: str
    qos: list
    type_hash: str
    channel: int
    count: int = 0


class BagWriter:
    """A rosbag2 folder (metadata version 9) with one MCAP file; messages go in as serialized CDR.

    The MCAP file and ``metadata.yaml`` exist from the start; :meth:`flush` (call it at least
    every second) writes the messages so far and replaces ``metadata.yaml`` to match, so the
    folder is a complete bag after every flush. Thread-safe.
    """

    def __init__(self, folder: str | Path, compression: str = 'lz4') -> None:
        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise FileExistsError(f'recording folder {self.folder} exists and is not empty')
        self.folder.mkdir(parents=True, exist_ok=True)
        self.file_name = f'{self.folder.name}_0.mcap'
        from mcap import __version__ as mcap_version

        self._mcap = McapFile(self.folder / self.file_name, compression,
                              library=f'ccpr_ros.ros.recording (mcap-python {mcap_version})')
        self.ros_distro = os.environ.get('ROS_DISTRO') or 'jazzy'
        # As rosbag2_storage_mcap's update_metadata(); written first so a crashed file has it too.
        self._mcap.add_metadata('rosbag2', {'ROS_DISTRO': self.ros_distro})
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self._lock = threading.Lock()
        self.flush()

    def add_topic(self, name: str, type_name: str, offered_qos: Sequence[dict] = (),
                  type_hash: str = '') -> None:
        """Register a channel (and its schema on first use of the type), as rosbag2's
        ``create_topic``: channel metadata ``offered_qos_profiles`` (YAML) and
        ``topic_type_hash``.

        :param offered_qos: the publishers' profiles, from :func:`qos_profiles`.
        """
        with self._lock:
            if name in self.topics:
                return
            if type_name not in self._schemas:
                self._schemas[type_name] = self._mcap.add_schema(
                    name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode())
            channel = self._mcap.add_channel(
                topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
                metadata={'offered_qos_profiles': _dump_yaml(list(offered_qos)),
                          'topic_type_hash': type_hash})
            self.topics[name] = _Topic(name, type_name, list(offered_qos), type_hash, channel)

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        """Append one serialized message.

        :param log_time: when the recorder received it [ns, the recorder's clock].
        :param publish_time: when the publisher sent it [ns, the publisher's clock].
        """
        with self._lock:
            if self._mcap.closed:
                return
            entry = self.topics[topic]
            self._mcap.add_message(entry.channel, log_time, publish_time, data, entry.count)
            entry.count += 1

    @property
    def message_count(self) -> int:
        return self._mcap.message_count

    def flush(self) -> None:
        """Write the messages so far (a complete MCAP) and the matching ``metadata.yaml``."""
        with self._lock:
            if self._mcap.closed:
                return
            self._mcap.flush()
            self._write_metadata()

    def close(self) -> Path:
        """Flush and close; return the folder."""
        with self._lock:
            if not self._mcap.closed:
                self._mcap.close()
                self._write_metadata()
        return self.folder

    def _write_metadata(self) -> None:
        # Replaced, not rewritten: a reader (or a crash) never sees half a file.
        temporary = self.folder / '.metadata.yaml.tmp'
        temporary.write_text(_dump_yaml(self._metadata()))
        os.replace(temporary, self.folder / 'metadata.yaml')

    def _metadata(self) -> dict:
        """``metadata.yaml`` as rosbag2 on Jazzy writes it (keys in its order)."""
        # Written right after a flush, under the lock: the counts and times are the file's.
        mcap = self._mcap
        count = mcap.message_count
        first = mcap.first_time if count else 0
        duration = mcap.last_time - first if count else 0
        return {'rosbag2_bagfile_information': {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': first},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': t.qos,
                                    'type_description_hash': t.type_hash},
                 'message_count': t.count}
                for t in self.topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{'path': self.file_name,
                       'starting_time': {'nanoseconds_since_epoch': first},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }}


# --- recording the graph ------------------------------------------------------------------------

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
        self.stop_ns = _NO_TIME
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
           flush_period: float = FLUSH_PERIOD, drain_limit: float = DRAIN_LIMIT) -> Path:
    """Record until ``stop`` is set or SIGINT/SIGTERM/SIGHUP arrives; return the bag folder.

    At the stop, what the middleware had received by then but the executor had not yet taken
    (a recorder that lags on a loaded machine) is still written, for up to ``drain_limit``
    seconds; a second signal cuts that short.

    :param ready_file: written (with the pid) once the first message is recorded.
    :param flush_period: wall-clock seconds between writes to disk (a crash loses at most this,
        plus what the executor had not yet taken).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    if not flush_period > 0:
        raise ValueError(f'flush period must be > 0 s, got {flush_period!r}')
    if not clock_topic.startswith('/'):
        raise ValueError(f'clock topic {clock_topic!r} must be fully qualified (start with /)')
    stop = stop or threading.Event()
    hurry = threading.Event()
    writer = BagWriter(folder)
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
        nonlocal next_flush
        executor.spin_once(timeout_sec=min(0.1, flush_period))
        if time.monotonic() >= next_flush:
            writer.flush()
            next_flush = time.monotonic() + flush_period

    try:
        recorder = GraphRecorder(node, writer, topics, use_sim_time=use_sim_time,
                                 clock_topic=clock_topic)
        while not stop.is_set() and rclpy.ok():
            spin()
            if ready_file and writer.message_count:
                Path(ready_file).write_text(str(os.getpid()))
                ready_file = None
        # The backlog: taken until nothing received before the stop has come for a while.
        recorder.stop_ns = time.time_ns()
        deadline = time.monotonic() + drain_limit
        count, quiet_since = writer.message_count, time.monotonic()
        while not hurry.is_set() and rclpy.ok() and time.monotonic() < deadline:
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
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
    return writer.folder


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ccpr_ros.ros.recording FOLDER [...]``: record until Ctrl-C/SIGTERM/SIGHUP."""
    parser = argparse.ArgumentParser(prog='python -m ccpr_ros.ros.recording', description=__doc__
                                     .split('\n\n')[0])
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
    args = parser.parse_args(argv)
    try:
        folder = record(args.folder, args.topics, ready_file=args.ready_file,
                        use_sim_time=args.use_sim_time, clock_topic=args.clock_topic,
                        flush_period=args.flush_period)
    except (FileExistsError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'error: cannot write the recording: {exc}', file=sys.stderr)
        return 1
    print(f'recorded {folder}', file=sys.stderr)
    return 0


# --- reading ------------------------------------------------------------------------------------

def bag_file(path: str | Path) -> Path:
    """The MCAP file of a bag folder (or ``path`` itself if it is a file)."""
    path = Path(path)
    if path.is_file():
        return path
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise FileNotFoundError(f'no .mcap file in {path}')
    return files[0]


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
    with bag_file(path).open('rb') as stream:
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
        except (McapError, EOFError, struct.error, ValueError, RuntimeError):
            if whole:
                raise
            # the torn write: nothing after it is whole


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

    with bag_file(path).open('rb') as stream:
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


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _ordered(names: Sequence[str], values: Sequence[float], order: Sequence[str]) -> list:
    index = {n: k for k, n in enumerate(names)}
    return [float(values[index[n]]) if n in index and index[n] < len(values) else float('nan')
            for n in order]


@dataclasses.dataclass
class _Series:
    t: list = dataclasses.field(default_factory=list)
    v: list = dataclasses.field(default_factory=list)

    def add(self, t: int, v: Sequence[float]) -> None:
        if t <= 0:
            return  # a node on sim time before its first /clock: no time to put it at
        self.t.append(t)
        self.v.append(v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Samples sorted by stamp, one per stamp (the last received: a plant in lockstep
        re-publishes an unchanged state while it waits for a command)."""
        t = np.array(self.t, dtype=np.int64)
        v = np.array(self.v, dtype=float)
        order = np.argsort(t, kind='stable')
        t, v = t[order], v[order]
        last = np.append(t[1:] != t[:-1], True)
        return t[last], v[last]


def read_timeseries(path: str | Path, rig: Any = None, namespace: str | None = None,
                    start_ns: int | None = None, end_ns: int | None = None) -> dict:
    """Rebuild the :data:`ccpr_ros.core.studies.report.COLUMNS` time series from a graph recording.

    ``carrier_setpoint`` gives the reference position, ``carrier_position`` the carrier,
    ``winch_setpoint`` the winch references, ``joint_states`` the winch angles,
    ``motor_commands`` the control signals (saturated when ``|u| >= voltage_limit - 1e-9``) and
    ``cable_states`` the rope tensions (slack when the tension is ``<= 0``; ``force_i`` is the
    paper's ``F_i = -tension`` when ``rig.plant.model`` is ``paper``). Everything is
    resampled on the ``joint_states`` stamps (the control ticks): positions and angles by linear
    interpolation, control signals and flags by the latest sample (what the plant held).

    :param rig: :class:`ccpr_ros.core.rig.config.Rig` for joint/cable order and the voltage limit
        (default: the shipped ``ccpr.yaml``).
    :param namespace: the graph's namespace (default: any; topics matched by their last name).
    :param start_ns: ``t = 0`` [ns, the graph's ROS time, as in the header stamps]: samples
        stamped before it are dropped. Default: the first ``joint_states`` stamp.
    :param end_ns: samples stamped after this are dropped [ns].
    :raises ValueError: if a needed topic is missing from the recording.
    """
    from ccpr_ros.core.rig.config import load_rig
    from ccpr_ros.core.studies.report import COLUMNS

    rig = rig if rig is not None else load_rig()
    joints, cables = list(rig.joints), list(rig.cables)
    wanted = ('carrier_setpoint', 'carrier_position', 'winch_setpoint', 'joint_states',
              'motor_commands', 'cable_states')
    prefix = '/' + namespace.strip('/') + '/' if namespace else None
    series = {name: _Series() for name in wanted}
    u_limit = float(rig.motor.voltage_limit)

    for topic, _, msg in read_messages(path):
        base = topic.rsplit('/', 1)[-1]
        if base not in series or (prefix is not None and not topic.startswith(prefix)):
            continue
        if base == 'carrier_setpoint':
            if not msg.points or not msg.points[0].transforms:
                continue
            p = msg.points[0].transforms[0].translation
            series[base].add(_stamp_ns(msg.header), [p.x, p.y, p.z])
        elif base == 'carrier_position':
            series[base].add(_stamp_ns(msg.header),
                             [msg.point.x, msg.point.y, msg.point.z])
        elif base == 'winch_setpoint':
            if not msg.points:
                continue
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.joint_names, msg.points[0].positions, joints))
        elif base == 'joint_states':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.position, joints))
        elif base == 'motor_commands':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.effort, joints))
        elif base == 'cable_states':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.effort, cables))

    missing = [name for name, s in series.items() if not s.t]
    if missing:
        raise ValueError(f'recording {path} has no messages on {missing} '
                         f'(namespace {namespace!r}); recorded: {sorted(topic_summary(path))}')

    t_js, theta = series['joint_states'].arrays()
    # Only where every topic has samples on both sides (the recording starts and stops between
    # the messages of one control tick): no extrapolation.
    first = max(min(s.t) for s in series.values())
    last = min(max(s.t) for s in series.values())
    keep = (t_js >= first) & (t_js <= last)
    if start_ns is not None:
        keep &= t_js >= int(start_ns)
    if end_ns is not None:
        keep &= t_js <= int(end_ns)
    t_js, theta = t_js[keep], theta[keep]
    if len(t_js) < 2:
        raise ValueError(f'recording {path} has fewer than 2 joint_states in the time window')
    t0 = int(start_ns) if start_ns is not None else int(t_js[0])
    t = (t_js - t0) * 1e-9

    def interp(name: str) -> np.ndarray:
        ts, vs = series[name].arrays()
        x = (ts - t0) * 1e-9
        return np.column_stack([np.interp(t, x, vs[:, k]) for k in range(vs.shape[1])])

    def hold(name: str) -> np.ndarray:
        ts, vs = series[name].arrays()
        k = np.clip(np.searchsorted(ts, t_js, side='right') - 1, 0, len(ts) - 1)
        return vs[k]

    p_ref, p = interp('carrier_setpoint'), interp('carrier_position')
    theta_ref = interp('winch_setpoint')
    u = hold('motor_commands')
    tension = hold('cable_states')
    # The CSV's force_i is the rope force the model uses (as ccpr_scenario writes it): the
    # paper's F_i = -tension for the paper model (core/model/readout.py), the tension otherwise.
    force = -tension if rig.plant.model == 'paper' else tension
    out = {'t': t}
    for k, c in enumerate('xyz'):
        out[f'{c}_ref'] = p_ref[:, k]
        out[c] = p[:, k]
    for i in range(4):
        out[f'theta_ref_{i + 1}'] = theta_ref[:, i]
        out[f'theta_{i + 1}'] = theta[:, i]
        out[f'u_{i + 1}'] = u[:, i]
        out[f'sat_{i + 1}'] = (np.abs(u[:, i]) >= u_limit - 1e-9).astype(float)
        out[f'force_{i + 1}'] = force[:, i]
        out[f'slack_{i + 1}'] = (tension[:, i] <= 0.0).astype(float)
    return {c: out[c] for c in COLUMNS}


def relevant_topics(namespace: str) -> list[str]:
    """The topics :func:`read_timeseries` needs, fully qualified in ``namespace``."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return [f'{ns}/{name}' for name in ('carrier_setpoint', 'carrier_position', 'winch_setpoint',
                                        'joint_states', 'motor_commands', 'cable_states')]


def timeseries_summary(ts: Mapping[str, np.ndarray]) -> str:
    """One line: samples, time span and mean sample rate (for progress output)."""
    t = ts['t']
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float('nan')
    return f'{len(t)} samples over {t[-1] - t[0]:.2f} s ({rate:.0f} Hz)'


if __name__ == '__main__':
    sys.exit(main())
