# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The CCPR node graph: trajectory_generator, inverse_kinematics, pd_controller and the plant.

On a ROS 2 Jazzy machine::

    ros2 launch ccpr_ros ccpr.launch.py                                 # mode:=sim
    ros2 launch ccpr_ros ccpr.launch.py mode:=sim lockstep:=true model:=paper namespace:=rig2
    ros2 launch ccpr_ros ccpr.launch.py mode:=sim_can lockstep:=true    # emulated CAN drives
    ros2 launch ccpr_ros ccpr.launch.py mode:=hardware can_bus_file:=/path/to/my_can_bus.yaml
    ros2 launch ccpr_ros ccpr.launch.py record:=/tmp/run1               # also record (MCAP)
    ros2 launch ccpr_ros ccpr.launch.py joy:=true                       # and fly it with a gamepad

``mode`` picks the plant or driver: ``sim_plant`` (sim), ``sim_can`` (can_driver against four
emulated CiA 402 drives on a virtual bus) or ``can_driver`` (hardware, SocketCAN: ``ip link set
can0 up type can bitrate 1000000`` first). The nodes, their parameters and their remappings are
the table in ``ccpr_ros.ros.graph``, which ``ccpr_bringup`` (the same graph without ``ros2
launch``) reads too. In lockstep the plant publishes the graph's clock on ``/<namespace>/clock``
and every other node runs on ``use_sim_time``, reading it there.

``look_at`` (camera head aim) is always started; ``teleop_joy`` (``joy`` -> ``cmd_vel``) with
``joy:=true`` only (run a gamepad driver too, e.g. ``ros2 run joy joy_node --ros-args -r
__ns:=/ccpr``). Every node of the motion chain is critical: when one exits (the plant or driver
above all), the launch shuts down, naming it. ``look_at``, ``teleop_joy`` and the recorder are
not: the rig runs on without them. ``ros2 launch`` stops all nodes at
once on Ctrl-C; each one shuts down cleanly (the plant or driver stops its motors), where
``ccpr_bringup`` stops them one by one, the plant last.
"""

import sys

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction,
                            RegisterEventHandler, Shutdown)
from launch.event_handlers import OnProcessExit
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition
from launch_ros.substitutions import FindPackageShare

from ccpr_ros.ros import graph

PACKAGE = 'ccpr_ros'
#: the launch argument that names each shipped config file a plant reads (ccpr_ros.ros.graph)
CONFIG_FILE_ARGUMENTS = {'can_bus.yaml': 'can_bus_file'}
#: [s] from Ctrl-C (SIGINT) to launch's SIGTERM (launch argument ``sigterm_timeout``): a node's
#: clean stop (the plant's or driver's stops the motors) may take up to its cleanup bound
#: (ccpr_ros.nodes.common.CLEANUP_TIMEOUT, 10 s, after which it ends itself) on a busy
#: computer, and launch's default of 5 s cut it short with SIGTERM and then SIGKILL
STOP_TIMEOUT = '15'


def _shipped(name):
    return PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', name])


def _arguments():
    return [
        DeclareLaunchArgument('mode', default_value='sim', choices=list(graph.MODES),
                              description='sim (sim_plant), sim_can (can_driver + emulated '
                              'drives on virtual CAN) or hardware (can_driver on SocketCAN)'),
        DeclareLaunchArgument('model', default_value='', choices=['', 'elastic', 'paper'],
                              description='plant.model of every node (empty: from params_file)'),
        DeclareLaunchArgument('lockstep', default_value='false', choices=['true', 'false'],
                              description='sim, sim_can: one control period per command, on '
                              'the graph clock /<namespace>/clock'),
        DeclareLaunchArgument('real_time_factor', default_value='',
                              description='sim: simulated seconds per wall second (not 1: '
                              'graph clock /<namespace>/clock); empty: from params_file'),
        DeclareLaunchArgument('namespace', default_value=graph.DEFAULT_NAMESPACE,
                              description='namespace of every node and topic'),
        DeclareLaunchArgument('params_file', default_value=_shipped('ccpr.yaml'),
                              description='rig parameter file (geometry, motors, gains, rates)'),
        DeclareLaunchArgument('can_bus_file', default_value=_shipped('can_bus.yaml'),
                              description='sim_can, hardware: CAN bus file of the driver '
                              '(interface, channel, node ids, scales)'),
        DeclareLaunchArgument('log_level', default_value='info',
                              choices=['debug', 'info', 'warn', 'error', 'fatal'],
                              description='log level of every node'),
        DeclareLaunchArgument('record', default_value='',
                              description='bag folder to record every topic to (MCAP, python '
                              '-m ccpr_ros.ros.bag.recorder; must not exist or be empty); empty: '
                              'no recording'),
        DeclareLaunchArgument('sigterm_timeout', default_value=STOP_TIMEOUT,
                              description='seconds from Ctrl-C to SIGTERM for each node (a '
                              'node stops its motors cleanly within its 10 s cleanup bound)'),
        DeclareLaunchArgument('joy', default_value='false', choices=['true', 'false'],
                              description='also start teleop_joy: a gamepad (sensor_msgs/Joy '
                              'on <namespace>/joy) flies the carrier through cmd_vel'),
    ]


def _shutdown_when_it_exits(action, name):
    def on_exit(event, context):
        # Once the launch shuts down, every node exits: a Shutdown per node would shut
        # launch_ros's ROS adapter (there with a LifecycleNode) down again, which raises.
        if getattr(context, 'is_shutdown', False):
            return None
        return [Shutdown(reason=f'{name} exited with code {event.returncode}')]
    return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))


def _graph(context):
    def value(name):
        return LaunchConfiguration(name).perform(context)

    factor = value('real_time_factor')
    try:
        real_time_factor = float(factor) if factor else None
    except ValueError:
        raise ValueError(f'real_time_factor must be a number, got {factor!r}') from None
    namespace = graph.normalized_namespace(value('namespace'))
    nodes = graph.graph_nodes(value('mode'), namespace, lockstep=value('lockstep') == 'true',
                              real_time_factor=real_time_factor, model=value('model') or None,
                              joy=value('joy') == 'true')
    actions = []
    if value('record'):
        clock = graph.clock_topic(namespace) if graph.sim_clock(
            value('lockstep') == 'true', real_time_factor) else None
        actions.append(ExecuteProcess(
            cmd=[sys.executable, *graph.recorder_arguments(value('record'), clock)],
            name='recorder', output='screen'))
    for node in nodes:
        files = [value(CONFIG_FILE_ARGUMENTS[name]) for name in node.config_files]
        files.append(value('params_file'))
        # With name and namespace given, launch_ros writes the dictionary under the node's
        # full name, a section that wins over the params_file's /**/<node> sections.
        parameters = files + ([dict(node.parameters)] if node.parameters else [])
        kind = LifecycleNode if node.name in graph.MANAGED else Node
        action = kind(package=PACKAGE, executable=node.name, name=node.name,
                      namespace=namespace, parameters=parameters,
                      remappings=list(node.remappings),
                      ros_arguments=['--log-level', value('log_level')], output='screen',
                      sigterm_timeout=LaunchConfiguration('sigterm_timeout'))
        actions.append(action)
        if node.critical:
            actions.append(_shutdown_when_it_exits(action, node.name))
        if kind is LifecycleNode:
            actions.extend(_configure_then_activate(action))
    return actions


def _configure_then_activate(driver):
    """A managed node, as ccpr_bringup drives it: configure (boot of the drives), then, once it
    is inactive, activate (SYNC running, ``~/enable`` allowed)."""
    def transition(transition_id):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(driver),
                                           transition_id=transition_id))

    return [RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=driver, goal_state='inactive',
                entities=[transition(Transition.TRANSITION_ACTIVATE)])),
            transition(Transition.TRANSITION_CONFIGURE)]


def generate_launch_description():
    return LaunchDescription([*_arguments(), OpaqueFunction(function=_graph)])
