# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""/diagnostics as ROS tools expect it: status names carry the namespace, hardware_id names the
device (drive, plant model, else the node), and config/diagnostic_aggregator.yaml sorts every
status the nodes publish into exactly one analyzer of its part of the rig."""

from __future__ import annotations

import os
from pathlib import Path
import re
import time

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)
rclpy = pytest.importorskip('rclpy')

import can  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
import yaml  # noqa: E402

from ccpr_ros.core.drives.emulator import EmulatedRig  # noqa: E402
from ccpr_ros.core.drives.profile import load_profile  # noqa: E402
from ccpr_ros.core.drives.settings import load_can_settings  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.can_driver import CanDriverNode  # noqa: E402
from ccpr_ros.nodes.inverse_kinematics import InverseKinematicsNode  # noqa: E402
from ccpr_ros.nodes.pd_controller import PdControllerNode  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402
from ccpr_ros.nodes.trajectory_generator import TrajectoryGeneratorNode  # noqa: E402
from tests import REPO_ROOT  # noqa: E402

AGGREGATOR = REPO_ROOT / 'config' / 'diagnostic_aggregator.yaml'
KNOWN_TYPES = {'diagnostic_aggregator/GenericAnalyzer', 'diagnostic_aggregator/AnalyzerGroup'}


@pytest.fixture(scope='module')
def statuses(tmp_path_factory):
    """The statuses of a sim graph in /rig_a, a paper-model sim_plant in /rig_b and can_driver
    in /hw against four emulated drives, by node: ``{(namespace, node): [DiagnosticStatus]}``."""
    channel = f'ccpr_ros_diag_{os.getpid()}'
    can_overrides = {'can.interface': 'virtual', 'can.channel': channel,
                     'can.homing.file': str(tmp_path_factory.mktemp('home') / 'home.yaml')}
    emulator = EmulatedRig(load_rig(), load_can_settings(overrides=can_overrides),
                           load_profile(), can.Bus(interface='virtual', channel=channel))
    emulator.start()
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = [cls(namespace='rig_a', context=context) for cls in (
        TrajectoryGeneratorNode, InverseKinematicsNode, PdControllerNode, SimPlantNode)]
    nodes.append(SimPlantNode(namespace='rig_b', context=context, parameter_overrides=[
        Parameter('plant.model', value='paper')]))
    nodes.append(CanDriverNode(namespace='hw', context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in can_overrides.items()]))
    emulator.stop()
    nodes[-1]._master.after_sync = emulator.service
    for node in nodes:
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        yield {(node.get_namespace(), node.get_name()): list(node._diagnostics.publish().status)
               for node in nodes}
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        emulator.close()


def test_names_carry_the_namespace(statuses):
    for (namespace, node), found in statuses.items():
        assert found, node
        for status in found:
            assert status.name.startswith(f'{namespace[1:]}/{node}: '), status.name
    # The same node in two namespaces: no name in common (2 statuses each: watchdog, ropes).
    names_a = {s.name for s in statuses[('/rig_a', 'sim_plant')]}
    names_b = {s.name for s in statuses[('/rig_b', 'sim_plant')]}
    assert len(names_a) == len(names_b) == 4 and not names_a & names_b
    assert 'rig_a/sim_plant: safety' in names_a


def test_hardware_id_names_the_device(statuses):
    # The plant model for sim_plant,
    assert {s.hardware_id for s in statuses[('/rig_a', 'sim_plant')]} == {'elastic plant model'}
    assert {s.hardware_id for s in statuses[('/rig_b', 'sim_plant')]} == {'paper plant model'}
    # the node's fully qualified name for software-only statuses,
    for node in ('trajectory_generator', 'inverse_kinematics', 'pd_controller'):
        assert {s.hardware_id for s in statuses[('/rig_a', node)]} == {f'/rig_a/{node}'}, node
    # one CANopen node id per drive, and the driver for the bus and safety statuses.
    driver = {s.name.split(': ', 1)[1]: s.hardware_id for s in statuses[('/hw', 'can_driver')]}
    channel = f'ccpr_ros_diag_{os.getpid()}'
    for node_id, joint in enumerate(load_rig().joints, start=1):
        assert driver[f'drive {node_id} ({joint})'] == f'CANopen node {node_id} on {channel}'
    assert driver['CAN bus'] == driver['safety'] == '/hw/can_driver'
    assert len(set(driver.values())) == 5  # 4 drives + the driver


def _leaves(analyzers: dict, path: str):
    """The GenericAnalyzers of an analyzers map, with their aggregated path."""
    for key, spec in analyzers.items():
        assert isinstance(spec, dict) and spec.get('type') in KNOWN_TYPES, (key, spec)
        assert isinstance(spec.get('path'), str) and spec['path'], key
        here = f'{path}/{spec["path"]}'
        if spec['type'].endswith('AnalyzerGroup'):
            yield from _leaves(spec['analyzers'], here)
        else:
            yield here, spec


def _matches(spec: dict, name: str) -> bool:
    """diagnostic_aggregator's GenericAnalyzer::match (regex is a full match)."""
    return (any(re.fullmatch(r, name) for r in spec.get('regex', []))
            or name in spec.get('expected', []) or name in spec.get('name', [])
            or any(name.startswith(p) for p in spec.get('startswith', []))
            or any(p in name for p in spec.get('contains', [])))


def test_aggregator_sorts_every_status_into_one_analyzer(statuses):
    doc = yaml.safe_load(AGGREGATOR.read_text())['analyzers']['ros__parameters']
    root = doc.pop('path')
    leaves = dict(_leaves(doc, f'/{root}'))
    assert set(leaves) == {'/CCPR/Planning', '/CCPR/Control', '/CCPR/Rig/Simulated plant',
                           '/CCPR/Rig/CAN bus', '/CCPR/Rig/Drives'}
    for spec in leaves.values():  # GenericAnalyzer refuses to start without a matcher
        assert any(spec.get(k) for k in ('regex', 'expected', 'name', 'startswith', 'contains'))
    where = {'trajectory_generator': '/CCPR/Planning', 'inverse_kinematics': '/CCPR/Planning',
             'pd_controller': '/CCPR/Control', 'sim_plant': '/CCPR/Rig/Simulated plant'}
    count = 0
    for (_, node), found in statuses.items():
        for status in found:
            matched = [path for path, spec in leaves.items() if _matches(spec, status.name)]
            task = status.name.split(': ', 1)[1]
            expected = where.get(node) or ('/CCPR/Rig/Drives' if task.startswith('drive ')
                                           else '/CCPR/Rig/CAN bus')
            assert matched == [expected], (status.name, matched)
            count += 1
    # planner (reference, goals, sources), IK (setpoints, sources), PD (loop, sources, 4
    # winches), 2 plants (simulation, safety, command source, ropes), driver (CAN bus, safety,
    # command source, homing, 4 drives)
    assert count == 3 + 2 + 6 + 4 + 4 + 8
