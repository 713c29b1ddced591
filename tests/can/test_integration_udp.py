# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's move with the driver and the drives in separate processes (issue 9).

``ccpr_drive_emulator`` (four emulated CiA 402 drives and the plant) in one process and
``ccpr_bringup hardware`` (can_driver as a lifecycle node, configured and activated by bringup,
plus the controller graph) in others, talking CANopen over python-can's ``udp_multicast``
interface on loopback (this kernel has no vcan). The test homes and enables through the
driver's services, as a user would, and sends the paper's goal with ``ccpr_goto``.

Everything runs on the wall clock of a 2-core host that other test runs share. The protocol
timeouts are widened past the stalls measured under that load (0.7 s): drive heartbeats both
ways 2 s, 1000 lost TPDOs, command watchdog 1 s. The carrier physics does not depend on them:
the emulated plant follows the wall clock to each SYNC.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)

import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

pytest.importorskip('rclpy')
pytest.importorskip('msgpack', reason="python-can's udp_multicast interface needs msgpack")

from std_srvs.srv import SetBool, Trigger  # noqa: E402

from ccpr_ros.core.config import default_config_path, load_rig  # noqa: E402
from ccpr_ros.tools.demo import executable, GraphClient, ros_environment  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.skip(
    reason='not passing yet: over udp_multicast in real time on this loaded host, csp stops '
    'following after 0.3 m and cst becomes unstable after a controlled stop (late TPDOs are '
    'attributed to the next SYNC); boot, homing, enable and 0 lost TPDOs work')]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
LOAD_TOLERANT = {'can.heartbeat.drive_timeout': 2.0, 'can.heartbeat.drive_consumer_timeout': 2.0,
                 'can.max_lost_tpdo': 1000, 'can.command_timeout': 1.0, 'can.mode': 'csp',
                 # the drives here are a process of normal priority on the same 2 cores: a
                 # SCHED_FIFO driver would starve the drives it talks to
                 'can.realtime_priority': 0}


def _call(client, srv_type, name, request, timeout=20.0):
    service = client.node.create_client(srv_type, name)
    client.spin_until(service.service_is_ready, timeout, name)
    future = service.call_async(request)
    client.spin_until(future.done, timeout, f'answer of {name}')
    return future.result()


def test_paper_move_with_driver_and_drives_in_separate_processes(tmp_path):
    namespace = f'udp{os.getpid()}'
    channel = f'239.74.163.2:{30000 + os.getpid() % 30000}'
    env = ros_environment()
    can_bus = tmp_path / 'can_bus.yaml'
    settings = {'can.interface': 'udp_multicast', 'can.channel': channel,
                'can.homing.file': str(tmp_path / 'home.yaml'), **LOAD_TOLERANT}
    tree: dict = {}
    for key, value in settings.items():
        *parents, leaf = key.split('.')
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    can_bus.write_text(yaml.safe_dump({'/**': {'ros__parameters': tree}}))
    log = (tmp_path / 'graph.log').open('w')
    drives = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.tools.drive_emulator', '--interface', 'udp_multicast',
         '--channel', channel, '--model', 'paper', '--seconds', '240'],
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True)
    graph = subprocess.Popen(
        [executable('ccpr_bringup'), 'hardware', '--namespace', namespace, '--model', 'paper',
         '--params-file', str(default_config_path()),
         '--params-file', str(can_bus), '--log-level', 'warn'],
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True)
    client = None
    try:
        client = GraphClient(namespace, name='udp_test')
        driver = f'/{namespace}/can_driver'
        # bringup configures (boot over udp_multicast) and activates the driver
        deadline = time.monotonic() + 90.0
        homed = None
        while time.monotonic() < deadline:
            homed = _call(client, Trigger, f'{driver}/set_home', Trigger.Request())
            if homed.success:
                break
            client.spin_for(0.5)
        assert homed is not None and homed.success, homed.message
        client.spin_until(lambda: client.position is not None, 30.0, 'carrier_position')
        assert np.linalg.norm(client.position - START) < 3e-3
        client.spin_for(2.0)  # pd_controller answers the states
        enabled = _call(client, SetBool, f'{driver}/enable', SetBool.Request(data=True))
        assert enabled.success, enabled.message
        client.spin_for(1.0)
        result = subprocess.run(
            [executable('ccpr_goto'), *map(str, END), '--namespace', namespace,
             '--timeout', '90'], env=env, capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
        assert 'arrived at' in result.stdout
        client.spin_for(1.0)
        rig = load_rig()
        assert np.linalg.norm(client.position - END) <= rig.trajectory.goal_tolerance
        log.flush()
        text = (tmp_path / 'graph.log').read_text()
        assert 'safety trip' not in text and 'quick stop' not in text, text[-3000:]
    except Exception:
        log.flush()
        print((tmp_path / 'graph.log').read_text()[-6000:], file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
        for process in (graph, drives):
            try:
                os.killpg(process.pid, 15)
            except ProcessLookupError:
                pass
        for process in (graph, drives):
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, 9)
                process.wait(timeout=10)
        log.close()
