# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The simulated rig: trajectory_generator, inverse_kinematics, pd_controller and sim_plant.

On a ROS 2 Jazzy machine::

    ros2 launch ccpr_ros sim.launch.py
    ros2 launch ccpr_ros sim.launch.py model:=paper namespace:=rig2 log_level:=debug

Every node reads the one rig file (``params_file``, the ``/**`` section). Without ``ros2 launch``
(the PyPI wheel environment) ``ccpr_bringup sim`` starts the same graph.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'ccpr_ros'
NODES = ('trajectory_generator', 'inverse_kinematics', 'pd_controller', 'sim_plant')


def generate_launch_description():
    params_file = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    use_sim_time = LaunchConfiguration('use_sim_time')
    log_level = LaunchConfiguration('log_level')
    model = LaunchConfiguration('model')

    arguments = [
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'ccpr.yaml']),
            description='Rig parameter file (geometry, motors, gains, rates) read by every node'),
        DeclareLaunchArgument(
            'namespace', default_value='ccpr', description='Namespace of every node and topic'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', description='Use the /clock topic as time'),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            description='Log level of every node (debug, info, warn, error)'),
        DeclareLaunchArgument(
            'model', default_value='elastic',
            description='Plant model: elastic (elastic ropes) or paper (as published)'),
    ]
    # plant.model goes to every node: the controller's feedforward uses the same model.
    nodes = [
        Node(package=PACKAGE, executable=name, name=name, namespace=namespace,
             parameters=[params_file, {'use_sim_time': use_sim_time, 'plant.model': model}],
             arguments=['--ros-args', '--log-level', log_level], output='screen')
        for name in NODES
    ]
    return LaunchDescription(arguments + nodes)
