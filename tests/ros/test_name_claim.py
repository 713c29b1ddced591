# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ros.name_claim under the remaps ``ros2 run`` and ``launch_ros`` pass (``-r __node:=``,
``-r __ns:=``): the node does not find itself, a real twin is still refused, and a foreign node
of the remapped name is still found by DDS discovery."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')

from rclpy.node import Node  # noqa: E402

from ccpr_ros.ros.name_claim import HIDDEN_PREFIX  # noqa: E402
from ccpr_ros.tools.graph_session import ros_environment  # noqa: E402


def _node(namespace: str, name: str = 'look_at', env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.nodes.look_at', '--ros-args', '-r', f'__node:={name}',
         '-r', f'__ns:=/{namespace}'], env=env or ros_environment(), stderr=subprocess.PIPE,
        text=True)


def test_a_node_remapped_by_node_and_ns_starts_and_its_twin_is_refused(ros):
    namespace = f'claim{os.getpid()}'
    first = _node(namespace, 'aim')
    try:
        assert ros.spin_until(lambda: ('aim', f'/{namespace}')
                              in ros.probe.get_node_names_and_namespaces(), 30.0), \
            first.stderr.read() if first.poll() is not None else 'not on the graph'
        # the start-up helpers are gone once the node is up
        assert ros.spin_until(lambda: not any(
            name.startswith(HIDDEN_PREFIX)
            for name, _ in ros.probe.get_node_names_and_namespaces()), 10.0)
        twin = subprocess.run(
            [sys.executable, '-m', 'ccpr_ros.nodes.look_at', '--ros-args', '-r', '__node:=aim',
             '-r', f'__ns:=/{namespace}'], env=ros_environment(), capture_output=True,
            text=True, timeout=60)
        assert twin.returncode == 2, twin.stderr[-2000:]
        assert (f'a node named /{namespace}/aim is already running in ROS_DOMAIN_ID '
                f'{os.environ["ROS_DOMAIN_ID"]} (pid {first.pid} on this host)') in twin.stderr
        assert first.poll() is None
    finally:
        first.send_signal(signal.SIGINT)
        code = first.wait(timeout=30)
        text = first.stderr.read()
    assert code == 0, text[-2000:]
    assert 'refusing to start' not in text


def test_a_foreign_node_of_the_remapped_name_is_found_by_discovery(ros):
    namespace = f'claimforeign{os.getpid()}'
    ros.add(Node('aim', namespace=namespace, context=ros.context))  # not a ccpr node
    env = {**ros_environment(), 'CCPR_DISCOVERY_WAIT': '8'}
    started = time.monotonic()
    proc = _node(namespace, 'aim', env)
    try:
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = proc.stderr.read()
    print(f'refused after {time.monotonic() - started:.2f} s')
    assert code == 2, text[-2000:]
    assert f'a node named /{namespace}/aim is already running' in text
    assert '(found by DDS discovery)' in text
