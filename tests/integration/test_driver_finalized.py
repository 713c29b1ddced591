# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A finalized lifecycle driver ends the bringup with a clear message (issue 22).

``ccpr_drive_emulator --lockstep`` (four emulated CiA 402 drives and the plant) and
``ccpr_bringup hardware --lockstep`` (can_driver, the lifecycle node bringup configures and
activates) talk CANopen over python-can's ``udp_multicast`` on loopback, as in test_udp.py. The
carrier is homed, enabled and sent to a goal; while it moves, can_driver's lifecycle
``shutdown`` transition is called, as any ROS client could: the driver ends ``finalized`` and
holds no drive any more. bringup must notice, name the driver and its state, stop the graph and
exit non-zero within a bound.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('msgpack', reason="python-can's udp_multicast interface needs msgpack")

from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
import yaml  # noqa: E402

from ccpr_ros.core.rig.config import default_config_path  # noqa: E402
from ccpr_ros.tools.graph_session import executable, GraphClient, ros_environment  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])  # where the emulated drives put the carrier
GOAL = np.array([1.2, 0.9, -0.9])
EXIT_BOUND = 30.0  # [s] wall from the shutdown's answer to bringup's exit (5 s grace per node)


def _call(client, srv_type, name, request, tries=5, timeout=10.0):
    service = client.node.create_client(srv_type, name)
    client.spin_until(service.service_is_ready, 60.0, name)
    for _ in range(tries):
        future = service.call_async(request)
        try:
            client.spin_until(future.done, timeout, f'answer of {name}')
            return future.result()
        except TimeoutError:
            service.remove_pending_request(future)
    raise TimeoutError(f'no answer of {name} in {tries} tries of {timeout:g} s')


def _stop(process) -> None:
    if process.poll() is None:
        os.killpg(process.pid, 15)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, 9)
            process.wait(timeout=10)


def test_a_finalized_driver_stops_the_bringup_naming_it(tmp_path):
    namespace = f'finalized{os.getpid()}'
    channel = f'239.74.163.3:{30000 + (os.getpid() + 7) % 30000}'
    can_bus = tmp_path / 'can_bus.yaml'
    can_bus.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'can': {
        'interface': 'udp_multicast', 'channel': channel,
        'homing': {'file': str(tmp_path / 'home.yaml')}}}}}))
    env = ros_environment()
    log_path = tmp_path / 'graph.log'
    drives_log = (tmp_path / 'drives.log').open('w')
    drives = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.tools.drive_emulator', '--interface', 'udp_multicast',
         '--channel', channel, '--model', 'paper', '--lockstep', '--seconds', '600'],
        env=env, stdout=drives_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True)
    with log_path.open('w') as log:
        bringup = subprocess.Popen(
            [executable('ccpr_bringup'), 'hardware', '--lockstep', '--namespace', namespace,
             '--model', 'paper', '--params-file', str(default_config_path()),
             '--params-file', str(can_bus), '--log-level', 'warn'],
            env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
    client = None
    try:
        client = GraphClient(namespace, use_sim_time=True, name='finalized_test')
        driver = f'/{namespace}/can_driver'
        deadline = time.monotonic() + 120.0
        homed = None
        while time.monotonic() < deadline and bringup.poll() is None:
            homed = _call(client, Trigger, f'{driver}/set_home', Trigger.Request())
            if homed.success:
                break
            client.spin_for(0.5)
        assert homed is not None and homed.success, homed and homed.message
        client.spin_until(lambda: client.position is not None, 60.0, 'carrier_position')
        assert np.linalg.norm(client.position - START) < 3e-3
        assert _call(client, SetBool, f'{driver}/enable', SetBool.Request(data=True)).success
        since = client.now_ns()
        client.spin_until(lambda: client.now_ns() > since + 10**9, 120.0,
                          '1 s of simulated time after ~/enable')
        client.spin_until(client.commands_heard, 60.0, 'the trajectory generator on '
                          'carrier_goal')
        client.send_goal(GOAL, 'world')
        client.spin_until(lambda: np.linalg.norm(client.position - START) > 0.02, 120.0,
                          'the carrier moving')
        assert bringup.poll() is None, log_path.read_text()[-3000:]
        request = ChangeState.Request()
        request.transition.id = Transition.TRANSITION_ACTIVE_SHUTDOWN
        answer = _call(client, ChangeState, f'{driver}/change_state', request, tries=1,
                       timeout=30.0)
        assert answer.success
        shut = time.monotonic()
        while bringup.poll() is None and time.monotonic() - shut < EXIT_BOUND:
            client.spin_for(0.2)
        took = time.monotonic() - shut
        text = log_path.read_text()
        assert bringup.poll() is not None, f'bringup still runs {took:.0f} s after ' \
            f'the shutdown:\n{text[-3000:]}'
        print(f'bringup exited {took:.1f} s after the shutdown transition')
        assert bringup.returncode == 1, text[-3000:]
        assert f'ccpr_bringup: {driver} left active, it is finalized (' in text, text[-3000:]
        assert 'it no longer drives the plant; stopping the graph' in text
        assert 'ccpr_bringup: all nodes stopped (exit code 1)' in text
        assert 'Traceback' not in text, text[-3000:]
    except Exception:
        print(log_path.read_text()[-6000:], file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
        _stop(bringup)
        _stop(drives)
        drives_log.close()
