# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""One rule for every internal topic: a subscriber takes messages from its one publisher only.

Each topic of the loop and of the safety path has exactly one legitimate publisher in the
graph's namespace (:data:`ccpr_ros.ros.graph.TOPIC_SOURCES`). A :class:`SourceGuard`
subscription hands its callback only the messages whose publisher GID belongs to that node; a
message from any other publisher is dropped and counted, and each intruder is named once as an
ERROR (node name and GID) and on ``/diagnostics`` (:meth:`SourceGuard.statuses`).

Where the GID comes from: rclpy (7.1) takes each message with an ``rmw_message_info_t`` but
hands the callback only its timestamps and sequence numbers, never ``publisher_gid``; and its
default executor here (rclpy.experimental's EventsExecutor) takes messages in C++, out of
Python's reach (and fails on a callback that asks for the message info). So every guarded
subscription has a twin reader on the same topic and QoS (an rcl subscription no executor
waits on; both keep at least :data:`TWIN_DEPTH` samples) from which :class:`_GidReader`
takes the samples with ``rcl_take_serialized_message`` through ctypes, whose message info
carries the GID. The executor's subscription only wakes
the node: each of its messages stands for one sample, and its callback takes what the twin
holds and hands on the legitimate ones, in order (as many of the newest as the
subscription's own depth keeps). Both readers get each sample from the same
datagram in the same receive pass; when the twin has not got it yet, the callback waits for it
at most :data:`TWIN_WAIT` (a sample the twin never gets is never delivered).

Which GIDs are legitimate: the endpoints that ``get_publishers_info_by_topic`` lists under the
legitimate node's name, asked every :data:`REFRESH_PERIOD` of steady time and at once (at most
every :data:`UNKNOWN_REFRESH_PERIOD` per GID) when a message comes from a GID not yet known by
name, so the hot path is a set lookup of 16 bytes. A node that takes the legitimate name in a
second DDS participant is an impostor: the participant trusted before stays trusted, and with
none trusted before, neither is trusted (the topic falls silent, which the loop's watchdogs
handle) and both are named. An endpoint rmw has not yet matched to a node name is never
trusted; it is named as an intruder once it has stayed nameless for :data:`UNNAMED_GRACE`.
On a topic every node publishes (:data:`SHARED_TOPICS`: ``/diagnostics``, whose counts are
trusted from the trajectory generator alone) the graph's other nodes are ignored without being
named; any other node is an intruder there too.

The plant's command topic keeps its stricter rule on top
(:class:`~ccpr_ros.ros.supervision.SupervisorAdapter`): a second publisher of
``motor_commands`` trips a controlled stop, besides its messages being ignored here.
"""

from __future__ import annotations

import copy
import ctypes
import threading
import time
from typing import Any, Callable, Iterator, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type

from ccpr_ros.ros.graph import (CONTROL_NODES, JOY_NODE, OPERATOR_NODES, PLANTS,
                                TOPIC_SOURCES)

REFRESH_PERIOD = 0.5  # [s] steady: how often the graph is asked who publishes each topic
UNKNOWN_REFRESH_PERIOD = 0.05  # [s] the soonest the graph is asked again for an unknown GID
UNNAMED_GRACE = 2.0  # [s] an endpoint may stay without a node name this long (discovery)
TWIN_WAIT = 0.002  # [s] longest wait for the twin reader's copy of a sample
#: samples the twin reader keeps at least: an intruder's flood must not push the legitimate
#: publisher's samples out of a short history (a keep-last-1 loop subscription) before they
#: are taken; of each batch the callback still gets only as many as the subscription keeps
TWIN_DEPTH = 64
_UNKNOWN = '_NODE_NAME_UNKNOWN_'  # rmw's node name of an endpoint not yet matched to its node
GID_SIZE = 16  # bytes of an rmw GID in Jazzy (RMW_GID_STORAGE_SIZE)
_PREFIX = 12  # bytes of a GID naming the DDS participant (the RTPS GUID prefix)
_TAKE_OK = 0  # RCL_RET_OK; RCL_RET_SUBSCRIPTION_TAKE_FAILED (401): nothing to take
#: topics every node of the graph publishes (one node's content is trusted from it alone):
#: the graph's other nodes are ignored there without being named as intruders
SHARED_TOPICS = ('/diagnostics',)
_GRAPH_NODES = (*PLANTS.values(), *CONTROL_NODES, *OPERATOR_NODES, JOY_NODE)


def gid_text(gid: bytes) -> str:
    """A GID as ``ros2 topic info -v`` prints it (``01.0f.78...``)."""
    return '.'.join(f'{b:02x}' for b in gid)


# -- rcl through ctypes -------------------------------------------------------------------------

class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):  # rcutils_uint8_array_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):  # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64), ('publisher_gid', _Gid),
                ('from_intra_process', ctypes.c_bool)]


def _loaded_library(name: str) -> str:
    """The path of a shared library rclpy has loaded into this process."""
    with open('/proc/self/maps', encoding='utf-8') as maps:
        for line in maps:
            path = line.rstrip().split(' ')[-1]
            if path.endswith('/' + name):
                return path
    raise RuntimeError(f'{name} is not loaded: the source guard needs the rcl that rclpy uses')


class _Rcl:
    """The three rcl/rcutils functions the twin reader needs (loaded once)."""

    _instance: '_Rcl | None' = None

    def __init__(self) -> None:
        rcl = ctypes.CDLL(_loaded_library('librcl.so'))
        rcutils = ctypes.CDLL(_loaded_library('librcutils.so'))
        self.take = rcl.rcl_take_serialized_message
        self.take.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage),
                              ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        self.take.restype = ctypes.c_int
        self.default_allocator = rcutils.rcutils_get_default_allocator
        self.default_allocator.restype = _Allocator
        self.init = rcutils.rcutils_uint8_array_init
        self.init.argtypes = [ctypes.POINTER(_SerializedMessage), ctypes.c_size_t,
                              ctypes.POINTER(_Allocator)]
        self.fini = rcutils.rcutils_uint8_array_fini
        self.fini.argtypes = [ctypes.POINTER(_SerializedMessage)]

    @classmethod
    def get(cls) -> '_Rcl':
        if cls._instance is None:
            cls._instance = _Rcl()
        return cls._instance


class _GidReader:
    """The twin reader: the same samples as the subscription, taken with their publisher GID."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos_profile: QoSProfile) -> None:
        self._rcl = _Rcl.get()
        check_is_valid_msg_type(msg_type)  # imports the type support
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos_profile.get_c_qos_profile())
        self._buffer = _SerializedMessage()
        allocator = self._rcl.default_allocator()
        if self._rcl.init(ctypes.byref(self._buffer), 512, ctypes.byref(allocator)) != 0:
            raise MemoryError('cannot allocate the twin reader buffer')
        self._info = _MessageInfo()

    def take(self) -> list[tuple[bytes, bytes]]:
        """Every sample the twin holds: ``(publisher GID, serialized message)``, oldest first."""
        info, buffer, taken = self._info, self._buffer, []
        if self.handle is None:  # destroyed (a callback may still be on its way)
            return taken
        with self.handle:
            while self._rcl.take(self.handle.pointer, ctypes.byref(buffer),
                                 ctypes.byref(info), None) == _TAKE_OK:
                taken.append((bytes(info.publisher_gid.data),
                              ctypes.string_at(buffer.buffer, buffer.buffer_length)))
        return taken

    def destroy(self) -> None:
        """Release the reader and its buffer (again: nothing)."""
        if self.handle is None:
            return
        self._rcl.fini(ctypes.byref(self._buffer))
        handle, self.handle = self.handle, None
        handle.destroy_when_not_in_use()


# -- the guard ----------------------------------------------------------------------------------

class _TopicSources:
    """Who may publish one topic, and whom its subscriptions have refused."""

    def __init__(self, topic: str, allowed: tuple[str, ...],
                 bystanders: tuple[str, ...] = ()) -> None:
        self.topic = topic  # fully qualified
        self.allowed = allowed  # fully qualified node names
        self.bystanders = bystanders  # publishers ignored but not intruders (shared topics)
        self.trusted: frozenset[bytes] = frozenset()
        self.pinned: bytes | None = None  # the trusted DDS participant (GID prefix)
        self.names: dict[bytes, str] = {}  # GID -> node of every publisher seen
        self.unnamed_since: dict[bytes, float] = {}
        self.intruders: dict[bytes, str] = {}  # GID -> node, named once
        self.ambiguous = ''  # why no publisher is trusted although one has the name
        self.ignored = 0  # messages refused
        self.unattributed = 0  # messages whose GID was not found
        self.asked: dict[bytes, float] = {}  # GID -> when its message made us ask the graph


class GuardedSubscription:
    """A subscription that hands ``callback`` only its legitimate publisher's messages.

    ``topic_name`` and ``get_publisher_count()`` are the subscription's (for
    :func:`~ccpr_ros.ros.diagnostics.publisher_counts`).
    """

    def __init__(self, guard: 'SourceGuard', sources: _TopicSources, msg_type: Any,
                 topic: str, callback: Callable[[Any], Any], qos_profile: QoSProfile,
                 raw: bool) -> None:
        self._guard, self._sources = guard, sources
        self._msg_type, self._callback, self._raw = msg_type, callback, raw
        self._lock = threading.Lock()
        self._owed = 0  # samples the subscription got that the twin has not given yet
        #: the newest samples of a batch the callback gets (keep-last depth; None: all)
        self._keep = None if qos_profile.history is HistoryPolicy.KEEP_ALL \
            else max(1, qos_profile.depth)
        # both readers: the same QoS with a longer history (TWIN_DEPTH), so that each sample
        # wakes the callback once and none is pushed out by a flood before it is taken
        profile = copy.copy(qos_profile)
        if profile.history is not HistoryPolicy.KEEP_ALL:
            profile.depth = max(profile.depth, TWIN_DEPTH)
        self._twin = _GidReader(guard.node, msg_type, topic, profile)
        self.subscription = guard.node.create_subscription(msg_type, topic, self._on_message,
                                                           profile, raw=True)
        self.topic_name = self.subscription.topic_name

    def get_publisher_count(self) -> int:
        return self.subscription.get_publisher_count()

    def take(self) -> list[tuple[bytes, bytes]]:
        """The twin's samples for one message of the subscription (waiting for the twin's copy
        at most ``TWIN_WAIT``)."""
        with self._lock:
            taken = self._twin.take()
            # the twin may be ahead (several samples taken at one wake): then owed < 0
            self._owed += 1 - len(taken)
            if self._owed > 0:
                deadline = time.monotonic() + TWIN_WAIT
                while self._owed > 0 and time.monotonic() < deadline:
                    time.sleep(0.00005)
                    more = self._twin.take()
                    self._owed -= len(more)
                    taken += more
                if self._owed > 0:  # lost to the twin: do not wait for it again
                    self._sources.unattributed += self._owed
                    self._owed = 0
        return taken

    def _on_message(self, _data: bytes) -> None:
        sources = self._sources
        legitimate = []
        for gid, data in self.take():
            if gid in sources.trusted or self._guard.admits_after_refresh(sources, gid):
                legitimate.append(data)
            else:
                sources.ignored += 1
        if self._keep is not None:
            legitimate = legitimate[-self._keep:]
        for data in legitimate:
            if self._twin.handle is None:  # a callback before destroyed the subscription
                return
            self._callback(data if self._raw else deserialize_message(data, self._msg_type))

    def destroy(self) -> None:
        """Unsubscribe (the subscription and its twin)."""
        self._guard.forget(self)
        self._guard.node.destroy_subscription(self.subscription)
        with self._lock:
            self._twin.destroy()


class SourceGuard:
    """The guarded subscriptions of one node (module docstring).

    :param node: the subscribing node; the legitimate publishers are named relative to its
        namespace.
    :param sources: the legitimate publisher(s) of each topic (relative topic name -> node
        names, relative to the namespace or absolute); default
        :data:`ccpr_ros.ros.graph.TOPIC_SOURCES`. A Python argument only: nothing on the graph
        can change whom a node trusts.
    """

    def __init__(self, node: Node,
                 sources: Mapping[str, Sequence[str] | str] | None = None) -> None:
        self.node = node
        self._table = {**TOPIC_SOURCES, **{topic: (names,) if isinstance(names, str)
                                           else tuple(names)
                                           for topic, names in (sources or {}).items()}}
        self._topics: dict[str, _TopicSources] = {}
        self._subscriptions: list[GuardedSubscription] = []
        self._timer = node.create_timer(REFRESH_PERIOD, self.refresh,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        node.context.on_shutdown(self.destroy)

    def _absolute(self, name: str) -> str:
        ns = self.node.get_namespace().rstrip('/')
        return name if name.startswith('/') else f'{ns}/{name}'

    def allowed(self, topic: str) -> tuple[str, ...]:
        """The fully qualified names of the nodes that may publish ``topic`` (relative)."""
        if topic not in self._table:
            raise ValueError(f'no legitimate publisher is named for {topic!r}; known: '
                             f'{", ".join(sorted(self._table))} (ccpr_ros.ros.graph.'
                             f'TOPIC_SOURCES)')
        return tuple(self._absolute(name) for name in self._table[topic])

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], Any],
                  qos_profile: QoSProfile, *, raw: bool = False,
                  source_topic: str | None = None) -> GuardedSubscription:
        """Subscribe ``callback`` to ``topic`` from its legitimate publisher only.

        :param source_topic: the key of :data:`~ccpr_ros.ros.graph.TOPIC_SOURCES` when it is
            not ``topic`` itself (``trajectory_generator/goal_status``).
        """
        allowed = self.allowed(source_topic or topic)
        resolved = self.node.resolve_topic_name(topic)
        sources = self._topics.get(resolved)
        if sources is None:
            bystanders = tuple(self._absolute(name) for name in _GRAPH_NODES) \
                if resolved in SHARED_TOPICS else ()
            sources = self._topics[resolved] = _TopicSources(resolved, allowed, bystanders)
        subscription = GuardedSubscription(self, sources, msg_type, topic, callback,
                                           qos_profile, raw)
        self._subscriptions.append(subscription)
        self._refresh_topic(sources)
        return subscription

    # -- the graph -------------------------------------------------------------------------------

    def refresh(self) -> None:
        """Ask the graph who publishes each guarded topic (timer; also after an unknown GID)."""
        for sources in self._topics.values():
            self._refresh_topic(sources)

    def admits_after_refresh(self, sources: _TopicSources, gid: bytes) -> bool:
        """Whether a GID not trusted so far is the legitimate publisher after all (it was not
        yet on the graph); names an intruder. At most every ``UNKNOWN_REFRESH_PERIOD``."""
        now = time.monotonic()
        if _UNKNOWN in sources.names.get(gid, _UNKNOWN) and \
                now - sources.asked.get(gid, -1e9) >= UNKNOWN_REFRESH_PERIOD:
            if len(sources.asked) > 256:
                sources.asked.clear()
            sources.asked[gid] = now
            self._refresh_topic(sources)
        if gid in sources.trusted:
            return True
        if gid not in sources.intruders and gid in sources.names \
                and _UNKNOWN not in sources.names[gid]:
            self._name_intruder(sources, gid, sources.names[gid])
        return False

    def _refresh_topic(self, sources: _TopicSources) -> None:
        now = time.monotonic()
        infos = self.node.get_publishers_info_by_topic(sources.topic)
        names: dict[bytes, str] = {}
        for info in infos:
            gid = bytes(info.endpoint_gid)
            if len(gid) != GID_SIZE:
                raise RuntimeError(f'rmw GIDs of {len(gid)} bytes; the source guard reads '
                                   f'{GID_SIZE} (rmw_message_info_t of Jazzy)')
            names[gid] = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
        sources.names = names
        legitimate = {gid for gid, name in names.items() if name in sources.allowed}
        participants = {gid[:_PREFIX] for gid in legitimate}
        if len(participants) > 1:
            keep = sources.pinned if sources.pinned in participants else None
            impostors = sorted(names[gid] for gid in legitimate if gid[:_PREFIX] != keep)
            sources.ambiguous = (f'{len(participants)} DDS participants publish '
                                 f'{sources.topic} as {", ".join(sorted(set(impostors)))}')
            legitimate = {gid for gid in legitimate if gid[:_PREFIX] == keep}
        else:
            sources.ambiguous = ''
            sources.pinned = next(iter(participants)) if participants else None
        sources.trusted = frozenset(legitimate)
        for gid in list(sources.unnamed_since):
            if gid not in names:
                del sources.unnamed_since[gid]
        for gid, name in names.items():
            if gid in legitimate or gid in sources.intruders:
                continue
            if _UNKNOWN in name:
                since = sources.unnamed_since.setdefault(gid, now)
                if now - since < UNNAMED_GRACE:
                    continue
                name = 'a DDS writer without a ROS node name'
            self._name_intruder(sources, gid, name)

    def _name_intruder(self, sources: _TopicSources, gid: bytes, name: str) -> None:
        if name in sources.bystanders:
            return
        sources.intruders[gid] = name
        allowed = ' or '.join(sources.allowed)
        self.node.get_logger().error(
            f'intruder on {sources.topic}: {name} (GID {gid_text(gid)}) publishes it; its '
            f'messages are ignored: only {allowed} may publish {sources.topic}'
            + (f' ({sources.ambiguous})' if sources.ambiguous else ''))

    # -- reporting --------------------------------------------------------------------------------

    def intruders(self, topic: str | None = None) -> list[str]:
        """``'<node> (GID ..)'`` of every intruder named so far (on ``topic``, relative)."""
        wanted = None if topic is None else self.node.resolve_topic_name(topic)
        return [f'{name} (GID {gid_text(gid)})' for sources in self._topics.values()
                if wanted in (None, sources.topic)
                for gid, name in sources.intruders.items()]

    def ignored(self, topic: str) -> int:
        """Messages on ``topic`` (relative) refused so far."""
        sources = self._topics.get(self.node.resolve_topic_name(topic))
        return 0 if sources is None else sources.ignored

    def statuses(self) -> Iterator[tuple[str, bytes, str, dict[str, Any]]]:
        """One ``sources`` status: ERROR naming every intruder, else OK."""
        values: dict[str, Any] = {}
        problems = []
        for sources in self._topics.values():
            values[f'ignored on {sources.topic}'] = sources.ignored
            if sources.unattributed:
                values[f'unattributed on {sources.topic}'] = sources.unattributed
            if sources.intruders:
                problems.append(f'{sources.topic} from ' + ', '.join(
                    f'{name} (GID {gid_text(gid)})' for gid, name in sources.intruders.items()))
            if sources.ambiguous:
                problems.append(sources.ambiguous)
        if problems:
            yield ('sources', DiagnosticStatus.ERROR,
                   'intruders ignored: ' + '; '.join(problems), values)
        else:
            yield ('sources', DiagnosticStatus.OK, 'every topic from its own publisher only',
                   values)

    def forget(self, subscription: GuardedSubscription) -> None:
        """Stop guarding a subscription being destroyed."""
        if subscription in self._subscriptions:
            self._subscriptions.remove(subscription)

    def destroy(self) -> None:
        """Release the twin readers (also at the context's shutdown)."""
        subscriptions, self._subscriptions = self._subscriptions, []
        for subscription in subscriptions:
            try:
                subscription._twin.destroy()
            except Exception:  # noqa: BLE001 - the node may be gone already
                pass


__all__ = ['GuardedSubscription', 'SourceGuard', 'gid_text']
