# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The real rig: trajectory_generator, inverse_kinematics, pd_controller and can_driver.

On a ROS 2 Jazzy machine with the drives on SocketCAN (``ip link set can0 up type can bitrate
1000000`` first)::

    ros2 launch ccpr_ros hardware.launch.py
    ros2 launch ccpr_ros hardware.launch.py can_bus_file:=/path/to/my_can_bus.yaml

Same topics, types and QoS as ``sim.launch.py``: ``can_driver`` takes the place of ``sim_plant``.
``can_driver`` is a managed (lifecycle) node: this file configures it (boot of the drives) and,
once it is inactive, activates it (SYNC running, ``~/enable`` allowed), as ``ccpr_bringup
hardware`` does.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition

PACKAGE = 'ccpr_ros'
CONTROL_NODES = ('trajectory_generator', 'inverse_kinematics', 'pd_controller')


def generate_launch_description():
    params_file = LaunchConfiguration('params_file')
    can_bus_file = LaunchConfiguration('can_bus_file')
    namespace = LaunchConfiguration('namespace')
    use_sim_time = LaunchConfiguration('use_sim_time')
    log_level = LaunchConfiguration('log_level')

    arguments = [
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'ccpr.yaml']),
            description='Rig parameter file (geometry, motors, gains, rates) read by every node'),
        DeclareLaunchArgument(
            'can_bus_file',
            default_value=PathJoinSubstitution(
                [FindPackageShare(PACKAGE), 'config', 'can_bus.yaml']),
            description='CAN bus file of can_driver (interface, channel, node ids, scales)'),
        DeclareLaunchArgument(
            'namespace', default_value='ccpr', description='Namespace of every node and topic'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', description='Use the /clock topic as time'),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            description='Log level of every node (debug, info, warn, error)'),
    ]
    common = {'use_sim_time': use_sim_time}
    nodes = [
        Node(package=PACKAGE, executable=name, name=name, namespace=namespace,
             parameters=[params_file, common],
             arguments=['--ros-args', '--log-level', log_level], output='screen')
        for name in CONTROL_NODES
    ]
    driver = LifecycleNode(package=PACKAGE, executable='can_driver', name='can_driver',
                           namespace=namespace, parameters=[params_file, can_bus_file, common],
                           arguments=['--ros-args', '--log-level', log_level], output='screen')

    def transition(transition_id):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(driver),
                                           transition_id=transition_id))

    lifecycle = [
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=driver, goal_state='inactive',
            entities=[transition(Transition.TRANSITION_ACTIVATE)])),
        transition(Transition.TRANSITION_CONFIGURE),
    ]
    return LaunchDescription(arguments + nodes + [driver] + lifecycle)
