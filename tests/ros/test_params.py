# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Parameters as a ROS user meets them: one-sided ranges open to infinity in the descriptor, and
how rcl ranks ``--params-file`` sections against ``-p`` (measured with real nodes and rcl's own
argument parsing, as doc/operation.md, "Parameters on the command line" says)."""

from __future__ import annotations

import math
import os

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)
rclpy = pytest.importorskip('rclpy')

from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
import yaml  # noqa: E402

from ccpr_ros.core.rig.config import default_config_path, load_rig, PARAMETERS  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402
from ccpr_ros.nodes.trajectory_generator import TrajectoryGeneratorNode  # noqa: E402
from ccpr_ros.ros.params import descriptor  # noqa: E402

SHIPPED = str(default_config_path())


def test_one_sided_ranges_are_open_to_infinity():
    one_sided = [s for s in PARAMETERS if s.kind == 'float' and s.high is None
                 and (s.low is not None or s.positive)]
    assert len(one_sided) >= 20  # every bounded float of the rig is bounded on one side only
    for spec in one_sided:
        (bounds,) = descriptor(spec).floating_point_range
        assert bounds.to_value == math.inf, spec.key
        assert bounds.from_value == (spec.low if spec.low is not None else 0.0), spec.key
        assert bounds.step == 0.0


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_a_live_one_sided_parameter_as_ros2_param_sees_it(context):
    node = TrajectoryGeneratorNode(context=context)
    try:
        (described,) = node.describe_parameters(['trajectory.max_speed'])
        (bounds,) = described.floating_point_range
        assert (bounds.from_value, bounds.to_value) == (0.0, math.inf)  # "Max value: inf"

        def set_speed(value):
            return node.set_parameters([Parameter('trajectory.max_speed', value=value)])[0]

        below = set_speed(-0.1)
        assert not below.successful and 'out of range' in below.reason  # rclpy's range check
        infinite = set_speed(math.inf)  # inside [0, inf]: the core refuses it
        assert not infinite.successful and 'must be finite' in infinite.reason, infinite.reason
        assert node.get_parameter('trajectory.max_speed').value == pytest.approx(
            load_rig().trajectory.max_speed)
        assert set_speed(0.3).successful
        assert node.get_parameter('trajectory.max_speed').value == 0.3
    finally:
        node.destroy_node()


def _declared(context, *arguments: str) -> dict[str, float]:
    """What a real sim_plant ends up with for ``--ros-args <arguments>`` (in namespace ccpr)."""
    node = SimPlantNode(context=context, namespace='ccpr',
                        cli_args=['--ros-args', *arguments])
    try:
        return {key: node.get_parameter(key).value
                for key in ('carrier.mass', 'command_timeout')}
    finally:
        node.destroy_node()


def test_what_rcl_does_with_p_and_parameter_files(context, tmp_path):
    shipped = yaml.safe_load(open(SHIPPED))
    assert shipped['/**/sim_plant']['ros__parameters']['command_timeout'] == 0.1
    # A rig key (the file's /** section): -p after --params-file wins, before it loses.
    assert _declared(context, '--params-file', SHIPPED, '-p', 'carrier.mass:=7.0') == {
        'carrier.mass': 7.0, 'command_timeout': 0.1}
    assert _declared(context, '-p', 'carrier.mass:=7.0', '--params-file', SHIPPED)[
        'carrier.mass'] == 5.0
    # A node setting (the file's /**/sim_plant section): -p goes into /**, and rcl applies a
    # node's matching sections after /**, so the file's node section wins in either order.
    assert _declared(context, '--params-file', SHIPPED, '-p', 'command_timeout:=0.5')[
        'command_timeout'] == 0.1
    # -p node:key:=value names the node without its namespace: it matches only a node in /.
    assert _declared(context, '--params-file', SHIPPED, '-p', 'sim_plant:command_timeout:=0.5')[
        'command_timeout'] == 0.1
    # What works: a second file after the shipped one, with the same section name.
    mine = tmp_path / 'mine.yaml'
    mine.write_text(yaml.safe_dump({'/**/sim_plant': {'ros__parameters': {
        'command_timeout': 0.5}}, '/**': {'ros__parameters': {'carrier.mass': 7.0}}}))
    assert _declared(context, '--params-file', SHIPPED, '--params-file', str(mine)) == {
        'carrier.mass': 7.0, 'command_timeout': 0.5}


def test_each_node_declares_only_the_parameters_it_uses(tmp_path):
    """A ``ros2 param set`` of a key a node does not use is refused (undeclared), and the rig
    a node computes with still takes the parameter file's value of such a key."""
    from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from ccpr_ros.nodes.pd_controller import PdControllerNode
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'motor.voltage_limit': 20.0, 'trajectory.max_speed': 0.25}}}))
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    try:
        generator = TrajectoryGeneratorNode(context=context)
        controller = PdControllerNode(context=context)
        assert generator.has_parameter('trajectory.max_speed')
        assert not generator.has_parameter('control.kp')
        assert not generator.has_parameter('motor.voltage_limit')
        assert controller.has_parameter('control.kp')
        assert not controller.has_parameter('trajectory.max_speed')
        # the undeclared keys still come from the file
        assert generator._rig.motor.voltage_limit == pytest.approx(20.0)
        assert controller._rig.trajectory.max_speed == pytest.approx(0.25)
        # through the parameter service, as ros2 param set does it
        from rclpy.executors import SingleThreadedExecutor
        probe = rclpy.create_node('probe', context=context)
        executor = SingleThreadedExecutor(context=context)
        for node in (generator, controller, probe):
            executor.add_node(node)
        client = probe.create_client(SetParameters, '/pd_controller/set_parameters')
        assert client.wait_for_service(timeout_sec=10.0)
        value = ParameterValue(type=3, double_value=100.0)  # PARAMETER_DOUBLE
        future = client.call_async(SetParameters.Request(
            parameters=[ParameterMsg(name='trajectory.max_speed', value=value)]))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        result = future.result().results[0]
        assert not result.successful and 'not declared' in result.reason.lower() \
            or 'undeclared' in result.reason.lower(), result.reason
        executor.shutdown()
        for node in (generator, controller, probe):
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
