# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Drive a managed (lifecycle) node through its transitions: what ``ccpr_bringup hardware`` does
with ``can_driver`` (``ccpr.launch.py mode:=hardware`` does the same with launch_ros events).

:func:`bring_up` calls the node's ``~/change_state`` service (lifecycle_msgs/srv/ChangeState)
from a short-lived client node of its own: configure, then activate. A transition the node
refuses comes back with the reason the node published on ``/diagnostics`` (can_driver reports
a failed boot there at once), so the caller can say why.
"""

from __future__ import annotations

import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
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
    fqn = f"/{namespace.strip('/')}/{node}".replace('//', '/')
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
