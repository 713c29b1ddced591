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

from ccpr_ros.core.drives.emulator import EmulatedRig  # noqa: E402
from ccpr_ros.core.drives.profile import load_profile  # noqa: E402
from ccpr_ros.core.drives.settings import load_can_settings  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.can_driver import CanDriverNode  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402

_IGNORED = {'/rosout', '/parameter_events'}


@pytest.fixture
def graph(tmp_path):
    """can_driver (lockstep) in /hw and sim_plant in /sim, one executor, emulated drives stepped
    by the driver's own cycle. In real time a loaded 2-core host stalls this process up to
    0.7 s; the emulated plant then ran open loop on the last torque target for as long (the
    carrier reached 3.3 m/s after enable, before the watchdog could trip). In lockstep the
    drives' plant moves one control period per SYNC, whatever the load; the wall-clock
    watchdog still finds a silent controller (can.lockstep_timeout)."""
    channel = f'ccpr_ros_test_{os.getpid()}'
    overrides = {'can.interface': 'virtual', 'can.channel': channel,
                 'can.homing.file': str(tmp_path / 'home.yaml')}
    rig = load_rig()
    emulator = EmulatedRig(rig, load_can_settings(overrides=overrides), load_profile(),
                           can.Bus(interface='virtual', channel=channel), lockstep=True)
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    driver = CanDriverNode(namespace='hw', context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {**overrides, 'lockstep': True}.items()])
    # The driver's own cycle steps the emulated drives on each SYNC (and every step of boot),
    # as sim_can does.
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
    # the bus's SYNC producer, foreign frames and each drive's cycle timing are on /diagnostics
    latest = {s.name: {v.key: v.value for v in s.values} for s in diagnostics[-1].status}
    bus = next(v for name, v in latest.items() if name.endswith('CAN bus'))
    assert 'the driver loop sends SYNC' in bus['SYNC producer'], bus
    assert bus['foreign frames'] == '0' and bus['foreign senders'] == ''
    drive = next(v for name, v in latest.items() if 'drive 1' in name)
    assert {'lost TPDOs', 'late TPDOs', 'late cycles', 'late RPDOs'} <= set(drive), drive
    assert drive['late RPDOs'] == '0'  # the loop sends SYNC after the RPDOs: none by construction


def test_sim_can_lockstep_steps_once_per_command_and_waits_for_a_silent_controller():
    """sim_can lockstep (with pd_controller: homed, enabled, the carrier held at home): each
    controller answer is one CAN cycle of one control period on /clock. When the answers stop,
    the clock waits for them (a slow controller is not a dead one); after can.lockstep_timeout of
    wall time the command watchdog trips, and the clock runs on so that the supervisor's stop
    plays out."""
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock as ClockMsg
    from tf2_msgs.msg import TFMessage
    from ccpr_ros.ros import conversions
    from ccpr_ros.core.model import frames
    from ccpr_ros.core.safety import supervisor as safety
    from ccpr_ros.ros.tf import TF_QOS, TF_STATIC_QOS
    from ccpr_ros.nodes.pd_controller import PdControllerNode
    from ccpr_ros.nodes.sim_can import SimCanNode
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    timeout = 1.0  # [s] of wall time
    sim = SimCanNode(namespace='lockcan', context=context, parameter_overrides=[
        Parameter('lockstep', value=True), Parameter('can.lockstep_timeout', value=timeout)])
    pd = PdControllerNode(namespace='lockcan', context=context,
                          parameter_overrides=[Parameter('use_sim_time', value=True)])
    clock, states, plant_states = [], [], []
    positions, transforms, static = {}, [], []
    sim.create_subscription(DiagnosticStatus, 'safety_state', lambda m: plant_states.append(
        {kv.key: kv.value for kv in m.values}['state']), 100)
    sim.create_subscription(PointStamped, 'carrier_position', lambda m: positions.update(
        {conversions.nanoseconds(m.header.stamp): (m.point.x, m.point.y, m.point.z)}), 1000)
    sim.create_subscription(TFMessage, '/tf', lambda m: transforms.extend(
        t for t in m.transforms if t.child_frame_id == frames.CARRIER_FRAME), TF_QOS)
    sim.create_subscription(ClockMsg, '/clock', lambda m: clock.append(
        conversions.nanoseconds(m.clock)), 100)
    sim.create_subscription(JointState, 'joint_states', lambda m: states.append(
        conversions.nanoseconds(m.header.stamp)), 100)
    answered = []  # [s] wall times the controller's commands arrived
    sim.create_subscription(JointState, 'motor_commands',
                            lambda m: answered.append(time.monotonic()), 100)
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
        # until its automatic enable the plant is 'waiting' (goals wait), never 'disabled'
        # (goals refused), as sim_plant before its first command. The 'following' message may
        # still be on its way through DDS on a loaded host: wait for it (at most 10 s of wall).
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and 'following' not in plant_states:
            executor.spin_once(timeout_sec=0.01)
        seen = [s for k, s in enumerate(plant_states) if k == 0 or s != plant_states[k - 1]]
        assert seen == ['waiting', 'following'], plant_states
        # /clock advances by exactly one period per cycle, and so do the states (a state the
        # controller is slow to answer is sent again, with its stamp: never a new instant)
        steps = np.diff(clock)
        assert np.all(steps == period_ns), np.unique(steps)
        assert set(np.diff(states)) <= {0, period_ns}, set(np.diff(states))
        # the drives' plant is at the driver's time: one control period per SYNC on both sides
        assert sim._emulator.plant.time == pytest.approx(master.clock(), abs=1e-9)
        # the carrier holds at the home position through it all
        home = sim._settings.home_position
        assert np.linalg.norm(master.readout.carrier_position(master.feedback)[0] - home) < 3e-3
        # TF: world -> carrier by forward kinematics, the carrier_position of the same stamp,
        # at can.tf_rate_hz of the state stamps; carrier -> camera_mount on /tf_static for a
        # late subscriber of the standard tf2_msgs type (transient local)
        sim.create_subscription(TFMessage, '/tf_static', static.append, TF_STATIC_QOS)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not static:
            executor.spin_once(timeout_sec=0.01)
        stamps = [conversions.nanoseconds(t.header.stamp) for t in transforms]
        period_tf = 1e9 / sim._settings.tf_rate_hz
        assert len(stamps) >= 0.8 * (states[-1] - states[0]) / period_tf
        assert min(np.diff(stamps)) >= period_tf - 1
        for t in transforms:
            assert t.header.frame_id == rig.world_frame
            assert (t.transform.translation.x, t.transform.translation.y,
                    t.transform.translation.z) == pytest.approx(
                positions[conversions.nanoseconds(t.header.stamp)], abs=1e-12)
        mount = static[-1].transforms[0]
        assert (mount.header.frame_id, mount.child_frame_id) == (frames.CARRIER_FRAME,
                                                                  frames.MOUNT_FRAME)
        assert (mount.transform.translation.x, mount.transform.translation.y,
                mount.transform.translation.z) == pytest.approx(
            tuple(frames.mount_transform(rig).translation), abs=1e-12)

        executor.remove_node(pd)  # the controller goes silent
        silent = time.monotonic()
        while time.monotonic() < silent + timeout / 2:  # its last answers are in
            executor.spin_once(timeout_sec=0.01)
        stopped_at = master.clock()
        deadline = silent + 30.0
        while time.monotonic() < deadline and not master.faults:
            executor.spin_once(timeout_sec=0.01)
        waited = time.monotonic() - answered[-1]
        faults = master.faults
        assert faults and faults[0].cause == safety.WATCHDOG, [f.describe() for f in faults]
        # found on the wall clock, while the simulated clock waited (no cycle without an answer),
        # counted from the controller's last answer (it can arrive before `silent` was taken).
        # The driver and this test see that answer a few spins of 10 ms apart: 0.05 s of slack.
        assert timeout - 0.05 <= waited < timeout + 5.0
        assert faults[0].time == pytest.approx(stopped_at, abs=1e-9)
        assert not any(d.lost_tpdo for d in master.drives)
        # then the cycles go on: the supervisor's stop plays out in simulated time
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and master.supervisor.state is not \
                safety.State.HOLDING:
            executor.spin_once(timeout_sec=0.01)
        assert master.supervisor.state is safety.State.HOLDING
        assert master.clock() > stopped_at
    finally:
        executor.shutdown()
        pd.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown(context=context)
