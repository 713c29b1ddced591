# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``launch/ccpr.launch.py`` run by the real ``launch`` / ``launch_ros`` (their Jazzy sources in
``../shared/data/ros_launch``), as ``ros2 launch ccpr_ros ccpr.launch.py`` runs it.

The package is found the way ``ros2 run`` finds it: an ament prefix (``AMENT_PREFIX_PATH``)
with the package in its resource index, ``share/ccpr_ros/config`` and an executable per console
script in ``lib/ccpr_ros``, which runs the entry point with this venv's interpreter. The graph
runs in lockstep, so it does not depend on the load of the machine. Checked: every node of the
mode is on the graph (DDS discovery), a goal on ``carrier_goal`` is accepted and the carrier
moves toward it, and Ctrl-C (SIGINT to the launch process) stops every node cleanly, with no
process left.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests import REPO_ROOT
from tests.support.console_scripts import console_scripts

pytest.importorskip('rclpy')

ROS_LAUNCH = REPO_ROOT.parent / 'shared' / 'data' / 'ros_launch'
LAUNCH_PATHS = [ROS_LAUNCH / 'src' / 'launch', ROS_LAUNCH / 'src' / 'launch_ros',
                ROS_LAUNCH / 'stub']
LAUNCH_FILE = REPO_ROOT / 'launch' / 'ccpr.launch.py'
PACKAGE = 'ccpr_ros'
GOAL = np.array([1.2, 0.9, -0.9])
#: what ``ros2 launch`` does with a launch file and its ``name:=value`` arguments
RUNNER = '''
import sys
from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource

arguments = [tuple(item.split(':=', 1)) for item in sys.argv[2:]]
service = LaunchService(argv=sys.argv[2:])
service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
    PythonLaunchDescriptionSource(sys.argv[1]), launch_arguments=arguments)]))
sys.exit(service.run())
'''


def _require_launch() -> None:
    if not ROS_LAUNCH.is_dir():
        pytest.skip(f'the launch sources are not there: {ROS_LAUNCH} is missing')
    pytest.importorskip('osrf_pycommon', reason='launch needs osrf-pycommon (pip install '
                        'osrf-pycommon)')
    pytest.importorskip('lark', reason='launch needs lark (pip install lark)')


@pytest.fixture(scope='module')
def ament_prefix(tmp_path_factory) -> Path:
    """An ament prefix holding this package as colcon installs it, run from this venv."""
    from ccpr_ros.ros import graph
    prefix = tmp_path_factory.mktemp('ament_prefix')
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / PACKAGE).write_text('')
    share = prefix / 'share' / PACKAGE
    share.mkdir()
    (share / 'config').symlink_to(REPO_ROOT / 'config', target_is_directory=True)
    (share / 'launch').symlink_to(REPO_ROOT / 'launch', target_is_directory=True)
    lib = prefix / 'lib' / PACKAGE
    lib.mkdir(parents=True)
    scripts = console_scripts()
    nodes = {*graph.PLANTS.values(), *graph.CONTROL_NODES, *graph.OPERATOR_NODES,
             graph.JOY_NODE}
    assert nodes <= set(scripts), nodes - set(scripts)
    for name, target in scripts.items():
        module, function = target.split(':')
        path = lib / name
        path.write_text(f'#!{sys.executable}\nimport sys\nfrom {module} import {function}\n'
                        f'sys.exit({function}())\n')
        path.chmod(0o755)
    return prefix


def _environment(prefix: Path) -> dict[str, str]:
    from ccpr_ros.tools.graph_session import ros_environment
    env = ros_environment()
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix), *filter(None, [env.get('AMENT_PREFIX_PATH', '')])])
    env['PYTHONPATH'] = os.pathsep.join([*map(str, LAUNCH_PATHS), str(REPO_ROOT),
                                         *filter(None, [env.get('PYTHONPATH', '')])])
    return env


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from /proc)."""
    parents: dict[int, list[int]] = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


@pytest.mark.parametrize('mode', ['sim', 'sim_can'])
def test_real_launch_starts_the_graph_takes_a_goal_and_stops_on_ctrl_c(mode, ament_prefix,
                                                                       tmp_path):
    _require_launch()
    from ccpr_ros.core.rig.config import load_rig
    from ccpr_ros.ros import graph
    from ccpr_ros.tools.graph_session import GraphClient

    namespace = f'launch{mode.replace("_", "")}{os.getpid()}'
    expected = {node.name for node in graph.graph_nodes(mode, namespace, lockstep=True)}
    env = _environment(ament_prefix)
    arguments = [f'mode:={mode}', 'lockstep:=true', f'namespace:={namespace}',
                 'log_level:=warn']
    log = (tmp_path / 'launch.log').open('w+')
    launch = subprocess.Popen(
        [sys.executable, '-c', RUNNER, str(LAUNCH_FILE), *arguments],
        env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def output() -> str:
        log.flush()
        return Path(log.name).read_text(errors='replace')

    def failed() -> str | None:
        if launch.poll() is not None:
            return f'the launch exited with code {launch.returncode}:\n{output()[-4000:]}'
        return None

    client = None
    pids: set[int] = set()
    try:
        client = GraphClient(namespace, use_sim_time=True, name='launchtest')
        client.watch_commands()
        client.watch_controller()
        client.spin_until(lambda: expected <= {
            name for name, ns in client.node.get_node_names_and_namespaces()
            if ns == f'/{namespace}'}, 120.0, f'the nodes {sorted(expected)}', check=failed)
        client.spin_until(client.loop_closed, 120.0, 'closed loop', check=failed)
        client.spin_until(client.commands_heard, 30.0, 'the trajectory generator on '
                          'carrier_goal', check=failed)
        client.spin_until(client.controller_tracking, 30.0, 'pd_controller tracking',
                          check=failed)
        pids = _children(launch.pid)
        start = client.position.copy()
        client.send_goal(GOAL, load_rig().world_frame)
        client.spin_until(lambda: client.status.accepted, 30.0, 'the goal accepted',
                          check=failed)
        client.spin_until(lambda: np.linalg.norm(client.position - GOAL)
                          < np.linalg.norm(start - GOAL) - 0.05, 60.0,
                          'the carrier 5 cm closer to the goal', check=failed)
        assert 'refusing to start' not in output()
    finally:
        if client is not None:
            client.close()
        if launch.poll() is None:
            # Ctrl-C: the terminal signals the whole foreground process group, and launch,
            # interrupted by SIGINT, relies on that (it sends the nodes SIGTERM only later)
            os.killpg(launch.pid, signal.SIGINT)
        try:
            code = launch.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            code = launch.wait()
        time.sleep(0.2)
        left = sorted(pid for pid in pids if _alive(pid))
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        log.close()
    text = Path(log.name).read_text(errors='replace')
    assert code == 0, text[-4000:]
    assert not left, f'processes left after Ctrl-C: {left}\n{text[-4000:]}'
    assert len(pids) >= len(expected), (pids, expected)
    # one Shutdown, not one more per exiting node (with a LifecycleNode, launch_ros's ROS
    # adapter raised on the second)
    assert 'Caught exception in launch' not in text, text[-4000:]
    for name in expected:  # each node shut down on its own (exit code 0), none was killed
        assert f'[{name}-' in text, text[-4000:]
    assert text.count('process has finished cleanly') == len(expected), text[-4000:]
    assert 'Traceback' not in text and 'process has died' not in text, text[-4000:]
