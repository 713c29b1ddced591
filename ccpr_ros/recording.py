# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Record the graph to a ROS 2 bag in MCAP format, and rebuild a run's time series from it.

Recording is what ``ros2 bag record -a -s mcap`` does, without the ``ros2`` CLI: every topic is
found by graph discovery, subscribed with a QoS that matches its publishers, received as the
serialized CDR bytes (``raw=True``, no deserialization) and written as it came. Each channel
carries its full message definition in the ``ros2msg`` encoding (the ``.msg`` files of the
installed message packages, dependencies appended after an 80-``=`` delimiter, as rosbag2 does),
so Foxglove, ``ros2 bag`` and :mod:`mcap_ros2` read the bag without the message packages. The
folder holds ``<name>_0.mcap`` and a rosbag2 ``metadata.yaml``::

    python -m ccpr_ros.recording out/recording          # until Ctrl-C
    ros2 bag info out/recording                          # on a ROS machine

:func:`read_timeseries` turns a recording of the sim or hardware graph into the columns of
:data:`ccpr_ros.core.report.COLUMNS`, so the demo writes the same CSV and figures as the headless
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
import sys
import threading
import time
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml

DELIMITER = '=' * 80
PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
RECORDER_NODE = 'ccpr_recorder'
_INFINITE_SEC = 2147483647
_INFINITE_NSEC = 4294967295


# --- message definitions ------------------------------------------------------------------------

def _share_dirs() -> list[Path]:
    """Where ``share/<pkg>/msg/*.msg`` live: the ament prefixes, then this interpreter's prefix."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [Path(sys.prefix), Path(sys.base_prefix), Path('/opt/ros/jazzy')]
    return [p / 'share' for p in prefixes]


def _split_type(name: str, package: str | None = None) -> tuple[str, str]:
    """``pkg/msg/Type``, ``pkg/Type`` or (inside ``package``) ``Type`` -> ``(pkg, Type)``."""
    parts = name.split('/')
    if len(parts) == 3:
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    if name == 'Header':
        return 'std_msgs', 'Header'
    if package is None:
        raise ValueError(f'message type {name!r} needs a package (pkg/msg/Type)')
    return package, name


def _msg_text(package: str, name: str) -> str:
    for share in _share_dirs():
        path = share / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError(
        f'no {package}/msg/{name}.msg under any of {[str(s) for s in _share_dirs()]}')


def _field_types(text: str, package: str) -> list[tuple[str, str]]:
    """Non-primitive field types of a ``.msg`` text, in order of appearance."""
    found = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        token = re.sub(r'\[.*\]$', '', token)            # arrays: T[], T[3], T[<=5]
        token = re.sub(r'<=\d+$', '', token)              # bounded strings: string<=10
        if token in PRIMITIVES:
            continue
        found.append(_split_type(token, package))
    return found


def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``).

    The type's own ``.msg`` text comes first; every type it uses, recursively and once, follows
    after the two-line delimiter ``====...`` / ``MSG: pkg/Type`` (rosbag2's
    ``message_definition_encoding.md``).

    :raises FileNotFoundError: if a ``.msg`` file is not installed.
    """
    package, name = _split_type(type_name)
    top = _msg_text(package, name)
    seen = {(package, name)}
    parts = []

    def visit(pkg: str, text: str) -> None:
        for dep in _field_types(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = _msg_text(*dep)
            parts.append(f'{DELIMITER}\nMSG: {dep[0]}/{dep[1]}\n{dep_text}')
            visit(dep[0], dep_text)

    visit(package, top)
    return '\n'.join([top.rstrip('\n')] + [p.rstrip('\n') for p in parts]) + '\n'


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


# --- writing ------------------------------------------------------------------------------------

@dataclasses.dataclass
class _Topic:
    name: str
    type: str
    qos_yaml: str
    type_hash: str
    channel: int
    count: int = 0


class BagWriter:
    """A rosbag2-style folder with one MCAP file; messages go in as serialized CDR bytes.

    Thread-safe: :meth:`write` may be called from any executor thread.
    """

    def __init__(self, folder: str | Path, compression: str = 'lz4') -> None:
        from mcap.writer import CompressionType, Writer

        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise FileExistsError(f'recording folder {self.folder} exists and is not empty')
        self.folder.mkdir(parents=True, exist_ok=True)
        self.file_name = f'{self.folder.name}_0.mcap'
        self._stream = (self.folder / self.file_name).open('wb')
        compressions = {'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}
        self._writer = Writer(self._stream, compression=compressions[compression])
        self._writer.start(profile='ros2', library='ccpr_ros.recording')
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self._lock = threading.Lock()
        self._first = None
        self._last = None
        self._closed = False

    def add_topic(self, name: str, type_name: str, qos_yaml: str = '',
                  type_hash: str = '') -> None:
        """Register a channel (and its schema on first use of the type)."""
        with self._lock:
            if name in self.topics:
                return
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode())
            metadata = {'offered_qos_profiles': qos_yaml}
            if type_hash:
                metadata['topic_type_hash'] = type_hash
            channel = self._writer.register_channel(
                topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
                metadata=metadata)
            self.topics[name] = _Topic(name, type_name, qos_yaml, type_hash, channel)

    def write(self, topic: str, data: bytes, log_time: int | None = None) -> None:
        """Append one serialized message received at ``log_time`` [ns since the epoch]."""
        stamp = time.time_ns() if log_time is None else log_time
        with self._lock:
            if self._closed:
                return
            entry = self.topics[topic]
            self._writer.add_message(channel_id=entry.channel, log_time=stamp,
                                     publish_time=stamp, data=data, sequence=entry.count)
            entry.count += 1
            self._first = stamp if self._first is None else min(self._first, stamp)
            self._last = stamp if self._last is None else max(self._last, stamp)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def close(self) -> Path:
        """Finish the MCAP file and write ``metadata.yaml``; return the folder."""
        with self._lock:
            if self._closed:
                return self.folder
            self._closed = True
            self._writer.finish()
            self._stream.close()
        (self.folder / 'metadata.yaml').write_text(yaml.safe_dump(self._metadata(),
                                                                  sort_keys=False))
        return self.folder

    def _metadata(self) -> dict:
        first = self._first or 0
        duration = (self._last or 0) - first
        return {'rosbag2_bagfile_information': {
            # Version 5 (no type hashes, QoS as a YAML string) is read by every newer rosbag2.
            'version': 5,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': first},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': t.qos_yaml},
                 'message_count': t.count}
                for t in self.topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{'path': self.file_name,
                       'starting_time': {'nanoseconds_since_epoch': first},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
        }}


def _duration_dict(duration: Any) -> dict:
    ns = int(duration.nanoseconds)
    if ns <= 0 or ns >= _INFINITE_SEC * 10**9:
        return {'sec': _INFINITE_SEC, 'nsec': _INFINITE_NSEC}
    return {'sec': ns // 10**9, 'nsec': ns % 10**9}


def qos_yaml(profiles: Sequence[Any]) -> str:
    """The publishers' QoS profiles in rosbag2's ``offered_qos_profiles`` YAML form."""
    entries = [{
        'history': int(q.history.value), 'depth': int(q.depth),
        'reliability': int(q.reliability.value), 'durability': int(q.durability.value),
        'deadline': _duration_dict(q.deadline), 'lifespan': _duration_dict(q.lifespan),
        'liveliness': int(q.liveliness.value),
        'liveliness_lease_duration': _duration_dict(q.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions),
    } for q in profiles]
    return yaml.safe_dump(entries, sort_keys=False) if entries else ''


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

    :param node: an rclpy node to attach to (its executor must be spinning).
    :param writer: where the messages go.
    :param topics: record only these fully qualified topic names (default: all).
    :param discovery_period: how often to look for new topics [s].
    """

    def __init__(self, node: Any, writer: BagWriter, topics: Iterable[str] | None = None,
                 discovery_period: float = 0.25) -> None:
        self.node = node
        self.writer = writer
        self.only = set(topics) if topics else None
        self._subscriptions: dict[str, Any] = {}
        self._skipped: set[str] = set()
        # Discovery runs from the timer only: rclpy's EventsExecutor picks up entities created
        # inside its callbacks, not ones created on a node already added but not yet spinning.
        self._timer = node.create_timer(discovery_period, self.discover)

    @property
    def recorded_topics(self) -> list[str]:
        return sorted(self._subscriptions)

    def discover(self) -> None:
        """Subscribe to topics seen for the first time."""
        for name, types in self.node.get_topic_names_and_types():
            if name in self._subscriptions or name in self._skipped:
                continue
            if self.only is not None and name not in self.only:
                continue
            publishers = [p for p in self.node.get_publishers_info_by_topic(name)
                          if p.node_name != self.node.get_name()]
            if not publishers:
                continue  # a subscription only; nothing to record yet
            type_name = types[0]
            try:
                cls = message_class(type_name)
                profiles = [p.qos_profile for p in publishers]
                type_hash = str(getattr(publishers[0], 'topic_type_hash', '') or '')
                self.writer.add_topic(name, type_name, qos_yaml(profiles), type_hash)
            except (ImportError, AttributeError, FileNotFoundError, ValueError) as exc:
                self.node.get_logger().warning(f'not recording {name} ({type_name}): {exc}')
                self._skipped.add(name)
                continue
            self._subscriptions[name] = self.node.create_subscription(
                cls, name, self._callback(name), subscription_qos(profiles), raw=True)
            self.node.get_logger().debug(f'recording {name} ({type_name})')

    def _callback(self, topic: str):
        write = self.writer.write

        def on_message(data: bytes) -> None:
            write(topic, data, time.time_ns())
        return on_message


def record(folder: str | Path, topics: Iterable[str] | None = None,
           stop: threading.Event | None = None, ready_file: str | Path | None = None) -> Path:
    """Record until ``stop`` is set or SIGINT/SIGTERM arrives; return the bag folder.

    :param ready_file: written (with the pid) once the first message is recorded.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        from rclpy.experimental import EventsExecutor as Executor
    except ImportError:  # pragma: no cover - rclpy older than 7.1.4
        from rclpy.executors import SingleThreadedExecutor as Executor

    stop = stop or threading.Event()
    writer = BagWriter(folder)
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'],
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(RECORDER_NODE, start_parameter_services=False)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    executor = Executor()
    executor.add_node(node)
    GraphRecorder(node, writer, topics)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if ready_file and writer.message_count:
                Path(ready_file).write_text(str(os.getpid()))
                ready_file = None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        writer.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return writer.folder


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ccpr_ros.recording FOLDER [--topics T ...]``: record until Ctrl-C/SIGTERM."""
    parser = argparse.ArgumentParser(prog='python -m ccpr_ros.recording', description=__doc__
                                     .split('\n\n')[0])
    parser.add_argument('folder', help='bag folder to create (must not exist or be empty)')
    parser.add_argument('--topics', nargs='*', help='fully qualified topics (default: all)')
    parser.add_argument('--ready-file', help='write the pid here once the first message is in')
    args = parser.parse_args(argv)
    try:
        folder = record(args.folder, args.topics, ready_file=args.ready_file)
    except FileExistsError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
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


def read_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded message)`` in log-time order (no ROS needed)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with bag_file(path).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        wanted = list(topics) if topics is not None else None
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=wanted):
            yield channel.topic, message.log_time, decoded


def topic_summary(path: str | Path) -> dict[str, tuple[str, int]]:
    """``{topic: (type, message count)}`` from the MCAP summary section."""
    from mcap.reader import make_reader

    with bag_file(path).open('rb') as stream:
        summary = make_reader(stream).get_summary()
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return {c.topic: (summary.schemas[c.schema_id].name, counts.get(c.id, 0))
            for c in summary.channels.values()}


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
    """Rebuild the :data:`ccpr_ros.core.report.COLUMNS` time series from a graph recording.

    ``carrier_setpoint`` gives the reference position, ``carrier_position`` the carrier,
    ``winch_setpoint`` the winch references, ``joint_states`` the winch angles,
    ``motor_commands`` the control signals (saturated when ``|u| >= voltage_limit - 1e-9``) and
    ``cable_states`` the rope tensions (slack when the tension is ``<= 0``; ``force_i`` is the
    paper's ``F_i = -tension`` when ``rig.plant.model`` is ``paper``). Everything is
    resampled on the ``joint_states`` stamps (the control ticks): positions and angles by linear
    interpolation, control signals and flags by the latest sample (what the plant held).

    :param rig: :class:`ccpr_ros.core.config.Rig` for joint/cable order and the voltage limit
        (default: the shipped ``ccpr.yaml``).
    :param namespace: the graph's namespace (default: any; topics matched by their last name).
    :param start_ns: ``t = 0`` [ns, the graph's ROS time, as in the header stamps]: samples
        stamped before it are dropped. Default: the first ``joint_states`` stamp.
    :param end_ns: samples stamped after this are dropped [ns].
    :raises ValueError: if a needed topic is missing from the recording.
    """
    from ccpr_ros.core.config import load_rig
    from ccpr_ros.core.report import COLUMNS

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
    # paper's F_i = -tension for the paper model (core/sim_readout.py), the tension otherwise.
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
