# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ctl against a real lockstep sim graph (one for the module): status, disable and enable,
stop, reset, and the exit codes of a refusal, a time-out and no graph."""

from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('rclpy')

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.tools import ctl  # noqa: E402
from ccpr_ros.tools.graph_session import ros_environment  # noqa: E402
from tests.support.graph import lockstep_graph  # noqa: E402

START = np.array([1.8, 0.3, -0.3])
GOAL = np.array([1.2, 0.9, -0.9])
NAMESPACE = f'ctl{os.getpid()}'


@pytest.fixture(scope='module')
def sim(tmp_path_factory):
    with lockstep_graph(tmp_path_factory.mktemp('ctl'), NAMESPACE, START, bringup=True,
                        client_name='ctltest') as (graph, client):
        yield graph, client


def _ctl(capsys, *argv: str) -> tuple[int, str, str]:
    code = ctl.main(['--namespace', NAMESPACE, '--timeout', '10', *argv])
    out, err = capsys.readouterr()
    return code, out, err


def _status_until(capsys, text: str, tries: int = 20) -> str:
    out = ''
    for _ in range(tries):
        code, out, err = _ctl(capsys, 'status')
        assert code == 0, err
        if text in out:
            return out
    raise AssertionError(f'status never showed {text!r}:\n{out}')


def test_status_shows_safety_faults_drives_and_goal(sim, capsys):
    code, out, err = _ctl(capsys, 'status')
    assert code == 0, err
    assert f'graph /{NAMESPACE}: ' in out and 'sim_plant' in out and 'pd_controller' in out
    assert 'not running' not in out
    assert 'plant:   sim_plant' in out
    assert 'safety:  following (enabled): following commands' in out
    assert 'faults:  none latched' in out
    assert 'drives:  none (sim_plant simulates the winches)' in out
    assert 'goal:    ' in out


def test_disable_then_enable(sim, capsys):
    code, out, err = _ctl(capsys, 'disable')
    assert code == 0, err
    assert out.startswith('sim_plant/enable false: disabling'), out
    _status_until(capsys, 'safety:  disabled (disabled)')
    code, out, err = _ctl(capsys, 'disable')
    assert code == 0 and 'already disabled' in out
    code, out, err = _ctl(capsys, 'enable')
    assert code == 0 and out.startswith('sim_plant/enable true: enabled'), out + err
    _status_until(capsys, 'safety:  following (enabled)')


def test_stop_brakes_the_move_under_way(sim, capsys):
    graph, client = sim
    client.send_goal(GOAL, load_rig().world_frame)
    client.spin_until(lambda: client.status.accepted, 30.0, 'the goal accepted',
                      check=graph.failed)
    code, out, err = _ctl(capsys, 'stop')
    assert code == 0, err
    assert out.startswith('trajectory_generator/stop: stopping'), out
    client.spin_until(lambda: client.status.state in ('stopping', 'stopped'), 30.0,
                      'the goal stopped', check=graph.failed)
    out = _status_until(capsys, 'goal:    stop')
    assert 'goal:    stop' in out


def test_reset_and_the_commands_a_sim_plant_does_not_have(sim, capsys):
    code, out, err = _ctl(capsys, 'reset')
    assert code == 0 and out.strip() == 'sim_plant/reset_faults: no faults latched', out + err
    for command in ('home', 'configure', 'activate'):
        code, out, err = _ctl(capsys, command)
        assert code == ctl.EXIT_NO_GRAPH, out + err
        assert f'the plant in /{NAMESPACE} is sim_plant: no CAN driver' in err


def test_a_service_nobody_offers_times_out(capsys):
    """A node named sim_plant without the services: exit 3, naming the service."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    fake = f'ctlfake{os.getpid()}'
    node = rclpy.create_node('sim_plant', namespace=fake, context=context)
    try:
        code = ctl.main(['--namespace', fake, '--timeout', '1.5', 'enable'])
        err = capsys.readouterr().err
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert code == ctl.EXIT_TIMEOUT
    assert f'/{fake}/sim_plant/enable is not offered (waited 1.5 s)' in err


def test_a_refusal_prints_the_node_message_and_exits_1(capsys):
    refused = SimpleNamespace(success=False, message='cannot set home while enabled')
    assert ctl._answer('sim_can/set_home', refused) == ctl.EXIT_REFUSED
    assert capsys.readouterr().err.strip() == \
        'ccpr_ctl: sim_can/set_home refused: cannot set home while enabled'


def test_no_graph_and_presets_from_the_console_script():
    env = ros_environment()
    none = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.ctl', '--namespace',
                           f'nobody{os.getpid()}', '--timeout', '1', 'status'], env=env,
                          capture_output=True, text=True, timeout=60)
    assert none.returncode == 4, none.stderr
    assert f'no plant (sim_plant or sim_can or can_driver) in /nobody{os.getpid()}' \
        in none.stderr and 'no ccpr graph there' in none.stderr
    presets = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.ctl', 'presets'], env=env,
                             capture_output=True, text=True, timeout=60)
    assert presets.returncode == 0, presets.stderr
    assert any(line.split()[:4] == ['paper_end', '1.200', '0.900', '-0.900']
               for line in presets.stdout.splitlines()), presets.stdout
    bad = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.ctl', 'fly'], env=env,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "invalid choice: 'fly'" in bad.stderr
