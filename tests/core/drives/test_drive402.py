# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Drive402: the phase table (every transition, the refused ones), the controlword it sends, its
fault and reset paths; and the same machine on the real canopen stack (the ``bench``)."""

from __future__ import annotations

import numpy as np
import pytest

from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.cia402 import Goal, State
from ccpr_ros.core.drives.drive402 import (Cause, Drive402, DriveStateError, Event,
                                           FAULT_RESET_CYCLES, GOAL_OF, Phase, TRANSITIONS)
from ccpr_ros.core.drives.emulator import DriveOptions, Injection
from ccpr_ros.core.drives.frames import DriveStatus, NMT_OPERATIONAL


def _drive(phase: Phase = Phase.DISABLED, state: State | None = State.SWITCH_ON_DISABLED
           ) -> Drive402:
    status = DriveStatus(2, 'winch_2', statusword=0x0240, state=state,
                         nmt_state=NMT_OPERATIONAL, last_heartbeat=10.0)
    drive = Drive402(status, (1e-3, 1e-2, 1e-1), 8)
    drive.phase = phase
    return drive


def _problems(drive: Drive402, now: float = 10.0, enabled: bool = False,
              active: bool = False) -> list[tuple[str, str]]:
    return list(drive.problems(now, 0.15, 3, enabled, lambda: active))


# ---------------------------------------------------------------------- the table
@pytest.mark.parametrize(('phase', 'event'), list(TRANSITIONS))
def test_every_transition_of_the_table(phase, event):
    drive = _drive(phase)
    assert drive.can(event)
    assert drive.fire(event, 12.5) is TRANSITIONS[phase, event]
    assert drive.phase is TRANSITIONS[phase, event] and drive.since == 12.5


REFUSED = [(p, e) for p in Phase for e in Event if (p, e) not in TRANSITIONS]


@pytest.mark.parametrize(('phase', 'event'), REFUSED)
def test_an_event_the_phase_does_not_take_is_refused_and_changes_nothing(phase, event):
    drive = _drive(phase)
    assert not drive.can(event)
    with pytest.raises(DriveStateError) as raised:
        drive.fire(event, 1.0)
    assert drive.phase is phase and drive.since is None
    text = str(raised.value)
    assert 'drive 2 (winch_2)' in text and phase.value in text and event.value in text
    for valid in (p for p in Phase if (p, event) in TRANSITIONS):
        assert valid.value in text  # says where the event would be taken


def test_a_disabled_drive_cannot_be_activated_nor_confirm_a_mode_it_did_not_read():
    drive = _drive(Phase.DISABLED)
    with pytest.raises(DriveStateError, match='cannot activate while disabled'):
        drive.fire(Event.ACTIVATE)
    with pytest.raises(DriveStateError, match='only while confirming its mode'):
        drive.fire(Event.MODE_CONFIRMED)
    # enabling again while enabling is not a transition either
    with pytest.raises(DriveStateError):
        _drive(Phase.ENABLING).fire(Event.ENABLE)


def test_the_enable_path_and_the_stops_reach_every_phase():
    drive = _drive()
    path = [Event.ENABLE, Event.MODE_CONFIRMED, Event.SWITCH_ON, Event.ACTIVATE,
            Event.QUICK_STOP, Event.FAULT_RESET, Event.RESET_DONE]
    assert [drive.fire(e) for e in path] == [
        Phase.CONFIRMING, Phase.CONFIRMED, Phase.ENABLING, Phase.ENABLED, Phase.QUICK_STOP,
        Phase.FAULT_RESET, Phase.DISABLED]
    # a trip, a disable and a reset are taken in every phase
    for event in (Event.QUICK_STOP, Event.DISABLE, Event.FAULT_RESET):
        assert all((p, event) in TRANSITIONS for p in Phase)
    assert set(GOAL_OF) == set(Phase)
    assert {GOAL_OF[p] for p in (Phase.ENABLING, Phase.ENABLED)} == {Goal.ENABLED}
    assert GOAL_OF[Phase.QUICK_STOP] is Goal.QUICK_STOP


@pytest.mark.parametrize('phase', list(Phase))
def test_controlword_is_cia402s_next_one_towards_the_phase_goal(phase):
    for state in [*State, None]:
        drive = _drive(phase, state)
        assert drive.controlword(0.0) == cia402.next_controlword(state, GOAL_OF[phase])


# ---------------------------------------------------------------------- faults and reset
def test_fault_reset_sends_rising_edges_then_disables():
    drive = _drive(Phase.QUICK_STOP, State.FAULT)
    drive.status.statusword = 0x0208
    assert [c for c, _ in _problems(drive)] == [Cause.DRIVE_FAULT]
    drive.fire(Event.FAULT_RESET, 1.0)
    assert drive.reset_edges == FAULT_RESET_CYCLES and drive.reset_tried
    assert _problems(drive) == []  # the fault bit does not trip while the edges go out
    words = [drive.controlword(2.0) for _ in range(FAULT_RESET_CYCLES)]
    assert words[:4] == [0, cia402.CW_FAULT_RESET, 0, cia402.CW_FAULT_RESET]
    assert words.count(cia402.CW_FAULT_RESET) == FAULT_RESET_CYCLES // 2
    assert drive.phase is Phase.DISABLED and drive.since == 2.0  # the reset is done
    assert drive.controlword(3.0) == cia402.CW_DISABLE_VOLTAGE
    # still in Fault after the reset: a drive fault again, which says so
    (cause, detail), = _problems(drive)
    assert cause == Cause.DRIVE_FAULT and 'after a fault reset' in detail
    # out of Fault: the next fault is a fresh one
    drive.status.statusword, drive.status.state = 0x0240, State.SWITCH_ON_DISABLED
    assert _problems(drive) == [] and not drive.reset_tried


def test_reset_edges_go_on_when_the_drives_are_enabled_during_the_reset():
    drive = _drive(Phase.FAULT_RESET, State.FAULT)
    drive.reset_edges = 4
    drive.fire(Event.ENABLE, 1.0)
    assert drive.reset_edges == 4  # entering another phase does not re-arm or stop them
    assert [drive.controlword(1.0) for _ in range(5)] == [0, cia402.CW_FAULT_RESET, 0,
                                                         cia402.CW_FAULT_RESET, 0]
    assert drive.phase is Phase.CONFIRMING


def test_each_fault_of_the_drive_is_named():
    drive = _drive(Phase.ENABLED, State.SWITCH_ON_DISABLED)
    status = drive.status
    status.consecutive_lost, status.short_tpdo = 3, 2
    status.statusword = 0x0048  # fault bit, and bit 9 (remote) clear
    status.emcy.append((0x2310, 'EMCY 0x2310 (Current, device output side)'))
    found = dict(_problems(drive, now=10.2, enabled=True, active=True))
    assert found[Cause.HEARTBEAT] == 'no heartbeat for 0.200 s (timeout 0.15 s)'
    assert found[Cause.DRIVE_FAULT].endswith('; last EMCY 0x2310 (Current, device output side)')
    assert '2 frames were shorter than the 8 bytes mapped' in found[Cause.TPDO_LOST]
    causes = [c for c, _ in _problems(drive, now=10.2, enabled=True, active=True)]
    assert causes.count(Cause.LEFT_ENABLED) == 2  # left Operation Enabled, local control
    status.rebooted = True
    assert _problems(drive, now=10.2, enabled=True, active=True) == []  # latched already


def test_left_enabled_is_checked_after_the_trips_before_it():
    """``active`` is asked after the earlier problems were tripped: a quick stop they caused
    is not reported again as leaving Operation Enabled."""
    drive = _drive(Phase.ENABLED, State.QUICK_STOP_ACTIVE)
    drive.status.statusword = 0x0207
    state = {'active': True}
    found = []
    for cause, _ in drive.problems(10.5, 0.15, 3, False, lambda: state['active']):
        found.append(cause)
        state['active'] = False  # the master's quick stop
    assert found == [Cause.HEARTBEAT]


def test_clear_faults_gives_the_heartbeat_a_fresh_timeout():
    drive = _drive()
    drive.status.consecutive_lost, drive.status.pending_emcy = 5, (0x2310, 1)
    drive.clear_faults(20.0, monitoring=True)
    assert drive.status.consecutive_lost == 0 and drive.status.pending_emcy is None
    assert drive.status.last_heartbeat == 20.0
    drive.status.last_heartbeat = 30.0
    drive.clear_faults(20.0, monitoring=True)
    assert drive.status.last_heartbeat == 30.0


def test_speed_from_positions_over_the_measured_sync_times():
    drive = _drive()
    times = np.full(64, np.nan)
    times[1], times[2] = 0.000, 0.0025  # SYNC jitter: 2.5 ms, not the nominal 2 ms
    drive.status.counts, drive.status.sync_of_sample = 1000, 1
    assert drive.take_sample(times, 0.002, has_velocity=False)
    assert drive.theta_raw == 1.0 and drive.rate == 0.0
    assert not drive.take_sample(times, 0.002, has_velocity=False)  # nothing newer
    drive.status.counts, drive.status.sync_of_sample = 1005, 2
    assert drive.take_sample(times, 0.002, has_velocity=False)
    assert drive.rate == pytest.approx(0.005 / 0.0025)
    assert drive.accel == pytest.approx(drive.rate / 0.0025)


# ---------------------------------------------------------------------- on the canopen stack
def _spy(master) -> list[tuple[int, Phase, Event, Phase]]:
    """Record every transition of the master's drives: (node id, from, event, to)."""
    seen = []
    for node in master.nodes:
        fire = node.fire

        def spied(event, now=None, node=node, fire=fire):
            before = node.phase
            after = fire(event, now)
            seen.append((node.status.node_id, before, event, after))
            return after

        node.fire = spied
    return seen


def test_enable_walks_each_drive_through_the_table(bench):
    bench.run(3)
    ok, message = bench.master.set_home()
    assert ok, message
    seen = _spy(bench.master)
    ok, message = bench.master.request_enable(True)
    assert ok, message
    assert all(n.phase is Phase.CONFIRMING and n.job[0] == 'mode' for n in bench.master.nodes)
    assert bench.master.request_enable(True)[1].endswith('being configured, try again in a moment')
    bench.run(20, until=lambda: bench.master.nodes.enabling and not bench.master.nodes.configuring)
    assert bench.master.request_enable(True) == (True, 'already enabling')
    phases = []
    bench.run(20, until=lambda: phases.append({n.phase for n in bench.master.nodes})
              or bench.master.enabled)
    assert bench.master.enabled and not bench.master.nodes.enabling
    # the drives share one phase after every cycle (the group's, its first drive's)
    assert all(len(p) == 1 for p in phases) and bench.master.nodes.phase is Phase.ENABLED
    for nid in (1, 2, 3, 4):
        assert [(a, e, b) for n, a, e, b in seen if n == nid] == [
            (Phase.DISABLED, Event.ENABLE, Phase.CONFIRMING),
            (Phase.CONFIRMING, Event.MODE_CONFIRMED, Phase.CONFIRMED),
            (Phase.CONFIRMED, Event.SWITCH_ON, Phase.ENABLING),
            (Phase.ENABLING, Event.ACTIVATE, Phase.ENABLED)]
    assert all(s is State.OPERATION_ENABLED for s in bench.states())


def test_drive_fault_quick_stops_all_then_the_reset_path_disables_them(bench):
    bench.home_and_enable()
    bench.run(5)
    bench.emulator.inject(3, Injection.DRIVE_FAULT)
    bench.run(5)
    assert all(n.phase is Phase.QUICK_STOP for n in bench.master.nodes)
    assert bench.master.faults[0].cause == Cause.DRIVE_FAULT
    ok, message = bench.master.reset_faults()
    assert ok and 'call ~/enable' in message
    assert all(n.phase is Phase.FAULT_RESET for n in bench.master.nodes)
    bench.run(FAULT_RESET_CYCLES + 1)
    assert all(n.phase is Phase.DISABLED for n in bench.master.nodes)
    assert bench.states() == [State.SWITCH_ON_DISABLED] * 4 and not bench.master.faults
    ok, message = bench.master.request_enable(True)
    assert ok, message
    bench.run(20, until=lambda: bench.master.enabled)
    assert all(n.phase is Phase.ENABLED for n in bench.master.nodes)


def test_heartbeat_loss_quick_stops_every_drive(bench):
    bench.home_and_enable()
    bench.emulator.inject(4, Injection.HEARTBEAT_STOP)
    bench.run(int(bench.settings.drive_heartbeat_timeout / bench.period) + 3)
    assert [t.cause for t in bench.master.faults][:1] == [Cause.HEARTBEAT]
    assert all(n.phase is Phase.QUICK_STOP for n in bench.master.nodes)
    assert not bench.master.enabled


def test_a_mode_the_drive_does_not_show_refuses_the_enable(make_bench):
    bench = make_bench()
    bench.boot()
    bench.emulator.drives[2].options = DriveOptions(mode_not_taken=True)  # after configuration
    bench.run(3)
    assert bench.master.set_home()[0]
    ok, _ = bench.master.request_enable(True)
    assert ok
    bench.run(20)
    assert not bench.master.enabled
    trip = bench.master.faults[0]
    assert trip.cause == Cause.ENABLE and 'shows mode 0 on 0x6061' in trip.detail
    assert all(n.phase is Phase.QUICK_STOP for n in bench.master.nodes)
    assert State.OPERATION_ENABLED not in bench.states()
