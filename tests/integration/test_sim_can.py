# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's move through the ROS graph with can_driver talking CANopen to emulated drives.

``ccpr_bringup sim_can --lockstep`` runs trajectory_generator, inverse_kinematics and
pd_controller in processes of their own and can_driver with four emulated CiA 402 drives and the
plant in one process (python-can's virtual bus is in-process only), on a simulated clock: one
CAN cycle per controller answer, so a loaded host cannot starve the drives past their watchdog
and heartbeat timeouts (in real time on 2 cores it did in 3 of 5 runs). The move must arrive
like the sim_plant graph's does (tests/integration/test_graph.py): within
``trajectory.goal_tolerance``, with the paper's wind on.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)

import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.tools.graph_session import executable, GraphClient, ros_environment  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])


def test_paper_move_through_can_driver_and_emulated_drives(tmp_path):
    namespace = f'simcan{os.getpid()}'
    env = ros_environment()
    log = (tmp_path / 'graph.log').open('w')
    graph = subprocess.Popen(
        [executable('ccpr_bringup'), 'sim_can', '--lockstep', '--namespace', namespace,
         '--model', 'paper', '--set', 'disturbance.wind.enabled:=true',
         '--set', 'rope_check:=false',  # the paper's move in its wind: no rope check passes it
         '--log-level', 'warn'],
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True)
    client = None
    try:
        client = GraphClient(namespace, name='simcan_test')
        # sim_can homes at the paper's start and enables once pd_controller commands.
        client.spin_until(lambda: client.position is not None, 60.0, 'carrier_position')
        assert np.linalg.norm(client.position - START) < 3e-3
        result = subprocess.run(
            [executable('ccpr_goto'), *map(str, END), '--namespace', namespace,
             '--timeout', '60'], env=env, capture_output=True, text=True, timeout=90)
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
        assert 'arrived at' in result.stdout
        since = len(client.positions)
        client.spin_for(2.0)
        rig = load_rig()
        assert np.linalg.norm(client.position - END) <= rig.trajectory.goal_tolerance
        held = np.array([p for _, p in client.positions[since:]])
        # The wind is on: the carrier still sways in x at the goal, as in the paper's Fig. 6.
        sway = np.ptp(held, axis=0)
        print('sway after arrival [m]', sway)
        assert sway[0] > 2e-5, f'no wind sway in x: {sway}'
        log.flush()
        text = (tmp_path / 'graph.log').read_text()
        assert 'quick stop' not in text and 'watchdog' not in text, text[-3000:]
    except Exception:
        log.flush()
        print((tmp_path / 'graph.log').read_text()[-4000:], file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
        os.killpg(graph.pid, 15)
        try:
            graph.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(graph.pid, 9)
            graph.wait(timeout=10)
        log.close()
