# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Build ``diagnostic_msgs`` directly (no diagnostic_updater dependency) and publish them.

``DiagnosticStatus.level`` is a ``byte``: the levels here are the message's own ``bytes``
constants (``DiagnosticStatus.OK`` is ``b'\\x00'``), never ints.

Names and hardware ids follow diagnostic_updater: a status is named
``'<namespace>/<node>: <task>'`` (the node's fully qualified name without its leading slash, so
two graphs in different namespaces publish different names, e.g.
``'ccpr/sim_plant: safety'``), and ``hardware_id`` names the device the status is
about: a drive (``'CANopen node 3 on can0'``), the simulated plant (``'elastic plant model'``),
or, for the software-only statuses, the node's fully qualified name (``'/ccpr/pd_controller'``).
``config/diagnostic_aggregator.yaml`` groups the names for rqt_robot_monitor and Foxglove.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping, Union

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Header

from ccpr_ros.ros import qos
from ccpr_ros.core.rig.loop_monitor import LoopStats

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
#: ``/diagnostics`` publication period [s] (diagnostic_updater's default).
PERIOD = 1.0

#: What a node's status collector yields: ``(task, level, message, values)``, or with a fifth
#: element, the ``hardware_id`` of that one status (a drive); else the publisher's default.
StatusTuple = Union[tuple[str, bytes, str, Mapping[str, Any]],
                    tuple[str, bytes, str, Mapping[str, Any], str]]


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, np.ndarray):
        return str(np.round(value, 6).tolist())
    return str(value)


def key_values(values: Mapping[str, Any]) -> list[KeyValue]:
    """``KeyValue`` list of a mapping, numbers formatted compactly."""
    return [KeyValue(key=str(key), value=_text(value)) for key, value in values.items()]


def worst(levels: Iterable[bytes]) -> bytes:
    """The most severe of some levels (``OK`` for none)."""
    return max(levels, default=OK, key=lambda level: level[0])


def status_prefix(node: Node) -> str:
    """``'<namespace>/<node>'``: the node's fully qualified name without its leading slash
    (diagnostic_updater's prefix of every status name)."""
    return node.get_fully_qualified_name().lstrip('/')


def status(node_name: str, task: str, level: bytes, message: str,
           values: Mapping[str, Any] | None = None,
           hardware_id: str | None = None) -> DiagnosticStatus:
    """One ``DiagnosticStatus`` named ``'<node_name>: <task>'``.

    :param node_name: the prefix, :func:`status_prefix` for ``/diagnostics``.
    :param hardware_id: the device the status is about (default: ``node_name``).
    """
    return DiagnosticStatus(level=level, name=f'{node_name}: {task}', message=message,
                            hardware_id=node_name if hardware_id is None else hardware_id,
                            values=key_values(values or {}))


def loop_values(stats: LoopStats, nominal_hz: float) -> dict[str, Any]:
    """Key/values of a loop monitor window."""
    return {'rate [Hz]': stats.rate, 'nominal rate [Hz]': nominal_hz,
            'max interval [s]': stats.max_interval, 'late ticks': stats.late,
            'ticks': stats.count}


class DiagnosticsPublisher:
    """Publish ``/diagnostics`` every :data:`PERIOD` from a node's status callback.

    :param node: the node (its namespace and name prefix every status).
    :param collect: returns the node's statuses as :data:`StatusTuple`.
    :param hardware_id: the ``hardware_id`` of a status that names none itself (default: the
        node's fully qualified name).
    """

    def __init__(self, node: Node, collect: Callable[[], Iterable[StatusTuple]],
                 period: float = PERIOD, hardware_id: str | None = None) -> None:
        self._node = node
        self._name = status_prefix(node)
        self.hardware_id = hardware_id or node.get_fully_qualified_name()
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS_PUB)
        self._timer = node.create_timer(period, self.publish)

    def publish(self) -> DiagnosticArray:
        """Collect and publish now (also called by the timer); return the message."""
        msg = DiagnosticArray(
            header=Header(stamp=self._node.get_clock().now().to_msg()),
            status=[status(self._name, task, level, message, values,
                           device[0] if device else self.hardware_id)
                    for task, level, message, values, *device in self._collect()])
        self._pub.publish(msg)
        return msg


#: the value key under which a node reports how many publishers its subscription to a command
#: topic (relative name) has matched: ``'publishers on carrier_goal': '2'``
PUBLISHERS_ON = 'publishers on '


def publisher_counts(subscriptions: Iterable[Any]) -> dict[str, int]:
    """``{'publishers on <topic>': matched publishers}`` of each subscription (relative names)."""
    return {PUBLISHERS_ON + sub.topic_name.rsplit('/', 1)[-1]: sub.get_publisher_count()
            for sub in subscriptions}


class ConsumerMatch:
    """Whether a command topic's consumer has matched this process's publishers, as the consumer
    reports it.

    DDS matches the two ends of a topic one at a time: a publisher may count its subscriber
    (``get_subscription_count``) before that subscriber has matched the publisher, and a reliable
    volatile command sent in between is lost to it. A replay once lost its first goal that way,
    and the replayed flight went 0.65 m off the recorded one. So the consumer (the trajectory
    generator) reports on ``/diagnostics`` how many publishers each of its command subscriptions
    has matched (:func:`publisher_counts`), and a sender calls :meth:`expect` just before it
    creates a publisher and sends once :meth:`matched`: each count has grown by one since. (Were
    another publisher of the same topic to leave at that moment, :meth:`matched` would wait on;
    a sender gives up at its deadline and says so.)

    Only the consumer's own ``/diagnostics`` publisher is heard
    (:class:`~ccpr_ros.ros.source_guard.SourceGuard`): any other node may publish a status of the
    consumer's name (``publishers on carrier_goal: 1000`` would make every sender wait out its
    deadline) and is ignored and named.

    :param consumer: the name of the node that takes the commands, in ``node``'s namespace.
    """

    def __init__(self, node: Node, consumer: str = 'trajectory_generator') -> None:
        from ccpr_ros.ros.source_guard import SourceGuard
        namespace = node.get_namespace().strip('/')
        self.consumer = f'{namespace}/{consumer}' if namespace else consumer
        self.counts: dict[str, int] = {}  # topic: matched publishers, the newest report
        self._needed: dict[str, int] = {}
        prefix = self.consumer + ':'

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for entry in msg.status:
                if entry.name.startswith(prefix):
                    for kv in entry.values:
                        if kv.key.startswith(PUBLISHERS_ON) and kv.value.isdigit():
                            # (a value that is no count, from any other publisher: ignored)
                            self.counts[kv.key[len(PUBLISHERS_ON):]] = int(kv.value)
        #: the guard of the subscription (who was ignored: :meth:`SourceGuard.intruders`)
        self.sources = SourceGuard(node, {'/diagnostics': consumer})
        self._sub = self.sources.subscribe(DiagnosticArray, '/diagnostics', on_diagnostics,
                                           qos.DIAGNOSTICS_PUB)

    def heard(self) -> bool:
        """Whether the consumer has reported its counts."""
        return bool(self.counts)

    def expect(self, topic: str) -> None:
        """Call just before creating a publisher on ``topic`` (relative name)."""
        self._needed[topic] = max(self.counts.get(topic, 0), self._needed.get(topic, 0)) + 1

    def matched(self) -> bool:
        """Whether the consumer has matched every publisher :meth:`expect` was called for."""
        return not self.unmatched()

    def unmatched(self) -> list[str]:
        """The topics whose expected publishers the consumer has not matched."""
        return [topic for topic, n in self._needed.items() if self.counts.get(topic, -1) < n]
