# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The ROS side of the safety supervisor, shared by sim_plant, sim_can and can_driver.

The checks and the stop are the core's
:class:`~ccpr_ros.core.safety.supervisor.SafetySupervisor`; this adapter adds what needs the
graph:

* ``safety_state`` (diagnostic_msgs/DiagnosticStatus, latched): the supervisor's state for the
  rest of the graph (``values``: ``state`` = waiting | following | disabled | stopping | holding
  | faulted, ``enabled``, ``trips``). The trajectory generator holds its reference at the
  carrier whenever the plant does not follow commands, so nothing runs ahead of a stopped rig.
* The command source: only the configured controller node (``command_source``, default
  ``pd_controller`` in the plant's namespace) may publish the command topic. Its messages are
  the only ones the plant reads (:mod:`ccpr_ros.ros.source_guard`, the rule of every internal
  topic, by publisher GID); the plant's input is stricter still: the graph is asked (4 Hz), and
  any other publisher, or two of that name, trips a controlled stop that ``~/reset_faults``
  clears only once it has gone. Every command must also answer a state this plant published
  (:class:`~ccpr_ros.core.safety.checks.CommandGate`), which a publisher that does not listen
  to the states cannot do.
* Rejections logged at most once a second per cause, with the count in between.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable, Iterator

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ccpr_ros.ros import diagnostics, qos
from ccpr_ros.core.safety import supervisor as safety
from ccpr_ros.core.safety.supervisor import SafetySupervisor, State

SOURCE_CHECK_PERIOD = 0.25  # [s] how often the graph is asked who publishes the commands
UNNAMED_GRACE = 2.0  # [s] a publisher may stay without a node name this long (discovery)
_UNKNOWN = '_NODE_NAME_UNKNOWN_'  # rmw's node name of an endpoint not yet matched to its node
STATE_PERIOD = 0.5  # [s] safety_state is re-sent this often besides on every change
_LEVEL = {State.WAITING: diagnostics.WARN, State.FOLLOWING: diagnostics.OK,
          State.DISABLED: diagnostics.WARN, State.STOPPING: diagnostics.ERROR,
          State.HOLDING: diagnostics.ERROR, State.FAULTED: diagnostics.ERROR}


def log_result(logger, ok: bool, text: str) -> None:
    """INFO for a success, ERROR for a refusal (rclpy wants one severity per call site)."""
    if ok:
        logger.info(text)
    else:
        logger.error(text)


class ThrottledLog:
    """Log a repeated condition at most once per ``period`` per cause, counting the rest."""

    def __init__(self, logger, period: float = 1.0) -> None:
        self._logger = logger
        self._period = period
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.counts: dict[str, int] = {}  # occurrences per cause
        self.lines = 0  # lines actually logged
        self._recent: dict[str, tuple[int, str]] = {}  # cause -> (count, last text) since taken

    def __call__(self, level: str, cause: str, text: str) -> None:
        self.counts[cause] = self.counts.get(cause, 0) + 1
        self._recent[cause] = (self._recent.get(cause, (0, ''))[0] + 1, text)
        now = time.monotonic()
        last = self._last.get(cause)
        if last is not None and now - last < self._period:
            self._suppressed[cause] = self._suppressed.get(cause, 0) + 1
            return
        self._last[cause] = now
        self.lines += 1
        more = self._suppressed.pop(cause, 0)
        suffix = f' ({more} more since the last such line)' if more else ''
        getattr(self._logger, level)(text + suffix)

    def take_recent(self) -> str:
        """What was refused since the last call, in one line ('' if nothing), for a WARN in
        /diagnostics: every refusal shows there too, not only in the log."""
        recent, self._recent = self._recent, {}
        return '; '.join(f'{count} x {cause} (last: {text})'
                         for cause, (count, text) in sorted(recent.items()))


class SupervisorAdapter:
    """Wire a :class:`SafetySupervisor` to a node (see the module docstring).

    Thread safety: the plant's loop thread and the executor both use the supervisor; every
    call goes through :attr:`lock`.

    :param command_topic: the topic whose publishers are checked (relative name).
    :param command_source: the one node allowed to publish it (relative to the namespace).
    """

    def __init__(self, node: Node, supervisor: SafetySupervisor, command_topic: str,
                 command_source: str, enabling: Callable[[], bool] | None = None) -> None:
        self.node = node
        self.supervisor = supervisor
        self._enabling = enabling
        self.lock = threading.RLock()
        self.log = ThrottledLog(node.get_logger())
        self._topic = node.resolve_topic_name(command_topic)
        ns = node.get_namespace().rstrip('/')
        self.expected_source = command_source if command_source.startswith('/') \
            else f'{ns}/{command_source}'
        self.foreign: list[str] = []
        #: the command topic's source guard (its ignored messages show in 'command source')
        self.sources: Any = None
        self._unnamed_since: float | None = None
        self._reported_trips = 0
        self._published: tuple | None = None
        self._pub = node.create_publisher(DiagnosticStatus, 'safety_state', qos.LATCHED)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._source_timer = node.create_timer(SOURCE_CHECK_PERIOD, self.check_sources,
                                               clock=steady)
        self._state_timer = node.create_timer(STATE_PERIOD, lambda: self.publish(force=True),
                                              clock=steady)

    # -- the command source ------------------------------------------------------------------

    def check_sources(self) -> None:
        """Ask the graph who publishes the command topic; trip on anyone but the controller.

        DDS discovers an endpoint before the name of its node: such a publisher counts once
        it has stayed nameless for ``UNNAMED_GRACE`` (a non-ROS DDS writer stays nameless).
        """
        names = [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                 for info in self.node.get_publishers_info_by_topic(self._topic)]
        now = time.monotonic()
        if any(_UNKNOWN in name for name in names):
            self._unnamed_since = self._unnamed_since or now
            if now - self._unnamed_since < UNNAMED_GRACE:
                names = [name for name in names if _UNKNOWN not in name]
        else:
            self._unnamed_since = None
        foreign = sorted({n for n in names if n != self.expected_source})
        if names.count(self.expected_source) > 1:
            foreign.append(f'{self.expected_source} (x{names.count(self.expected_source)}: '
                           f'two nodes of that name)')
        self.foreign = foreign
        if foreign:
            self.trip(safety.COMMAND_SOURCE,
                      f'{", ".join(foreign)} also publish{"es" if len(foreign) == 1 else ""} '
                      f'{self._topic}; only {self.expected_source} may command this plant')

    def reset_blocker(self) -> str | None:
        """Why a reset must wait (a foreign publisher still on the graph), or None."""
        self.check_sources()
        if self.foreign:
            return (f'{", ".join(self.foreign)} still publish {self._topic}: stop '
                    f'{"it" if len(self.foreign) == 1 else "them"} first')
        return None

    # -- trips and the state topic -----------------------------------------------------------

    def trip(self, cause: str, detail: str, controlled: bool = True) -> None:
        """Latch a trip found by the node (not by the core's checks), log it and tell the graph."""
        with self.lock:
            self.supervisor.trip(cause, detail, controlled=controlled)
        self.after_tick()

    def after_tick(self) -> None:
        """Log new trips and publish ``safety_state`` if it changed (cheap when nothing did)."""
        sup = self.supervisor
        if len(sup.trips) > self._reported_trips:
            for trip in sup.trips[self._reported_trips:]:
                if trip.cause == safety.REQUESTED:
                    self.node.get_logger().info(f'controlled stop: {trip.detail}')
                    continue
                what = 'stopping the carrier' if trip.controlled else 'braking the winches'
                self.node.get_logger().error(f'safety trip, {what}: {trip.describe()} '
                                             f'(latched until ~/reset_faults)')
            self._reported_trips = len(sup.trips)
        elif len(sup.trips) < self._reported_trips:
            self._reported_trips = len(sup.trips)
        self.publish()

    def publish(self, force: bool = False) -> None:
        """Send ``safety_state`` when the state changed (or ``force``)."""
        sup = self.supervisor
        state = self.state()
        key = (state, sup.enabled, len(sup.trips))
        if not force and key == self._published:
            return
        self._published = key
        self._pub.publish(diagnostics.status(
            self.node.get_name(), 'safety', _LEVEL[state], self.message(),
            {'state': state.value, 'enabled': sup.enabled, 'trips': sup.fault_text()}))

    def state(self) -> State:
        """The supervisor's state as the graph sees it: a plant whose drives are being enabled
        (asked for, or sim_can's automatic enable) is ``waiting``, as sim_plant is before its
        first command, so goals wait for it instead of being refused as for a disabled plant."""
        state = self.supervisor.state
        if state is State.DISABLED and self._enabling is not None and self._enabling():
            return State.WAITING
        return state

    def requested_stop(self) -> bool:
        """Whether the only latched trip is a stop the driver asked for (no fault)."""
        trips = self.supervisor.trips
        return bool(trips) and all(trip.cause == safety.REQUESTED for trip in trips)

    def message(self) -> str:
        """The supervisor's state in words."""
        sup = self.supervisor
        if sup.state.tripped and self.requested_stop():
            return f'{sup.state.value}: {sup.fault_text()}'
        if sup.state.tripped:
            return f'{sup.state.value} (latched until ~/reset_faults): {sup.fault_text()}'
        if self.state() is State.WAITING and not sup.enabled:
            return 'enabling the drives: holding until they follow'
        if not sup.enabled:
            return 'disabled: brakes hold'
        if sup.state is State.WAITING:
            return 'holding until the first valid command'
        return 'following commands'

    def statuses(self) -> Iterator[tuple[str, bytes, str, dict[str, Any]]]:
        """The diagnostics of the supervisor and of the command source."""
        sup = self.supervisor
        values: dict[str, Any] = {'state': self.state().value, 'enabled': sup.enabled,
                                  'checks': sup.checks}
        for cause, count in sorted(self.log.counts.items()):
            values[f'rejected: {cause}'] = count
        level = diagnostics.OK if self.requested_stop() else _LEVEL[self.state()]
        message = self.message()
        refused = self.log.take_recent()
        if refused:
            level = diagnostics.worst((level, diagnostics.WARN))
            message += f'; refused since the last report: {refused}'
        yield 'safety', level, message, values
        values = {'expected': self.expected_source}
        ignored = self.sources.intruders() if self.sources is not None else []
        if self.sources is not None:
            values['ignored messages'] = self.sources.ignored(self._topic)
        if self.foreign or ignored:
            text = f'foreign publishers on {self._topic}: {", ".join(self.foreign)}' \
                if self.foreign else 'no foreign publisher now'
            if ignored:
                text += f'; ignored commands from {", ".join(ignored)}'
            yield 'command source', diagnostics.ERROR, text, values
        else:
            yield 'command source', diagnostics.OK, f'{self.expected_source} only', values
