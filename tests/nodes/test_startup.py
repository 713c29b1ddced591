# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A node given a bad parameter refuses to start, naming the key, with a non-zero exit code."""

import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from ccpr_ros.core.rig.errors import ConfigError  # noqa: E402
from ccpr_ros.nodes.pd_controller import PdControllerNode  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402

BAD_FILES = {
    'carrier.mass': ('/**:\n  ros__parameters:\n    carrier:\n      mass: -1.0\n',
                     'carrier.mass must be > 0'),
    'control.kp': ('/**:\n  ros__parameters:\n    control:\n      kp: [1.0, 2.0]\n',
                   'control.kp must have 4 elements'),
    'motor.voltage_limit': ('/**:\n  ros__parameters:\n    motor:\n      voltage_limit: 24\n',
                            'motor.voltage_limit must be of type DOUBLE'),
    'initial_position': ('/**/sim_plant:\n  ros__parameters:\n'
                         '    initial_position: [1.8, 0.3, 0.5]\n', 'initial_position'),
}


@pytest.mark.parametrize('key', sorted(BAD_FILES))
def test_bad_parameter_file_exits_nonzero_naming_the_key(tmp_path, key):
    text, expected = BAD_FILES[key]
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    # a node that declares the key (rclpy then checks its type); the others validate it with
    # the rig (an integer 24 is a good voltage to the core)
    node = {'initial_position': 'sim_plant', 'motor.voltage_limit': 'pd_controller'}.get(
        key, 'inverse_kinematics')
    result = subprocess.run(
        [sys.executable, '-m', f'ccpr_ros.nodes.{node}', '--ros-args', '--params-file',
         str(path)], capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert result.returncode != 0
    assert expected in result.stderr, result.stderr
    assert 'Traceback' not in result.stderr


def test_bad_override_raises_config_error_naming_the_key(ros):
    with pytest.raises(ConfigError, match='control.kd'):
        kd = Parameter('control.kd', value=[1.0, -2.0, 1.0, 1.0])
        PdControllerNode(context=ros.context, parameter_overrides=[kd])
    with pytest.raises(ConfigError, match='command_timeout'):
        SimPlantNode(context=ros.context,
                     parameter_overrides=[Parameter('command_timeout', value=0.0)])
