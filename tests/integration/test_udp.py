# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's move with the driver and the drives in separate processes (issue 9).

``ccpr_drive_emulator --lockstep`` (four emulated CiA 402 drives and the plant) in one process
and ``ccpr_bringup hardware --lockstep`` (can_driver as a lifecycle node, configured and
activated by bringup, and the controller graph, one process per node) in others, talking
CANopen over python-can's ``udp_multicast`` interface on loopback (this kernel has no vcan).
The test homes and enables through the driver's services, as a user would, and sends the
paper's goal with ``ccpr_goto``.

In real time such a graph cannot be deterministic on a loaded 2-core host (a TPDO that
arrives after the next SYNC was taken for that one; the stalls outlast the protocol's
timeouts). In lockstep both processes count time in SYNCs, the driver waits for the drives'
answers to each SYNC and for the controller's answer to each state, so the run does not
depend on the host's load, and no timeout is widened: the shipped can_bus.yaml runs as is.

The reference is the same move through ``ccpr_bringup sim_can --lockstep`` (the same driver and
drives in one process on python-can's virtual bus), in the same test and at the same time (both
in lockstep: neither depends on the load the other adds): the cross-process run
must track the plan as closely (max and RMS distance of the carrier from ``carrier_setpoint``
at the same stamps).
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)

import concurrent.futures  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

pytest.importorskip('rclpy')
pytest.importorskip('msgpack', reason="python-can's udp_multicast interface needs msgpack")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from ccpr_ros.ros import conversions, wire  # noqa: E402
from ccpr_ros.core.rig.config import default_config_path, load_rig  # noqa: E402
from ccpr_ros.tools.graph_session import executable, GraphClient, ros_environment  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
WIND = 'disturbance.wind.enabled'
# [s] of wall time pd_controller waits for the reference of a state's instant before it answers
# with an older one (shipped 0.5 s): the reference chain stalled longer than that with two CPU
# hogs; below can.lockstep_timeout (5 s), after which a silent controller counts as dead
SETPOINT_WAIT = 3.0


def _call(client, srv_type, name, request, tries=5, timeout=10.0):
    """Call a service; a request whose answer is lost (a loaded host's DDS can drop the
    reply to a client it has not matched yet) is sent again: the services here are
    idempotent."""
    service = client.node.create_client(srv_type, name)
    client.spin_until(service.service_is_ready, 60.0, name)
    for _ in range(tries):
        future = service.call_async(request)
        try:
            client.spin_until(future.done, timeout, f'answer of {name}')
            return future.result()
        except TimeoutError:
            service.remove_pending_request(future)
    raise TimeoutError(f'no answer of {name} in {tries} tries of {timeout:g} s')


class _Watch:
    """The carrier and its reference by stamp, and the driver's latest diagnostics."""

    def __init__(self, client: GraphClient, driver: str) -> None:
        self.positions: dict[int, np.ndarray] = {}
        self.setpoints: dict[int, np.ndarray] = {}
        self.drives: dict[str, dict[str, str]] = {}
        node = client.node
        # raw and deep: the client must keep up with a graph that runs faster than real time
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(PointStamped, 'carrier_position', self._on_position, deep,
                                 raw=True)
        node.create_subscription(MultiDOFJointTrajectory, 'carrier_setpoint', self._on_setpoint,
                                 deep, raw=True)
        self._prefix = f'{driver}: drive '
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)

    def _on_position(self, data: bytes) -> None:
        msg = wire.read_point_stamped(data)
        self.positions[conversions.nanoseconds(msg.header.stamp)] = np.array(
            [msg.point.x, msg.point.y, msg.point.z])

    def _on_setpoint(self, data: bytes) -> None:
        msg = wire.read_multi_dof_joint_trajectory(data)
        t = msg.points[0].transforms[0].translation
        self.setpoints[conversions.nanoseconds(msg.header.stamp)] = np.array([t.x, t.y, t.z])

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith(self._prefix):
                self.drives[status.name] = {v.key: v.value for v in status.values}

    def tracking(self) -> tuple[float, float, int]:
        """Max and RMS distance [m] of the carrier from the plan at the same stamps, while the
        plan moves, and the number of samples."""
        moving, previous = [], None
        for stamp in sorted(self.setpoints):
            reference = self.setpoints[stamp]
            if previous is not None and np.any(reference != previous) \
                    and stamp in self.positions:
                moving.append(np.linalg.norm(self.positions[stamp] - reference))
            previous = reference
        error = np.array(moving)
        return float(error.max()), float(np.sqrt(np.mean(error ** 2))), len(error)


def _stop(processes) -> None:
    """The graph first (the driver parks the drives), then the drives' process."""
    for process in processes:
        try:
            os.killpg(process.pid, 15)
            process.wait(timeout=30)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, 9)
            process.wait(timeout=10)


def _paper_move(tmp_path, name: str, mode: str, extra: list[str], drives: list[str] | None
                ) -> tuple[_Watch, str]:
    """Start the graph (and the drives' process), home, enable, move; the watch and the log."""
    namespace = f'{name}{os.getpid()}'
    env = ros_environment()
    log_path = tmp_path / f'{name}.log'
    log = log_path.open('w')
    processes = []
    if drives is not None:
        processes.append(subprocess.Popen(
            [sys.executable, '-m', 'ccpr_ros.tools.drive_emulator', *drives],
            env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True))
    processes.append(subprocess.Popen(
        [executable('ccpr_bringup'), mode, '--lockstep', '--namespace', namespace, '--model',
         'paper', '--set', f'{WIND}:=true', '--set', f'setpoint_wait:={SETPOINT_WAIT}',
         '--set', 'rope_check:=false',  # the paper's move in its wind: no rope check passes it
         '--log-level', 'warn', *extra],
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True))
    client = None
    try:
        client = GraphClient(namespace, use_sim_time=True, name=f'{name}_test')
        plant = 'can_driver' if mode == 'hardware' else 'sim_can'
        driver = f'/{namespace}/{plant}'
        watch = _Watch(client, f'{namespace}/{plant}')
        # configured and activated (bringup drives can_driver's lifecycle; sim_can its own),
        # the drives answer: home at the paper's start, as a user would
        deadline = time.monotonic() + 120.0
        homed = None
        while time.monotonic() < deadline:
            homed = _call(client, Trigger, f'{driver}/set_home', Trigger.Request())
            if homed.success:
                break
            client.spin_for(0.5)
        assert homed is not None and homed.success, homed.message
        client.spin_until(lambda: client.position is not None, 60.0, 'carrier_position')
        assert np.linalg.norm(client.position - START) < 3e-3
        enabled = _call(client, SetBool, f'{driver}/enable', SetBool.Request(data=True))
        assert enabled.success, enabled.message
        # the drives enable and the commands blend in (safety.enable_ramp) before the goal:
        # a goal in the middle of that would start the move at a different point of it
        since = client.now_ns()
        client.spin_until(lambda: client.now_ns() > since + 10**9, 120.0,
                          '1 s of simulated time after ~/enable')
        goto = subprocess.Popen(
            [executable('ccpr_goto'), *map(str, END), '--namespace', namespace,
             '--timeout', '300', '--quiet'], env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        client.spin_until(lambda: goto.poll() is not None, 360.0, 'ccpr_goto')  # watching
        output = goto.stdout.read()
        assert goto.returncode == 0, output[-3000:]
        assert 'arrived at' in output
        arrived = client.now_ns()
        client.spin_until(lambda: client.now_ns() > arrived + 10**9, 120.0,
                          '1 s of simulated time after arrival')
        rig = load_rig()
        assert np.linalg.norm(client.position - END) <= rig.trajectory.goal_tolerance
        client.spin_until(lambda: len(watch.drives) == 4, 30.0, 'the drives\' diagnostics')
        log.flush()
        return watch, log_path.read_text()
    except Exception:
        log.flush()
        print(log_path.read_text()[-6000:], file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
        _stop(reversed(processes))
        log.close()


def test_paper_move_with_driver_and_drives_in_separate_processes(tmp_path):
    channel = f'239.74.163.2:{30000 + os.getpid() % 30000}'
    can_bus = tmp_path / 'can_bus.yaml'
    can_bus.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'can': {
        'interface': 'udp_multicast', 'channel': channel,
        'homing': {'file': str(tmp_path / 'home.yaml')}}}}}))
    # Both graphs at once, each with its own client (a context and executor per thread): each
    # runs in lockstep, so the other one slows it down without changing what it does.
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        # the reference: the same driver and drives in one process (virtual CAN), in lockstep
        simcan_run = pool.submit(_paper_move, tmp_path, 'simcan', 'sim_can',
                                 ['--set', 'start_enabled:=false'], None)
        udp_run = pool.submit(
            _paper_move, tmp_path, 'udp', 'hardware',
            ['--params-file', str(default_config_path()), '--params-file', str(can_bus)],
            ['--interface', 'udp_multicast', '--channel', channel, '--model', 'paper',
             '--lockstep', '--set', f'{WIND}=true', '--seconds', '900'])
        watch, text = udp_run.result()
        reference, _ = simcan_run.result()
    # no trip on either side, no drive lost its master, no TPDO lost or late
    for words in ('safety trip', 'quick stop', 'master heartbeat lost', 'lockstep_timeout'):
        assert words not in text, text[-3000:]
    for name, values in watch.drives.items():
        assert values['lost TPDOs'] == '0' and values['late TPDOs'] == '0', (name, values)
        assert int(values['TPDOs']) > 1000, (name, values)
    # tracking as in one process
    udp, simcan = watch.tracking(), reference.tracking()
    print(f'tracking error max / RMS [mm]: udp {1e3 * udp[0]:.3f} / {1e3 * udp[1]:.3f} '
          f'({udp[2]} samples), sim_can {1e3 * simcan[0]:.3f} / {1e3 * simcan[1]:.3f} '
          f'({simcan[2]} samples)')
    # the client itself may miss samples on a loaded host: a fifth of the move's 1800 is plenty
    assert udp[2] > 360 and simcan[2] > 360
    # the same plant and driver on the same clock: the same tracking, to the spread that the
    # client's own sample losses give the RMS (measured 1.44-1.47 mm, max 1.609 mm both)
    assert udp[0] <= simcan[0] + 0.2e-3 and udp[1] <= simcan[1] + 0.2e-3
