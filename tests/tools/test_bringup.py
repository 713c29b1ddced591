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
    assert bringup.node_names('sim') == ['sim_plant', 'pd_controller', 'inverse_kinematics',
                                         'trajectory_generator', 'look_at']
    assert bringup.node_names('sim', joy=True)[-2:] == ['look_at', 'teleop_joy']
    joy = bringup.parse_args(['sim', '--lockstep', '--joy', '--namespace', 'x'])
    assert [n.name for n in bringup.graph_nodes(joy)][-1] == 'teleop_joy'
    # teleop_joy stamps cmd_vel on the graph's clock, as the planner reads it
    assert bringup.node_overrides(joy, 'teleop_joy') == {'use_sim_time': True}
    assert bringup.node_overrides(args, 'look_at') == {'plant.model': 'paper',
                                                       'use_sim_time': True}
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
    for argv, message in ((['hardware', '--real-time-factor', '2'], 'mode sim only'),
                          (['sim_can', '--real-time-factor', '2'], 'mode sim only')):
        with pytest.raises(SystemExit):
            bringup.parse_args(argv)
        assert message in capsys.readouterr().err
    # hardware in lockstep (emulated drives): the driver publishes the clock, the others read it
    args = bringup.parse_args(['hardware', '--lockstep', '--namespace', 'x'])
    assert bringup.node_overrides(args, 'can_driver') == {'lockstep': True}
    control = [n for n in bringup.graph_nodes(args) if n.name != 'can_driver']
    assert all(n.parameters['use_sim_time'] and n.remappings == (('/clock', '/x/clock'),)
               for n in control)


def test_presets_are_parameters_bringup_knows_and_checks(tmp_path, capsys):
    """The shipped presets are not 'unknown parameters'; a preset outside the workspace is
    refused before anything starts, naming it."""
    assert bringup.check_parameters(bringup.parse_args(['sim'])) is None
    assert 'unknown' not in capsys.readouterr().err
    path = tmp_path / 'presets.yaml'
    path.write_text('/**:\n  ros__parameters:\n    presets:\n      nowhere: [9.0, 0.5, -0.5]\n')
    problem = bringup.check_parameters(bringup.parse_args(['sim', '--params-file', str(path)]))
    assert 'presets.nowhere' in problem and 'x = 9.0000 m is outside the goal workspace' in problem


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


def test_an_operator_node_that_dies_is_named_and_the_graph_runs_on():
    """look_at and teleop_joy are not on the way to the motors: their exit is named, the motion
    chain runs on, and a stop signal still stops everything cleanly."""
    proc = subprocess.Popen([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim', '--joy',
                             '--namespace', f'operator{os.getpid()}', '--log-level', 'warn'],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        pids, lines = {}, []
        deadline = time.monotonic() + 30.0
        while len(pids) < 6 and time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if 'started ' in line and '(pid ' in line:
                name = line.split('started ')[1].split(' ')[0]
                pids[name] = int(line.split('pid ')[1].rstrip(')\n'))
        assert list(pids) == bringup.node_names('sim', joy=True), ''.join(lines)
        for name in ('teleop_joy', 'look_at'):
            os.kill(pids[name], signal.SIGKILL)
            deadline = time.monotonic() + 30.0
            while not any(f'{name} (pid {pids[name]}) exited' in x for x in lines):
                assert time.monotonic() < deadline, ''.join(lines)
                lines.append(proc.stderr.readline())
            assert 'the graph runs on' in lines[-1], lines[-1]
        time.sleep(1.0)  # bringup polls its children every 0.1 s
        assert proc.poll() is None, 'bringup stopped the graph for an operator node'
        for name in ('sim_plant', 'pd_controller', 'inverse_kinematics', 'trajectory_generator'):
            os.kill(pids[name], 0)  # still running (ProcessLookupError otherwise)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        _, rest = proc.communicate(timeout=60.0)
    assert proc.returncode == 0, ''.join(lines) + rest
    assert 'all nodes stopped' in rest and 'exit code' not in rest.splitlines()[-1]


def test_real_time_loop_nodes_ask_for_sched_fifo():
    """In real time, sim_plant and pd_controller put all their threads under SCHED_FIFO at
    realtime_priority (50, shipped); the reference chain keeps normal scheduling."""
    import resource

    from ccpr_ros.ros.params import shipped_node_defaults
    from ccpr_ros.ros.realtime import thread_policies
    priority = shipped_node_defaults('pd_controller')['realtime_priority']
    assert priority == shipped_node_defaults('sim_plant')['realtime_priority'] == 50
    permitted = os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority
    proc = subprocess.Popen([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim',
                             '--namespace', f'fifo{os.getpid()}', '--log-level', 'warn'],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        pids, lines = {}, []
        deadline = time.monotonic() + 30.0
        names = bringup.node_names('sim')
        while len(pids) < len(names) and time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if 'started ' in line and '(pid ' in line:
                name = line.split('started ')[1].split(' ')[0]
                pids[name] = int(line.split('pid ')[1].rstrip(')\n'))
        assert list(pids) == names, ''.join(lines)
        expected = {(os.SCHED_FIFO, priority)} if permitted else {(os.SCHED_OTHER, 0)}
        deadline = time.monotonic() + 60.0  # the nodes switch once built (kernels loaded)
        while time.monotonic() < deadline and not all(
                thread_policies(pids[n]) == expected for n in ('sim_plant', 'pd_controller')):
            time.sleep(0.2)
        for name in ('sim_plant', 'pd_controller'):
            assert thread_policies(pids[name]) == expected, name
        for name in ('trajectory_generator', 'inverse_kinematics', 'look_at'):
            assert thread_policies(pids[name]) == {(os.SCHED_OTHER, 0)}, name
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        _, rest = proc.communicate(timeout=30.0)
    if not permitted:
        assert 'refused by the OS' in ''.join(lines) + rest


# -- --set takes every value type --------------------------------------------------------------

def _overrides_text(args) -> str:
    from ccpr_ros.ros import graph
    return graph.parameter_file_text(graph.overrides_document(bringup.graph_nodes(args)))


def test_set_a_list_writes_a_file_rcl_reads_and_the_node_gets_the_list(tmp_path, capsys):
    """--set of a list shared by every node's section: no YAML aliases (rcl refuses them), the
    list reaches the node's declared parameter; whole numbers of a float list become floats."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from ccpr_ros.ros import params

    args = bringup.parse_args(['sim', '--set', 'initial_position:=[1.2,0.9,-0.9]',
                               '--set', 'carrier.mass:=2', '--set', 'world_frame:=world',
                               '--set', 'disturbance.wind.enabled:=false'])
    text = _overrides_text(args)
    assert '&id' not in text and '*id' not in text, text  # no anchors, no aliases
    path = tmp_path / 'overrides.yaml'
    path.write_text(text)
    assert bringup.node_overrides(args, 'sim_plant')['carrier.mass'] == 2.0
    context = Context()
    # rcl parses the file here (a file with aliases: "Couldn't parse params file")
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    try:
        node = Node('sim_plant', namespace='ccpr', context=context)
        settings = params.declare_node_settings(node, 'sim_plant')
        assert settings['initial_position'] == [1.2, 0.9, -0.9]
        rig = params.declare_rig(node)
        assert rig.carrier_mass == 2.0
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    ints = bringup.parse_args(['sim', '--set', 'initial_position:=[1,1,-1]'])
    assert bringup.node_overrides(ints, 'sim_plant')['initial_position'] == [1.0, 1.0, -1.0]
    assert bringup.check_parameters(ints) is None
    assert bringup.check_parameters(args) is None
    assert 'unknown' not in capsys.readouterr().err


def test_set_warns_only_about_keys_no_node_of_the_graph_declares(capsys):
    args = bringup.parse_args(['sim', '--set', 'initial_position:=[1.2,0.9,-0.9]',
                               '--set', 'no_such.key:=1', '--set', 'path_step:=0.05'])
    assert bringup.check_parameters(args) is None
    err = capsys.readouterr().err
    assert "unknown parameters ['no_such.key'] (ignored): no node of the sim graph" in err, err
    hardware = bringup.parse_args(['hardware', '--set', 'initial_position:=[1.2,0.9,-0.9]',
                                   '--set', 'lockstep:=false'])
    assert bringup.check_parameters(hardware) is None
    assert "unknown parameters ['initial_position']" in capsys.readouterr().err


def test_set_with_a_value_yaml_cannot_read_is_refused(capsys):
    with pytest.raises(SystemExit) as stop:
        bringup.parse_args(['sim', '--set', 'initial_position:=[1.2,0.9'])
    assert stop.value.code == 2
    assert "--set initial_position: cannot parse '[1.2,0.9' as a YAML value" \
        in capsys.readouterr().err


@pytest.mark.parametrize('namespace', ['a b', 'ünï', '1ccpr', 'a//b', 'a__b'])
def test_a_namespace_rcl_cannot_parse_is_refused_before_any_node_starts(namespace):
    start = time.monotonic()
    done = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim',
                           '--namespace', namespace], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2, done.stderr
    assert 'started' not in done.stderr and 'Traceback' not in done.stderr, done.stderr
    refusal = [line for line in done.stderr.splitlines() if 'error:' in line]
    assert len(refusal) == 1, done.stderr
    assert f'--namespace: namespace {namespace!r} is not a ROS namespace' in refusal[0]
    assert "ASCII letters, digits and '_'" in refusal[0]
    assert time.monotonic() - start < 30.0
    for valid in ('ccpr', '/rig_a/ccpr/', '/'):
        assert bringup.parse_args(['sim', '--namespace', valid]).namespace == valid
