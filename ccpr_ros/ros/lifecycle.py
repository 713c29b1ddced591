# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Drive a managed (lifecycle) node through its transitions: what ``ccpr_bringup hardware`` does
with ``can_driver`` (``ccpr.launch.py mode:=hardware`` does the same with launch_ros events).

:func:`bring_up` calls the node's ``~/change_state`` service (lifecycle_msgs/srv/ChangeState)
from a short-lived client node of its own: configure, then activate. A transition the node
refuses comes back with the reason the node published on ``/diagnostics`` (can_driver reports
a failed boot there at once), so the caller can say why.

:class:`LifecycleWatch` then follows the node for as long as the graph runs: a managed driver
that leaves ``active`` (a ``shutdown`` to ``finalized``, a ``deactivate``, an error) holds no
drive any more, so a graph that runs on would be a controller steering a dead plant. It reads
the node's ``~/transition_event`` (lifecycle_msgs/TransitionEvent) and, in case an event is
lost, asks ``~/get_state`` every :data:`STATE_POLL`; the owner (``ccpr_bringup``) stops the
graph on the first :meth:`LifecycleWatch.problem`.
"""

from __future__ import annotations

import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State, Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetState
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP}


def bring_up(node: str, namespace: str, transitions: tuple[str, ...] = ('configure', 'activate'),
             timeout: float = 60.0) -> str | None:
    """Take the managed node ``/<namespace>/<node>`` through ``transitions``.

    :param timeout: longest wait [s] for the service to appear and for each transition (a boot
        waits for the drives).
    :returns: ``None`` on success, else why it failed (naming the transition).
    """
    fqn = _fully_qualified(node, namespace)
    context = Context()
    rclpy.init(context=context)
    client_node = rclpy.create_node(f'ccpr_lifecycle_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client_node)
    errors: list[str] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(f'{node}: ') and status.level == DiagnosticStatus.ERROR:
                errors.append(status.message)

    client_node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
    client = client_node.create_client(ChangeState, f'{fqn}/change_state')
    try:
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                return f'{fqn}/change_state did not appear within {timeout:g} s'
            executor.spin_once(timeout_sec=0.1)
        for name in transitions:
            errors.clear()
            request = ChangeState.Request()
            request.transition.id = TRANSITIONS[name]
            future = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not future.done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
            if not future.done():
                return f'{name} of {fqn} did not finish within {timeout:g} s'
            if not future.result().success:
                end = time.monotonic() + 1.0  # the node's diagnostics say why
                while not errors and time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.1)
                why = errors[-1] if errors else 'see its log'
                return f'{name} of {fqn} failed: {why}'
        return None
    finally:
        executor.shutdown()
        client_node.destroy_node()
        rclpy.try_shutdown(context=context)


STATE_POLL = 1.0  # [s] between ``~/get_state`` calls of a LifecycleWatch
TRANSITION_GRACE = 5.0  # [s] a node may stay in a transition state (shuttingdown, ...)
PRIMARY_STATES = (State.PRIMARY_STATE_UNKNOWN, State.PRIMARY_STATE_UNCONFIGURED,
                  State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE,
                  State.PRIMARY_STATE_FINALIZED)


def _fully_qualified(node: str, namespace: str) -> str:
    return f"/{namespace.strip('/')}/{node}".replace('//', '/')


class LifecycleWatch:
    """Follows the managed node ``/<namespace>/<node>`` once it is active (module docstring).

    A client node of its own context; the owner calls :meth:`poll` between its own steps (no
    thread: bringup forks its children from the main thread) and :meth:`close` at the end.
    """

    def __init__(self, node: str, namespace: str) -> None:
        self.fqn = _fully_qualified(node, namespace)
        self._problem: str | None = None
        self._context = Context()
        rclpy.init(args=['--ros-args', '--disable-rosout-logs'], context=self._context)
        self._node = rclpy.create_node(f'ccpr_lifecycle_watch_{os.getpid()}',
                                       context=self._context, start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._node.create_subscription(TransitionEvent, f'{self.fqn}/transition_event',
                                       self._on_event, 10)
        self._get_state = self._node.create_client(GetState, f'{self.fqn}/get_state')
        self._pending = None
        self._asked = -1e9
        self._transitional_since: float | None = None

    def _left_active(self, state: State, how: str) -> None:
        """Note a state other than active; a transition state (``shuttingdown``, ...) only
        once it has lasted :data:`TRANSITION_GRACE` (its primary state follows at once)."""
        if self._problem is not None or state.id == State.PRIMARY_STATE_ACTIVE:
            self._transitional_since = None
            return
        label = state.label or f'state {state.id}'
        if state.id not in PRIMARY_STATES:
            now = time.monotonic()
            if self._transitional_since is None:
                self._transitional_since = now
            if now - self._transitional_since < TRANSITION_GRACE:
                return
            label = f'still {label} after {TRANSITION_GRACE:g} s'
        self._problem = f'{self.fqn} left active, it is {label} ({how}): it no longer ' \
            f'drives the plant'

    def _on_event(self, msg: TransitionEvent) -> None:
        self._left_active(msg.goal_state, f'lifecycle transition from '
                          f'{msg.start_state.label or msg.start_state.id}')

    def poll(self, timeout: float = 0.0) -> str | None:
        """Take what has arrived (waiting up to ``timeout`` s); why the node no longer drives
        the plant, or ``None`` while it is active."""
        self._executor.spin_once(timeout_sec=timeout)
        now = time.monotonic()
        if self._pending is not None and self._pending.done():
            result = self._pending.result()
            self._pending = None
            if result is not None:
                self._left_active(result.current_state, 'its ~/get_state')
        if self._transitional_since is not None and self._problem is None:
            self._asked = min(self._asked, now - STATE_POLL + 0.1)  # look again soon
        if self._pending is None and now - self._asked >= STATE_POLL \
                and self._get_state.service_is_ready():
            self._asked = now
            self._pending = self._get_state.call_async(GetState.Request())
        return self._problem

    def problem(self) -> str | None:
        """The first reason found so far (without spinning)."""
        return self._problem

    def close(self) -> None:
        self._executor.shutdown()
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._context)


def refuse_unavailable_transitions(node) -> None:
    """Answer ``~/change_state`` with ``success: false`` for a transition the current state does
    not have (rclpy 7 raises from the service callback instead, which ends the node's process
    with a traceback), and log why."""
    from rclpy._rclpy_pybind11 import RCLError

    service = node._service_change_state  # rclpy's own; its callback is looked up per request
    handle = service.callback

    def guarded(request, response):
        try:
            return handle(request, response)
        except RCLError:
            state = node._state_machine.current_state[1]
            node.get_logger().error(f'lifecycle transition {request.transition.id} '
                                    f'{request.transition.label!r} refused: not available in '
                                    f'state {state}')
            response.success = False
            return response

    service.callback = guarded


def bring_up_in_process(node) -> str | None:
    """The same for a lifecycle node built in this process (``--single-process``)."""
    from rclpy.lifecycle import TransitionCallbackReturn
    for name in ('configure', 'activate'):
        if getattr(node, f'trigger_{name}')() != TransitionCallbackReturn.SUCCESS:
            why = getattr(node, 'transition_error', '') or 'see its log'
            return f'{name} of {node.get_fully_qualified_name()} failed: {why}'
    return None
