# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""can_driver's lifecycle through its real services (lifecycle_msgs/srv/ChangeState and
GetState) from a client node, with the drives emulated on a private virtual bus.

A failed configure (no drive answers; a drive refused) leaves the node unconfigured, says why in
the log (/rosout), on /diagnostics and in the transition's result, and configuring again once
the drives are there works without a restart. Deactivate is a controlled stop, then disable,
heartbeat consumers cleared, NMT pre-operational and SYNC stopped; activate again enables
again; cleanup and shutdown leave the drives disabled and NMT stopped, with no EMCY.

The sequences with the drives enabled run in lockstep (a controller answering every state, the
drives stepped on each SYNC), so they do not depend on the host's load; the real-time loop is
deactivated and activated with the drives disabled, where nothing waits on the wall clock.
"""

from __future__ import annotations

import os
import time

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)
rclpy = pytest.importorskip('rclpy')

import can  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import State, Transition, TransitionEvent  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
import numpy as np  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from ccpr_ros.core.drives.cia402 import State as DriveState  # noqa: E402
from ccpr_ros.core.drives.emulator import DriveOptions, EmulatedRig, NMT_PRE_OPERATIONAL, NMT_STOPPED  # noqa: E402
from ccpr_ros.core.drives.profile import load_profile  # noqa: E402
from ccpr_ros.core.drives.settings import load_can_settings  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.can_driver import CanDriverNode  # noqa: E402

TIMEOUT = 60.0  # [s] of wall time for any one answer (a loaded host); nothing is timed by it


class Rig:
    """can_driver, optionally pd_controller, a client node; emulated drives on demand."""

    def __init__(self, tmp_path, name: str, lockstep: bool, overrides=None) -> None:
        self.namespace = f'{name}{os.getpid()}'
        self.channel = f'ccpr_lifecycle_{os.getpid()}_{name}'
        self.can = {'can.interface': 'virtual', 'can.channel': self.channel,
                    'can.homing.file': str(tmp_path / f'home_{name}.yaml'),
                    'can.boot_timeout': 0.5, **(overrides or {})}
        self.lockstep = lockstep
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.driver = CanDriverNode(namespace=self.namespace, context=self.context,
                                    parameter_overrides=[
                                        Parameter(k, value=v) for k, v in self.can.items()]
                                    + [Parameter('lockstep', value=lockstep)])
        self.client = Node('lifecycle_client', namespace=self.namespace, context=self.context)
        self.nodes = [self.driver, self.client]
        self.emulator: EmulatedRig | None = None
        self.logs: list[Log] = []
        self.statuses: list[DiagnosticStatus] = []
        self.events: list[TransitionEvent] = []
        fqn = self.driver.get_fully_qualified_name()
        self.client.create_subscription(Log, '/rosout', lambda m: self.logs.append(m)
                                        if m.name.endswith('can_driver') else None, 100)
        self.client.create_subscription(DiagnosticArray, '/diagnostics', lambda m: self.statuses
                                        .extend(s for s in m.status
                                                if s.name.startswith(fqn[1:] + ': ')), 100)
        self.client.create_subscription(TransitionEvent, f'{fqn}/transition_event',
                                        self.events.append, 10)
        self._change = self.client.create_client(ChangeState, f'{fqn}/change_state')
        self._get = self.client.create_client(GetState, f'{fqn}/get_state')
        for node in self.nodes:
            self.executor.add_node(node)

    def drives(self, options=None) -> EmulatedRig:
        """Power the emulated drives on (the driver's own cycle steps them, as sim_can does)."""
        rig = load_rig()
        self.emulator = EmulatedRig(rig, load_can_settings(overrides=self.can), load_profile(),
                                    can.Bus(interface='virtual', channel=self.channel),
                                    options=options, lockstep=self.lockstep)
        self.driver._master.after_sync = self.emulator.service
        return self.emulator

    def controller(self) -> None:
        """pd_controller on the driver's clock: it answers every state."""
        from ccpr_ros.nodes.pd_controller import PdControllerNode
        pd = PdControllerNode(namespace=self.namespace, context=self.context,
                              parameter_overrides=[Parameter('use_sim_time', value=True)])
        self.nodes.append(pd)
        self.executor.add_node(pd)

    def spin_until(self, condition, what: str, timeout: float = TIMEOUT) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, f'no {what} within {timeout:g} s'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request):
        self.spin_until(client.service_is_ready, f'service {client.srv_name}')
        future = client.call_async(request)
        self.spin_until(future.done, f'answer of {client.srv_name}')
        return future.result()

    def transition(self, transition: int) -> bool:
        request = ChangeState.Request()
        request.transition.id = transition
        return self.call(self._change, request).success

    def state(self) -> int:
        return self.call(self._get, GetState.Request()).current_state.id

    def service(self, srv_type, name: str, request):
        client = self.client.create_client(srv_type, f'{self.driver.get_fully_qualified_name()}'
                                           f'/{name}')
        return self.call(client, request)

    def drives_read_the_bus(self) -> None:
        """Let the emulated drives take the frames sent after the driver's last cycle (their
        NMT command): the driver's cycle steps them, and it has stopped."""
        self.emulator.service()

    def errors(self) -> list[str]:
        return [m.msg for m in self.logs if m.level >= Log.ERROR]

    def close(self) -> None:
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        if self.emulator is not None:
            self.emulator.close()


@pytest.fixture
def rigs(tmp_path):
    made = []

    def factory(name: str, lockstep: bool = False, overrides=None) -> Rig:
        made.append(Rig(tmp_path, name, lockstep, overrides))
        return made[-1]

    yield factory
    for rig in made:
        rig.close()


def test_a_configure_without_drives_fails_saying_why_and_succeeds_once_they_answer(rigs):
    rig = rigs('nodrives')
    assert rig.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)  # the transition's result
    assert rig.state() == State.PRIMARY_STATE_UNCONFIGURED
    why = ('configure failed: no boot-up from drive node 1 (winch_1), node 2 (winch_2), node 3 '
           '(winch_3), node 4 (winch_4) within can.boot_timeout = 0.5 s after NMT reset')
    rig.spin_until(lambda: any(why in text for text in rig.errors()), 'the reason in the log')
    rig.spin_until(lambda: any(s.name.endswith(': CAN bus') and s.level == DiagnosticStatus.ERROR
                               and why in s.message for s in rig.statuses),
                   'the reason on /diagnostics')
    # the configure transition went back to unconfigured (the lifecycle's own event)
    rig.spin_until(lambda: rig.events, 'a transition event')
    assert (rig.events[-1].start_state.id, rig.events[-1].goal_state.id) == (
        State.TRANSITION_STATE_CONFIGURING, State.PRIMARY_STATE_UNCONFIGURED)
    refused = rig.service(SetBool, 'enable', SetBool.Request(data=True))
    assert not refused.success and 'not active (lifecycle state unconfigured)' in refused.message
    assert why in refused.message
    assert not rig.transition(Transition.TRANSITION_ACTIVATE)  # not from unconfigured
    assert rig.state() == State.PRIMARY_STATE_UNCONFIGURED
    rig.spin_until(lambda: any('transition 3' in t and 'not available in state unconfigured'
                               in t for t in rig.errors()), 'the refusal in the log')
    # the drives power on: configuring again works, no restart
    rig.drives()
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == State.PRIMARY_STATE_INACTIVE
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    assert rig.state() == State.PRIMARY_STATE_ACTIVE
    rig.spin_until(lambda: any(s.name.endswith(': CAN bus') and s.level == DiagnosticStatus.OK
                               for s in rig.statuses[-8:]), 'CAN bus OK on /diagnostics')


def test_a_refused_drive_fails_the_configure_naming_drive_object_and_subindex(rigs):
    rig = rigs('refused')
    # drive 3's TPDO1 is fixed (read-only) to another mapping than the one the mode needs
    rig.drives(options={3: DriveOptions(fixed_tpdo=('statusword', 'velocity_actual'))})
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == State.PRIMARY_STATE_UNCONFIGURED
    rig.spin_until(lambda: any('configure failed: drive 3 (winch_3)' in text
                               for text in rig.errors()), 'the reason in the log')
    text = next(t for t in rig.errors() if 'configure failed' in t)
    assert 'TPDO1 cannot be configured (a fixed mapping): TPDO1 mapping count 0x1A00:0' in text
    rig.spin_until(lambda: any(s.name.endswith(': CAN bus') and s.level == DiagnosticStatus.ERROR
                               and 'drive 3 (winch_3)' in s.message for s in rig.statuses),
                   'the reason on /diagnostics')
    assert rig.emulator.drives[3].state is DriveState.SWITCH_ON_DISABLED  # nothing enabled


def _enabled(rig: Rig) -> None:
    """Home, enable with the controller answering, and hold."""
    master = rig.driver._master
    rig.spin_until(lambda: master.feedback is not None, 'the first TPDOs')
    homed = rig.service(Trigger, 'set_home', Trigger.Request())
    assert homed.success, homed.message
    enabled = rig.service(SetBool, 'enable', SetBool.Request(data=True))
    assert enabled.success, enabled.message
    rig.spin_until(lambda: master.enabled, 'Operation Enabled')
    start = master.clock()
    rig.spin_until(lambda: master.clock() > start + 0.5, '0.5 s of simulated time enabled')
    assert master.enabled and not master.faults, [f.describe() for f in master.faults]
    assert all(d.state is DriveState.OPERATION_ENABLED for d in rig.emulator.drives.values())


def test_deactivate_activate_cleanup_configure_shutdown_in_lockstep(rigs):
    rig = rigs('cycle', lockstep=True)
    emulator = rig.drives()
    rig.controller()
    master = rig.driver._master
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    _enabled(rig)
    seen = []  # the drives' states at every SYNC from here on (emulator stepped in the cycle)
    serve = master.after_sync

    def watched():
        serve()
        seen.append([d.state for d in emulator.drives.values()])

    master.after_sync = watched
    held = emulator.position().copy()

    # deactivate: the supervisor's controlled stop, disable, consumers cleared, NMT
    # pre-operational, SYNC stopped
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    assert rig.state() == State.PRIMARY_STATE_INACTIVE
    assert not master.enabled and not master.faults, [f.describe() for f in master.faults]
    rig.drives_read_the_bus()
    for drive in emulator.drives.values():
        assert drive.state is DriveState.SWITCH_ON_DISABLED  # brakes hold
        assert drive.consumer_timeout == 0.0  # heartbeat consumer cleared
        assert drive.nmt_state == NMT_PRE_OPERATIONAL
        assert not drive.sent_emcy  # no drive faulted
    # enabled through the supervisor's stop, then the disable sequence (quick stop at rest,
    # disable voltage), the four together, and never a fault
    assert seen[0] == [DriveState.OPERATION_ENABLED] * 4
    assert seen[-1] == [DriveState.SWITCH_ON_DISABLED] * 4
    assert all(len(set(states)) == 1 and DriveState.FAULT not in states for states in seen)
    assert np.linalg.norm(emulator.position() - held) < 1e-3
    syncs = emulator.syncs
    rig.spin_for(0.5)
    assert emulator.syncs == syncs  # SYNC stopped
    refused = rig.service(SetBool, 'enable', SetBool.Request(data=True))
    assert not refused.success and 'lifecycle state inactive' in refused.message

    # activate again: consumers written again, NMT start, SYNC, and it enables again
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    assert rig.state() == State.PRIMARY_STATE_ACTIVE
    rig.spin_until(lambda: emulator.syncs > syncs + 10, 'SYNC again')
    assert all(d.consumer_timeout > 0 and d.nmt_state == 5 for d in emulator.drives.values())
    _enabled(rig)

    # deactivate, cleanup: disabled, consumers cleared, NMT stopped, the bus released
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    assert rig.transition(Transition.TRANSITION_CLEANUP)
    assert rig.state() == State.PRIMARY_STATE_UNCONFIGURED
    rig.drives_read_the_bus()
    assert master._bus is None
    for drive in emulator.drives.values():
        assert drive.state is DriveState.SWITCH_ON_DISABLED and drive.nmt_state == NMT_STOPPED
        assert drive.consumer_timeout == 0.0 and not drive.sent_emcy

    # configure again (a fresh boot), activate, then shutdown from active
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    _enabled(rig)
    assert rig.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert rig.state() == State.PRIMARY_STATE_FINALIZED
    rig.drives_read_the_bus()
    for drive in emulator.drives.values():
        assert drive.state is DriveState.SWITCH_ON_DISABLED and drive.nmt_state == NMT_STOPPED
        assert not drive.sent_emcy
    unexpected = [e for e in rig.errors() if 'cannot enable' not in e]  # but the refusal above
    assert not unexpected, unexpected


def test_deactivate_and_activate_the_real_time_loop(rigs):
    rig = rigs('realtime', overrides={  # the loop thread steps the drives: allow its stalls
        'can.heartbeat.drive_timeout': 2.0, 'can.heartbeat.drive_consumer_timeout': 2.0,
        'can.max_lost_tpdo': 1000, 'can.realtime_priority': 0})
    emulator = rig.drives()
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    rig.spin_until(lambda: emulator.syncs > 20, 'SYNC')
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    assert rig.state() == State.PRIMARY_STATE_INACTIVE
    rig.drives_read_the_bus()
    assert all(d.consumer_timeout == 0.0 and d.nmt_state == NMT_PRE_OPERATIONAL
               for d in emulator.drives.values())
    syncs = emulator.syncs
    rig.spin_for(0.5)
    assert emulator.syncs == syncs
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    rig.spin_until(lambda: emulator.syncs > syncs + 20, 'SYNC again')
    assert all(d.consumer_timeout > 0 for d in emulator.drives.values())
    assert rig.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert rig.state() == State.PRIMARY_STATE_FINALIZED
    rig.drives_read_the_bus()
    assert all(d.nmt_state == NMT_STOPPED and not d.sent_emcy
               for d in emulator.drives.values())
    assert not rig.driver._master.faults
