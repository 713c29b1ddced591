# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The graph supervises itself: real ``ccpr_bringup`` and ``ccpr_demo`` processes, real signals.

* SIGINT, SIGTERM, SIGHUP of ``ccpr_bringup sim`` stop every node, one after another, the
  planner first and the plant last; SIGKILL of bringup (also during start-up) and SIGTERM or
  SIGKILL of ``ccpr_demo`` stop every child too (the kernel's parent-death signal). Each case
  asserts by pid (and start time, against pid reuse) that no child is left after a bounded
  time, that the temporary directory the processes were given is empty again, and that a goal
  sent afterwards reaches no one (no subscriber, no carrier_position, no goal status).
* A second graph with the same domain and namespace refuses to start, naming the node and how to
  pick another namespace, and leaves the running graph alone; one in another namespace runs.
* Two lockstep graphs in two namespaces each keep their own clock: no stamp of any node goes
  backwards, and each moves its own carrier.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/conftest.py

from pathlib import Path  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.ros import graph  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.tools.graph_session import executable, GraphClient, ros_environment  # noqa: E402
from tests.support.graph import lockstep_graphs  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
GOAL = np.array([1.5, 0.6, -0.5])
STOP_BOUND = 15.0  # [s] all children gone: 5 nodes stop in turn, measured 0.2-0.6 s each
KILL_BOUND = 10.0  # [s] all children gone after SIGKILL of the parent (they stop in parallel)
STOP_ORDER = [n.name for n in reversed(graph.graph_nodes('sim'))]  # look_at first


# -- processes ------------------------------------------------------------------------------------

def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of a process, or None if there is none."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(')') + 2:].split()
    return int(fields[1]), fields[0], int(fields[19])


def descendants(root: int) -> dict[int, int]:
    """{pid: start time} of every living descendant of ``root``."""
    table = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            table[int(entry.name)] = stat
    found, frontier = {}, [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, state, start) in table.items():
            if ppid == parent and state != 'Z' and pid not in found:
                found[pid] = start
                frontier.append(pid)
    return found


def alive(pid: int, start: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[2] == start and stat[1] != 'Z'


def with_marker(marker: str) -> list[int]:
    """Pids of living processes whose command line contains ``marker``."""
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        stat = _stat(int(entry.name))
        if marker in cmdline and stat is not None and stat[1] != 'Z':
            pids.append(int(entry.name))
    return pids


def node_name(pid: int) -> str:
    """The ccpr node a pid runs (from its command line), or ''."""
    try:
        cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return ''
    for part in cmdline:
        if part.startswith(b'ccpr_ros.nodes.'):
            return part.decode().rsplit('.', 1)[1]
    return ''


def wait_gone(processes: dict[int, int], bound: float) -> dict[int, float]:
    """Poll until every process is gone; {pid: seconds until it was}. Fails after ``bound``."""
    start, gone = time.monotonic(), {}
    while len(gone) < len(processes):
        for pid, begun in processes.items():
            if pid not in gone and not alive(pid, begun):
                gone[pid] = time.monotonic() - start
        if time.monotonic() - start > bound:
            left = [pid for pid in processes if pid not in gone]
            pytest.fail(f'children {left} still running {bound} s after the stop')
        time.sleep(0.01)
    return gone


class Bringup:
    """``ccpr_bringup ARGS`` in a session of its own (a terminal's job), its stderr in a file,
    ``TMPDIR`` a folder of the test's own."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.tmp = tmp_path / 'tmp'
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.log_path = tmp_path / 'bringup.log'
        self.log = self.log_path.open('w')
        self.proc = subprocess.Popen([executable('ccpr_bringup'), *args],
                                     env={**ros_environment(), 'TMPDIR': str(self.tmp)},
                                     stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def text(self) -> str:
        self.log.flush()
        return self.log_path.read_text()

    def started(self) -> dict[str, int]:
        return {m[1]: int(m[2]) for m in re.finditer(r'started (\w+) \(pid (\d+)\)', self.text())}

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.log.close()


def graph_up(client: GraphClient, bringup: Bringup, what: str = 'closed control loop') -> None:
    client.watch_commands()
    client.spin_until(client.loop_closed, 90.0, what, check=lambda: (
        f'bringup exited ({bringup.proc.returncode}): {bringup.text()[-2000:]}'
        if bringup.proc.poll() is not None else None))


def assert_nobody_answers(client: GraphClient) -> None:
    """A goal sent now is taken by no one: no subscriber on carrier_goal, no carrier_position
    and no goal status for 1 s (the client knew the graph, so a survivor would still be
    matched and heard)."""
    client.spin_until(lambda: client.goal_pub.get_subscription_count() == 0, 5.0,
                      'carrier_goal without subscribers')
    client.spin_for(0.2)  # what was queued before the stop
    heard = len(client.positions)
    client.send_goal(GOAL, load_rig().world_frame)
    client.spin_for(1.0)
    assert client.goal_pub.get_subscription_count() == 0
    assert len(client.positions) == heard, 'carrier_position still published'
    assert not client.status.accepted and client.status.rejection() is None


# -- stop signals ---------------------------------------------------------------------------------

# SIGTERM first: its graph has a recorder, which subscribes to every topic of the domain, so it
# must not start beside the case before it (whose carrier_goal must lose every subscriber)
STOP_SIGNALS = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGKILL]


def signal_case_bringup(sig: int, folder: Path) -> Bringup:
    """The graph of the stop-signal case ``sig``: ``ccpr_bringup sim`` in a namespace of its
    own, with ``--record FOLDER/bag`` for SIGTERM."""
    record = ['--record', str(folder / 'bag')] if sig == signal.SIGTERM else []
    return Bringup(folder, 'sim', '--namespace', f'sig{sig}x{os.getpid()}', '--log-level',
                   'warn', *record)


@pytest.fixture(scope='module')
def started_ahead():
    """{signal: Bringup} of the stop-signal cases whose graph the case before has started (once
    its own graph is gone); any left unused are killed at the end."""
    ahead: dict[int, Bringup] = {}
    yield ahead
    for bringup in ahead.values():
        bringup.close()


@pytest.mark.parametrize('sig', STOP_SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_to_bringup_stops_every_node(sig, tmp_path, tmp_path_factory, started_ahead):
    """SIGTERM also with ``--record``: the recorder, started first, is stopped last and leaves a
    readable bag."""
    namespace = f'sig{sig}x{os.getpid()}'
    bringup = started_ahead.pop(sig, None) or signal_case_bringup(sig, tmp_path)
    folder = bringup.log_path.parent
    record = sig == signal.SIGTERM
    client = GraphClient(namespace, name='sigtest')
    expected = [*STOP_ORDER, *(['recorder'] if record else [])]
    try:
        graph_up(client, bringup)
        pids = descendants(bringup.proc.pid)
        started = bringup.started()
        if record:
            started['recorder'] = int(re.search(r'started the recorder \(pid (\d+)\)',
                                                bringup.text())[1])
        assert sorted(started.values()) == sorted(pids) and sorted(started) == sorted(expected)
        position_topic = f'/{namespace}/carrier_position'
        recorded = 0
        if record:
            from ccpr_ros.ros.bag.reader import topic_summary

            # the recorder finds topics as they appear (on a loaded host, after the graph is
            # up): the stop comes once its bag, complete after every flush, holds the carrier
            deadline = time.monotonic() + 60.0
            while recorded <= 100:
                assert time.monotonic() < deadline, 'no carrier_position in the bag after 60 s'
                time.sleep(0.2)
                try:
                    recorded = topic_summary(folder / 'bag').get(position_topic, ('', 0))[1]
                except Exception:  # noqa: BLE001 (not there yet, or read in mid-write)
                    pass
        os.kill(bringup.proc.pid, sig)
        gone = wait_gone(pids, KILL_BOUND if sig == signal.SIGKILL else STOP_BOUND)
        names = {pid: name for name, pid in started.items()}
        order = [names[pid] for pid in sorted(gone, key=gone.get)]
        print(f'{signal.Signals(sig).name}: ' + ', '.join(
            f'{names[p]} {gone[p]:.2f} s' for p in sorted(gone, key=gone.get)))
        code = bringup.proc.wait(timeout=10)
        if sig == signal.SIGKILL:
            assert code == -signal.SIGKILL
        else:
            # One after another, planner first, plant last; each stopped on SIGTERM.
            assert order == expected
            assert code == 0
            text = bringup.text()
            assert f'{signal.Signals(sig).name}: stopping the nodes' in text
            assert 'did not stop' not in text and 'all nodes stopped' in text
        assert not with_marker(f'__ns:=/{namespace}')
        assert sorted(bringup.tmp.iterdir()) == []
        later = STOP_SIGNALS[STOP_SIGNALS.index(sig) + 1:]
        if later and later[0] != signal.SIGTERM and later[0] not in started_ahead:
            # the next case's graph starts while this one checks that nobody answers (its own
            # graph is gone: the start-up cannot slow down its stop)
            started_ahead[later[0]] = signal_case_bringup(later[0],
                                                          tmp_path_factory.mktemp('ahead'))
        assert_nobody_answers(client)
        if record:  # stopped cleanly: nothing it had is lost
            assert topic_summary(folder / 'bag')[position_topic][1] >= recorded
    finally:
        client.close()
        bringup.close()


def test_sigkill_of_bringup_during_start_up_leaves_nothing(tmp_path):
    """Killed while it spawns and its nodes still import Python: the spawned ones die too (the
    kernel signals them; one forked at that instant sees its parent gone and exits)."""
    namespace = f'early{os.getpid()}'
    marker = f'__ns:=/{namespace}'
    bringup = Bringup(tmp_path, 'sim_can', '--namespace', namespace)
    try:
        deadline = time.monotonic() + 30.0
        while 'started pd_controller' not in bringup.text():
            assert time.monotonic() < deadline and bringup.proc.poll() is None, bringup.text()
            time.sleep(0.005)
        # the children as they are before the kill: one still importing has the default
        # SIGTERM action and is gone the instant the kernel signals it
        seen = {pid: _stat(pid)[2] for pid in with_marker(marker) if _stat(pid)}
        os.kill(bringup.proc.pid, signal.SIGKILL)
        assert len(seen) >= 2, bringup.text()
        gone = wait_gone(seen, KILL_BOUND)
        print(f'{len(seen)} children gone within {max(gone.values()):.2f} s')
        deadline = time.monotonic() + KILL_BOUND
        while with_marker(marker):
            assert time.monotonic() < deadline, f'left running: {with_marker(marker)}'
            time.sleep(0.05)
        assert sorted(bringup.tmp.iterdir()) == []
    finally:
        bringup.close()


def test_sigkill_of_bringup_removes_the_sim_can_homing_file(tmp_path):
    """sim_can keeps its winch offsets in a temporary file; with bringup killed outright, sim_can
    still stops on the kernel's SIGTERM and removes it."""
    namespace = f'home{os.getpid()}'
    bringup = Bringup(tmp_path, 'sim_can', '--lockstep', '--namespace', namespace,
                      '--log-level', 'warn')
    try:
        deadline = time.monotonic() + 60.0
        while not list(bringup.tmp.glob('ccpr_sim_can_home_*.yaml')):
            assert time.monotonic() < deadline and bringup.proc.poll() is None, bringup.text()
            time.sleep(0.05)
        pids = descendants(bringup.proc.pid)
        assert len(pids) == len(graph.graph_nodes('sim_can'))
        os.kill(bringup.proc.pid, signal.SIGKILL)
        wait_gone(pids, KILL_BOUND)
        assert sorted(bringup.tmp.iterdir()) == []
    finally:
        bringup.close()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL],
                         ids=lambda s: signal.Signals(s).name)
def test_a_signal_to_the_demo_stops_the_recorder_and_the_graph(sig, tmp_path):
    namespace = f'demo{sig}x{os.getpid()}'
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    out = tmp_path / 'out'
    log = (tmp_path / 'demo.log').open('w')
    demo = subprocess.Popen([executable('ccpr_demo'), '--out', str(out), '--namespace',
                             namespace], env={**ros_environment(), 'TMPDIR': str(tmp)},
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    client = GraphClient(namespace, name='demotest')
    try:
        # The graph runs (the demo still waits for its loop to close, or moves already).
        client.spin_until(lambda: client.position is not None
                          and client.goal_pub.get_subscription_count() > 0
                          and len(descendants(demo.pid)) == 2 + len(STOP_ORDER), 120.0,
                          'the demo graph',
                          check=lambda: (f'the demo exited ({demo.returncode})'
                                         if demo.poll() is not None else None))
        pids = descendants(demo.pid)
        # the recorder, ccpr_bringup and its nodes
        names = sorted(node_name(p) or ('recorder' if 'ccpr_ros.ros.bag.recorder' in
                                        Path(f'/proc/{p}/cmdline').read_text() else 'bringup')
                       for p in pids)
        assert names == sorted([*STOP_ORDER, 'recorder', 'bringup'])
        os.kill(demo.pid, sig)
        gone = wait_gone(pids, 2 * STOP_BOUND)
        print(f'{signal.Signals(sig).name}: all {len(pids)} children gone within '
              f'{max(gone.values()):.2f} s')
        code = demo.wait(timeout=30)
        log.flush()
        text = (tmp_path / 'demo.log').read_text()
        if sig == signal.SIGKILL:
            assert code == -signal.SIGKILL
        else:
            assert code == 130 and 'ccpr_demo: interrupted' in text, text[-3000:]
            assert 'Traceback' not in text, text[-3000:]
        assert not with_marker(f'__ns:=/{namespace}')
        assert sorted(tmp.iterdir()) == []
        assert_nobody_answers(client)
    finally:
        client.close()
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
        log.close()


# -- one name, one node ---------------------------------------------------------------------------

def test_a_second_graph_in_the_same_namespace_refuses_to_start(tmp_path):
    """Twins (one node per process, and --single-process) and a graph in another namespace all
    start at once next to a running graph: the twins refuse, the other one runs."""
    namespace = f'twin{os.getpid()}'
    first = Bringup(tmp_path / 'a', 'sim', '--namespace', namespace, '--log-level', 'warn')
    client = GraphClient(namespace, name='twintest')
    others = []
    signalled = set()
    try:
        graph_up(client, first)
        # ros2 node list: the graph's nodes by name (the start-up probes are gone)
        client.spin_until(lambda: {n for n, ns in client.node.get_node_names_and_namespaces()
                                   if ns == f'/{namespace}'} == {*STOP_ORDER,
                                                                 client.node.get_name()},
                          10.0, 'the graph nodes listed by name')
        pids = descendants(first.proc.pid)
        twins = [Bringup(tmp_path / argv[-1], *argv, '--namespace', namespace)
                 for argv in (['sim'], ['sim', '--single-process'])]
        other = f'{namespace}b'
        others.append(Bringup(tmp_path / 'b', 'sim', '--namespace', other, '--log-level',
                              'warn'))
        heard = []  # publishers on the first graph's loop topics, while the twins try

        def count() -> bool:
            heard.append(max(client.node.count_publishers(f'/{namespace}/{topic}')
                             for topic in ('joint_states', 'motor_commands', 'carrier_setpoint',
                                           'winch_setpoint')))
            return all(twin.proc.poll() is not None for twin in twins)

        started = time.monotonic()
        client.spin_until(count, 90.0, 'the twins to give up')
        print(f'twins refused within {time.monotonic() - started:.2f} s')
        for twin in twins:
            text = twin.text()
            assert twin.proc.returncode == 2, text[-3000:]
            taken = re.search(rf'a node named (/{namespace}/\w+) is already running in '
                              rf'ROS_DOMAIN_ID \d+ \(pid (\d+) on this host\)', text)
            assert taken, text[-3000:]
            assert int(taken[2]) in pids  # names the running node's process
            assert '--namespace NAME' in text and '-r __ns:=/NAME' in text
            assert 'Traceback' not in text
            assert sorted(twin.tmp.iterdir()) == []
            twin.close()
        # The first graph never saw a second publisher and runs on.
        assert max(heard) == 1 and len(heard) > 10, heard
        assert all(alive(pid, start) for pid, start in pids.items())
        assert first.proc.poll() is None
        client.watch_commands()
        client.spin_until(client.loop_closed, 10.0, 'the first graph still closing its loop')
        # Another namespace: runs.
        other_client = GraphClient(other, name='twintest_b')
        try:
            graph_up(other_client, others[0], 'closed control loop in the other namespace')
        finally:
            other_client.close()
        # both graphs stop at once (each stops its own nodes in turn)
        for bringup in (others[0], first):
            os.kill(bringup.proc.pid, signal.SIGTERM)
            signalled.add(bringup)
        assert others[0].proc.wait(timeout=STOP_BOUND + 5) == 0
    finally:
        client.close()
        for bringup in (first, *others):
            if bringup.proc.poll() is None and bringup not in signalled:
                os.kill(bringup.proc.pid, signal.SIGTERM)
        for bringup in (first, *others):
            if bringup.proc.poll() is None:
                bringup.proc.wait(timeout=STOP_BOUND + 5)
            bringup.close()


def test_a_name_taken_by_a_foreign_node_is_found_through_discovery():
    """A node of the name that did not claim it on this host (another package, another host)
    is found by DDS discovery within CCPR_DISCOVERY_WAIT."""
    import rclpy
    from rclpy.context import Context

    namespace = f'foreign{os.getpid()}'
    context = Context()
    rclpy.init(context=context)
    squatter = rclpy.create_node('inverse_kinematics', namespace=namespace, context=context)
    try:
        env = {**ros_environment(), 'CCPR_DISCOVERY_WAIT': '8'}
        started = time.monotonic()
        result = subprocess.run([sys.executable, '-m', 'ccpr_ros.nodes.inverse_kinematics',
                                 '--ros-args', '-r', f'__ns:=/{namespace}'], env=env,
                                capture_output=True, text=True, timeout=60)
        print(f'refused after {time.monotonic() - started:.2f} s (Python start-up included)')
        assert result.returncode == 2, result.stderr[-2000:]
        assert (f'a node named /{namespace}/inverse_kinematics is already running in '
                f'ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]} (found by DDS discovery)'
                in result.stderr), result.stderr[-2000:]
        bad = subprocess.run([sys.executable, '-m', 'ccpr_ros.nodes.inverse_kinematics'],
                             env={**env, 'CCPR_DISCOVERY_WAIT': 'soon'}, capture_output=True,
                             text=True, timeout=60)
        assert bad.returncode == 2
        assert "CCPR_DISCOVERY_WAIT must be a number of seconds in [0, 60], got 'soon'" \
            in bad.stderr and 'Traceback' not in bad.stderr
    finally:
        squatter.destroy_node()
        rclpy.try_shutdown(context=context)


# -- one clock per graph --------------------------------------------------------------------------

class Stamps:
    """Stamps of one graph, in arrival order: its clock topic, each node's output, and the
    clock of the test's client, an rclpy node on the same remapped clock as the graph's."""

    def __init__(self, client: GraphClient, namespace: str) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

        self.client = client
        self.sources = {  # who: (topic, type)
            'clock topic': (graph.clock_topic(namespace), Clock),
            'sim_plant': ('joint_states', JointState),
            'pd_controller': ('motor_commands', JointState),
            'inverse_kinematics': ('winch_setpoint', JointTrajectory),
            'trajectory_generator': ('carrier_setpoint', MultiDOFJointTrajectory)}
        self.stamps: dict[str, list[int]] = {who: [] for who in (*self.sources, 'client')}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._subscriptions = [client.node.create_subscription(msg_type, topic,
                                                               self._keeper(who), qos)
                               for who, (topic, msg_type) in self.sources.items()]

    def matched(self) -> bool:
        """Whether every source's publisher has been matched (its stamps are coming)."""
        return all(sub.get_publisher_count() > 0 for sub in self._subscriptions)

    def _keeper(self, who: str):
        def keep(msg) -> None:
            stamp = msg.clock if who == 'clock topic' else msg.header.stamp
            self.stamps[who].append(stamp.sec * 10**9 + stamp.nanosec)
            self.stamps['client'].append(self.client.now_ns())
        return keep

    def backward_steps(self) -> dict[str, int]:
        return {who: int(np.sum(np.diff(s) < 0)) for who, s in self.stamps.items()}


def test_two_lockstep_graphs_keep_their_own_clocks(tmp_path):
    rig = load_rig()
    goals = {'clka': np.array([1.5, 0.5, -0.5]), 'clkb': np.array([2.0, 0.2, -0.6])}
    spaces = {key: f'{key}{os.getpid()}' for key in goals}
    with lockstep_graphs(tmp_path, list(spaces.values()), START, bringup=True,
                         client_name='clocks') as graphs:
        (graph_a, client_a), (graph_b, client_b) = graphs
        clients = {'clka': client_a, 'clkb': client_b}
        # Each graph's clock is its own topic: its plant publishes it, its nodes read it, and
        # nothing is on /clock. (The clients query by name, which their own /clock remap would
        # rename: the graph's list of topics is not renamed.)
        for key, client in clients.items():
            topic, ns = graph.clock_topic(spaces[key]), f'/{spaces[key]}'

            def endpoints(info) -> set[tuple[str, str]]:
                return {(i.node_name, i.node_namespace) for i in info(topic)}

            wanted = {(name, ns) for name in graph.CONTROL_NODES}
            # (an endpoint is named once discovery has mapped it to its node)
            client.spin_until(lambda: wanted <= endpoints(
                client.node.get_subscriptions_info_by_topic), 10.0, f'readers of {topic}')
            publishers = endpoints(client.node.get_publishers_info_by_topic)
            readers = endpoints(client.node.get_subscriptions_info_by_topic)
            assert publishers == {('sim_plant', ns)}, (topic, publishers)
            assert {namespace for _, namespace in readers} == {ns}, (topic, readers)
        topics = {name for name, _ in client_a.node.get_topic_names_and_types()}
        assert {graph.clock_topic(ns) for ns in spaces.values()} <= topics
        assert '/clock' not in topics
        stamps = {key: Stamps(client, spaces[key]) for key, client in clients.items()}
        stop = threading.Event()

        def spin(client: GraphClient) -> None:
            while not stop.is_set():
                client.executor.spin_once(timeout_sec=0.01)

        spinners = [threading.Thread(target=spin, args=(client,), daemon=True)
                    for client in clients.values()]
        for thread in spinners:
            thread.start()

        def arrived(key: str) -> bool:
            client = clients[key]
            return client.position is not None and client.status.accepted \
                and np.linalg.norm(client.position - goals[key]) <= rig.trajectory.goal_tolerance

        try:
            deadline = time.monotonic() + 30.0
            while not all(s.matched() for s in stamps.values()):
                assert time.monotonic() < deadline, 'the stamps\' publishers not matched'
                time.sleep(0.02)
            for key, client in clients.items():
                client.send_goal(goals[key], rig.world_frame)
            deadline = time.monotonic() + 120.0
            while not all(arrived(key) for key in goals):
                assert time.monotonic() < deadline, {k: clients[k].position for k in goals}
                assert graph_a.failed() is None and graph_b.failed() is None
                time.sleep(0.05)
        finally:
            stop.set()
            for thread in spinners:
                thread.join(timeout=5.0)
        for key in goals:
            steps = stamps[key].backward_steps()
            counts = {who: len(s) for who, s in stamps[key].stamps.items()}
            print(f'{spaces[key]}: backward steps {steps} in {counts} stamps')
            assert steps == dict.fromkeys(steps, 0)
            # enough of each stream for the order to mean something (a loaded host's client
            # gets a fraction of them: the writers keep only their last few for a slow reader)
            assert min(counts.values()) >= 30, counts
            other = next(k for k in goals if k != key)
            # each carrier went to its own goal, 0.5 m and more apart
            assert np.linalg.norm(clients[key].position - goals[other]) > 0.4
