# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_bringup: arguments, parameter check before start, and naming the node that died."""

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')

from ccpr_ros.tools import bringup  # noqa: E402


def test_lockstep_overrides_go_to_the_right_nodes(tmp_path):
    args = bringup.parse_args(['sim', '--lockstep', '--model', 'paper', '--namespace', 'x'])
    assert bringup.node_names('sim') == ['sim_plant', 'trajectory_generator',
                                         'inverse_kinematics', 'pd_controller']
    assert bringup.node_overrides(args, 'sim_plant') == {'plant.model': 'paper',
                                                         'lockstep': True}
    assert bringup.node_overrides(args, 'pd_controller') == {'plant.model': 'paper',
                                                             'use_sim_time': True}
    assert bringup.node_names('hardware')[0] == 'can_driver'
    assert bringup.node_names('sim_can')[0] == 'sim_can'
    assert bringup.check_parameters(args) is None
    bad = bringup.parse_args(['sim', '--set', 'carrier.mass=-2.0'])
    assert 'carrier.mass must be > 0' in bringup.check_parameters(bad)


def test_sim_can_lockstep_and_ros_style_set(capsys):
    args = bringup.parse_args(['sim_can', '--lockstep', '--set', 'disturbance.wind.enabled:=true',
                               '--set', 'control.kp=900'])
    assert bringup.node_overrides(args, 'sim_can') == {
        'disturbance.wind.enabled': True, 'control.kp': 900, 'lockstep': True}
    assert bringup.node_overrides(args, 'trajectory_generator')['use_sim_time'] is True
    assert bringup.check_parameters(args) is None
    for argv, message in ((['hardware', '--lockstep'], 'modes sim and sim_can only'),
                          (['sim_can', '--real-time-factor', '2'], 'mode sim only')):
        with pytest.raises(SystemExit):
            bringup.parse_args(argv)
        assert message in capsys.readouterr().err


def test_bad_parameter_file_is_refused_before_start(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('/**:\n  ros__parameters:\n    carrier:\n      mass: -1.0\n'
                    '/**/sim_plant:\n  ros__parameters:\n    command_timeout: 0.1\n')
    result = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim',
                             '--params-file', str(path)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode != 0
    assert 'carrier.mass must be > 0' in result.stderr


def test_a_dying_node_is_named_and_stops_the_graph():
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim',
                             '--namespace', f'bringup{os.getpid()}', '--log-level', 'warn'],
                            stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        lines = []
        pid = None
        deadline = time.monotonic() + 30.0
        while pid is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if 'started inverse_kinematics' in line:
                pid = int(line.split('pid ')[1].rstrip(')\n'))
        assert pid is not None, ''.join(lines)
        os.kill(pid, signal.SIGKILL)
        _, rest = proc.communicate(timeout=30.0)
        out = ''.join(lines) + rest
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode != 0
    assert f'inverse_kinematics (pid {pid}) exited' in out
    assert 'all nodes stopped' in out
