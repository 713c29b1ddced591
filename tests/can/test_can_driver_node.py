# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ROS level: can_driver is a drop-in for sim_plant (topics, types, QoS, services) and reports
faults on /diagnostics. The drives are emulated on a private virtual bus in this process."""

from __future__ import annotations

import os
import time

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)
rclpy = pytest.importorskip('rclpy')

import can  # noqa: E402
import numpy as np  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from ccpr_ros.core.can.emulator import EmulatedRig  # noqa: E402
from ccpr_ros.core.can.profile import load_profile  # noqa: E402
from ccpr_ros.core.can.settings import load_can_settings  # noqa: E402
from ccpr_ros.core.config import load_rig  # noqa: E402
from ccpr_ros.nodes.can_driver import CanDriverNode  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402

_IGNORED = {'/rosout', '/parameter_events'}
# These tests run the driver in real time in one process with the executor: on a loaded 2-core
# host (load average 15 measured) that process stalls up to 0.7 s. The heartbeat and TPDO
# timeouts are widened past that (the detection times are tested in lockstep in test_*.py).
_LOAD_TOLERANT = {'can.heartbeat.drive_timeout': 2.0, 'can.heartbeat.drive_consumer_timeout': 2.0,
                  'can.max_lost_tpdo': 1000}


@pytest.fixture
def graph(tmp_path):
    """can_driver in /hw and sim_plant in /sim, one executor, emulated drives on a thread."""
    channel = f'ccpr_ros_test_{os.getpid()}'
    overrides = {'can.interface': 'virtual', 'can.channel': channel,
                 'can.homing.file': str(tmp_path / 'home.yaml'), **_LOAD_TOLERANT}
    rig = load_rig()
    emulator = EmulatedRig(rig, load_can_settings(overrides=overrides), load_profile(),
                           can.Bus(interface='virtual', channel=channel))
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    driver = CanDriverNode(namespace='hw', context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    # The driver's own cycle steps the emulated drives on each SYNC (and every step of boot),
    # as sim_can does: a thread that shares the GIL with the executor answers late by
    # milliseconds on this host (doc/performance.md, "Threads").
    driver._master.after_sync = emulator.service
    assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
    plant = SimPlantNode(namespace='sim', context=context)
    probe = Node('probe', context=context)
    for node in (driver, plant, probe):
        executor.add_node(node)

    def spin_until(condition, timeout=30.0):  # [s] generous: a loaded host stalls for seconds
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            executor.spin_once(timeout_sec=0.01)
        return condition()

    yield driver, plant, probe, spin_until, emulator
    executor.shutdown()
    for node in (driver, plant, probe):
        node.destroy_node()
    rclpy.try_shutdown(context=context)
    emulator.close()


def _relative(pairs, namespace):
    out = {}
    for name, types in pairs:
        if name in _IGNORED:
            continue
        out[name[len(namespace) + 1:] if name.startswith(namespace + '/') else name] = \
            tuple(types)
    return out


def _qos(probe, topic, publishers=True):
    infos = (probe.get_publishers_info_by_topic if publishers
             else probe.get_subscriptions_info_by_topic)(topic)
    return [(i.qos_profile.reliability, i.qos_profile.durability, i.qos_profile.history,
             i.qos_profile.depth) for i in infos]


def test_same_topics_types_qos_and_services_as_sim_plant(graph):
    driver, plant, probe, spin_until, _ = graph

    def discovered():
        pubs = probe.get_publisher_names_and_types_by_node('can_driver', '/hw')
        return any(name == '/hw/joint_states' for name, _ in pubs) and any(
            name == '/sim/joint_states'
            for name, _ in probe.get_publisher_names_and_types_by_node('sim_plant', '/sim'))

    assert spin_until(discovered)
    hw_pub = _relative(probe.get_publisher_names_and_types_by_node('can_driver', '/hw'), '/hw')
    sim_pub = _relative(probe.get_publisher_names_and_types_by_node('sim_plant', '/sim'), '/sim')
    sim_pub.pop('/clock', None)  # sim_plant's optional simulated time
    for topic in ('/tf', '/tf_static'):  # sim_plant's TF (can_driver's is not wired yet)
        sim_pub.pop(topic, None)
    assert sim_pub == {k: hw_pub[k] for k in sim_pub}
    for topic in ('joint_states', 'cable_states', 'carrier_position'):
        assert hw_pub[topic] == sim_pub[topic]
        assert _qos(probe, f'/hw/{topic}') == _qos(probe, f'/sim/{topic}')
    hw_sub = _relative(probe.get_subscriber_names_and_types_by_node('can_driver', '/hw'), '/hw')
    sim_sub = _relative(probe.get_subscriber_names_and_types_by_node('sim_plant', '/sim'),
                        '/sim')
    assert hw_sub['motor_commands'] == sim_sub['motor_commands'] == ('sensor_msgs/msg/JointState',)
    assert _qos(probe, '/hw/motor_commands', False) == _qos(probe, '/sim/motor_commands', False)
    hw_srv = _relative(probe.get_service_names_and_types_by_node('can_driver', '/hw'),
                       '/hw/can_driver')
    sim_srv = _relative(probe.get_service_names_and_types_by_node('sim_plant', '/sim'),
                        '/sim/sim_plant')
    for name in ('enable', 'reset_faults'):
        assert hw_srv[name] == sim_srv[name]
    assert hw_srv['set_home'] == ('std_srvs/srv/Trigger',)


def test_services_home_enable_and_a_fault_on_diagnostics(graph):
    driver, plant, probe, spin_until, emulator = graph
    states = []
    diagnostics = []
    probe.create_subscription(JointState, '/hw/joint_states', states.append, 10)
    probe.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 50)

    def call(srv_type, name, request):
        client = probe.create_client(srv_type, name)
        assert spin_until(client.service_is_ready)
        future = client.call_async(request)
        assert spin_until(future.done)
        return future.result()

    refused = call(SetBool, '/hw/can_driver/enable', SetBool.Request(data=True))
    assert not refused.success and 'set_home' in refused.message
    assert not states  # nothing is published before homing
    # Homing needs one position sample from every drive (the first TPDOs after boot).
    assert spin_until(lambda: all(d.sync_of_sample >= 0 for d in driver._master.drives))
    homed = call(Trigger, '/hw/can_driver/set_home', Trigger.Request())
    assert homed.success, homed.message
    assert spin_until(lambda: len(states) > 5)
    assert list(states[-1].name) == list(driver._rig.joints)
    enabled = call(SetBool, '/hw/can_driver/enable', SetBool.Request(data=True))
    assert enabled.success, enabled.message

    # no motor_commands: the watchdog quick-stops all drives and says so at once
    def watchdog_error():
        return any(s.level == DiagnosticStatus.ERROR and 'command watchdog' in s.message
                   for msg in diagnostics for s in msg.status)

    assert spin_until(watchdog_error)
    reset = call(Trigger, '/hw/can_driver/reset_faults', Trigger.Request())
    assert reset.success and 'command watchdog' in reset.message


def test_sim_can_lockstep_steps_once_per_command_and_times_out_in_simulated_time():
    """sim_can lockstep (with pd_controller: homed, enabled, the carrier held at home): each
    controller answer is one CAN cycle of one control period on /clock;
    when the answers stop, the command watchdog trips after command_timeout of simulated time
    (however long that takes on the wall)."""
    from rosgraph_msgs.msg import Clock as ClockMsg
    from ccpr_ros import conversions
    from ccpr_ros.core import safety
    from ccpr_ros.nodes.pd_controller import PdControllerNode
    from ccpr_ros.nodes.sim_can import SimCanNode
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    sim = SimCanNode(namespace='lockcan', context=context,
                     parameter_overrides=[Parameter('lockstep', value=True)])
    pd = PdControllerNode(namespace='lockcan', context=context,
                          parameter_overrides=[Parameter('use_sim_time', value=True)])
    clock, states = [], []
    sim.create_subscription(ClockMsg, '/clock', lambda m: clock.append(
        conversions.nanoseconds(m.clock)), 100)
    sim.create_subscription(JointState, 'joint_states', lambda m: states.append(
        conversions.nanoseconds(m.header.stamp)), 100)
    for node in (sim, pd):
        executor.add_node(node)
    rig = load_rig()
    period_ns = round(rig.control.period * 1e9)
    try:
        master = sim._master
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (master.enabled and len(states) >= 700):
            executor.spin_once(timeout_sec=0.01)
        assert master.enabled and not master.faults, [f.describe() for f in master.faults]
        # /clock advances by exactly one period per cycle, and every state has its own instant
        steps = np.diff(clock)
        assert np.all(steps == period_ns), np.unique(steps)
        assert len(set(states)) == len(states) and np.all(np.diff(states) % period_ns == 0)
        # the carrier holds at the home position through it all
        home = sim._settings.home_position
        assert np.linalg.norm(master.carrier_position()[0] - home) < 3e-3

        executor.remove_node(pd)  # the controller dies: no more answers
        last_command = master.clock() - master.command_age()
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not master.faults:
            executor.spin_once(timeout_sec=0.01)
        faults = master.faults
        assert faults and faults[0].cause == safety.WATCHDOG, [f.describe() for f in faults]
        timeout = sim._settings.command_timeout
        # detected within 2 cycles of the timeout, counted on the simulated clock
        # counted from the first state left unanswered, one period after the last command
        assert timeout <= faults[0].time - last_command <= timeout + 3 * rig.control.period
    finally:
        executor.shutdown()
        pd.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown(context=context)
