# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The rosbag2 folder: one ``<name>_0.mcap`` and ``metadata.yaml`` (version 9, Jazzy).

Written as rosbag2's MCAP storage plugin writes it: each channel carries
``offered_qos_profiles`` (the publishers' QoS, YAML) and ``topic_type_hash`` (the RIHS01 type
description hash the publishers announce); each schema is the type's full ``ros2msg``
definition (:mod:`ccpr_ros.ros.bag.schema`); ``metadata.yaml`` lists every topic with its
message count, type hash and QoS, and is replaced after every flush to match the file.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import stat
import threading
from typing import Any, Sequence

import yaml

from ccpr_ros.ros.bag.mcap_file import McapFile
from ccpr_ros.ros.bag.schema import message_definition

METADATA_VERSION = 9  # rosbag2 on Jazzy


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
    folder is a complete bag after every flush. A flush that fails (a full disk, a file system
    gone read-only) raises the ``OSError`` and leaves the bag of the flush before
    (:class:`~ccpr_ros.ros.bag.mcap_file.McapFile`); the writer then takes no more messages and
    :attr:`written_count` says how many the bag holds. Thread-safe.
    """

    def __init__(self, folder: str | Path, compression: str = 'lz4') -> None:
        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise FileExistsError(f'recording folder {self.folder} exists and is not empty')
        self.folder.mkdir(parents=True, exist_ok=True)
        self.file_name = f'{self.folder.name}_0.mcap'
        from mcap import __version__ as mcap_version

        self._mcap = McapFile(self.folder / self.file_name, compression,
                              library=f'ccpr_ros.ros.bag (mcap-python {mcap_version})')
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
            if self._mcap.closed or self._mcap.failed is not None:
                return
            entry = self.topics[topic]
            self._mcap.add_message(entry.channel, log_time, publish_time, data, entry.count)
            entry.count += 1

    @property
    def message_count(self) -> int:
        """Messages taken (written or not yet)."""
        return self._mcap.message_count

    @property
    def written_count(self) -> int:
        """Messages in the file as of its last whole flush."""
        return self._mcap.written.message_count

    @property
    def failed(self) -> OSError | None:
        """The error that stopped the file, if one did."""
        return self._mcap.failed

    def flush(self) -> None:
        """Write the messages so far (a complete MCAP) and the matching ``metadata.yaml``.

        :raises OSError: if either cannot be written (the bag is then that of the flush before).
        """
        with self._lock:
            if self._mcap.closed or self._mcap.failed is not None:
                return
            self._mcap.flush()
            self._write_metadata()

    def close(self) -> Path:
        """Flush and close; return the folder.

        :raises OSError: if the last flush fails (the bag is then that of the flush before; the
            metadata is still written to match it if the disk takes it).
        """
        with self._lock:
            if not self._mcap.closed:
                try:
                    self._mcap.close()
                finally:
                    try:
                        self._write_metadata()
                    except OSError:
                        if self._mcap.failed is None:
                            raise
        return self.folder

    def _write_metadata(self) -> None:
        # Replaced, not rewritten: a reader (or a crash) never sees half a file.
        temporary = self.folder / '.metadata.yaml.tmp'
        temporary.write_text(_dump_yaml(self._metadata()))
        os.replace(temporary, self.folder / 'metadata.yaml')

    def _metadata(self) -> dict:
        """``metadata.yaml`` as rosbag2 on Jazzy writes it (keys in its order)."""
        # What the file holds as of its last whole flush, never what was only taken.
        written = self._mcap.written
        count = written.message_count
        first = written.first_time if count else 0
        duration = written.last_time - first if count else 0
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
                 'message_count': written.channel_counts.get(t.channel, 0)}
                for t in self.topics.values() if t.channel <= written.channel_count],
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



class NotABagError(ValueError):
    """A path that is no bag: not a regular file (a FIFO would block its reader), not MCAP."""


def bag_file(path: str | Path) -> Path:
    """The MCAP file of a bag folder (or ``path`` itself if it is a file).

    :raises FileNotFoundError: if there is none.
    :raises NotABagError: if it is not a regular file (a FIFO, a device, a socket: reading one
        could block for ever).
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise FileNotFoundError(f'no .mcap file in {path}')
        path = files[0]
    elif not path.exists():
        raise FileNotFoundError(f'no .mcap file in {path}')
    if not stat.S_ISREG(path.stat().st_mode):
        raise NotABagError(f'{path} is not a regular file (a FIFO, device or socket?): not a bag')
    return path
