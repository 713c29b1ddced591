# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""GoalSession without ROS: each state of ``goal_status`` reached in simulated time.

A :class:`Flight` ticks the session every control period on a simulated clock and closes the
loop with a plant that follows the reference perfectly, with an offset, or not at all (a dead
controller: the carrier stays where it is), reporting its position after every tick as
``carrier_position`` would. The rope check is off (the limits are the plain trapezoid's:
0.3 m/s, 1.668 m/s^2, no jerk limit), so the times below are the closed-form ones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccpr_ros.core.motion.goal_session import (CarrierLocated, GoalCommand, GoalSession,
                                               GoalState, Level, Log, PlanJob, PlannedPath,
                                               Reference, Status)
from ccpr_ros.core.rig.config import load_rig

RIG = load_rig()
PERIOD = RIG.control.period  # 2 ms
NS = 1_000_000_000
START = np.array([1.8, 0.3, -0.3])
GOAL = np.array([1.2, 0.9, -0.9])
V_MAX, A_MAX = RIG.trajectory.max_speed, RIG.trajectory.max_acceleration


@dataclasses.dataclass(frozen=True)
class Settings:
    """The shipped trajectory_generator settings (config/ccpr.yaml), without the rope check
    and with commands taken on arrival."""

    path_step: float = 0.05
    replan_error: float = 0.05
    state_timeout: float = 0.1
    arrival_timeout: float = 3.0
    cmd_vel_timeout: float = 0.25
    path_mode: str = 'once'
    path_blend: float = 0.05
    rope_check: bool = False
    command_delay: float = 0.0


def _trapezoid_duration(distance: float) -> float:
    return distance / V_MAX + V_MAX / A_MAX


class Flight:
    """A session, its simulated clock [ns] and a plant.

    ``plant``: 'follow' (the carrier is at the reference plus ``offset`` after each tick),
    'stuck' (it stays where it is) or 'silent' (it stays and reports nothing: a stall).
    """

    def __init__(self, settings: Settings = Settings(), realtime: bool = False,
                 start: np.ndarray | None = START) -> None:
        self.t = 10 * NS
        self.carrier = None if start is None else start.copy()
        self.plant = 'follow'
        self.offset = np.zeros(3)
        self.session = GoalSession(RIG, settings, realtime=realtime,
                                   measured=lambda: self.carrier, clock=lambda: self.t,
                                   monotonic=lambda: self.t * 1e-9, perf_counter=lambda: 0.0)
        self.outputs: list = []
        self.references: list[Reference] = []
        self.take(self.session.waiting())
        if start is not None:
            self.take(self.session.position_arrived())

    def take(self, outputs: list) -> list:
        """Record the outputs, running plan jobs at once (as under sim time); returns them."""
        taken = []
        for out in outputs:
            if isinstance(out, PlanJob):
                taken += self.take(out.run())
            else:
                taken.append(out)
                self.outputs.append(out)
        return taken

    def statuses(self) -> list[Status]:
        return [o for o in self.outputs if isinstance(o, Status)]

    def logs(self) -> list[Log]:
        return [o for o in self.outputs if isinstance(o, Log)]

    def goal(self, p, frame: str = 'world', stamp: float = 3.0) -> list:
        return self.take(self.session.goal(GoalCommand(np.asarray(p, float), frame,
                                                       int(round(stamp * NS)))))

    def tick(self) -> Reference:
        self.t += int(round(PERIOD * NS))
        outs = self.take(self.session.tick())
        (ref,) = [o for o in outs if isinstance(o, Reference)]
        self.references.append(ref)
        if self.plant == 'follow':
            self.carrier = ref.position + self.offset
        if self.plant != 'silent':
            self.take(self.session.position_arrived())
        return ref

    def fly(self, seconds: float, until=None) -> float:
        """Tick for up to ``seconds`` (until ``until()``); the time flown [s]."""
        for k in range(1, int(round(seconds / PERIOD)) + 1):
            self.tick()
            if until is not None and until():
                return k * PERIOD
        return seconds

    @property
    def state(self) -> GoalState:
        return self.session.state


def test_waits_then_holds_where_the_carrier_is_and_takes_a_goal_that_waited():
    flight = Flight(start=None)
    assert flight.state is GoalState.WAITING
    (waiting,) = flight.statuses()
    assert (waiting.level, waiting.values()) == (Level.WARN, {'state': 'waiting',
                                                              'duration': 0.0})
    assert flight.session.tick() == []  # nothing to publish before the carrier is known
    flight.goal(GOAL)  # kept until the carrier is located
    assert flight.logs()[-1].text == f'goal {GOAL.tolist()} waits until the carrier position ' \
                                     f'is known'
    flight.carrier = START.copy()
    outs = flight.take(flight.session.position_arrived())
    assert isinstance(outs[0], CarrierLocated) and outs[0].source == 'carrier_position'
    holding, moving = [o for o in outs if isinstance(o, Status)]
    assert holding.values()['state'] == 'holding'
    assert holding.message == 'holding at [1.8, 0.3, -0.3]'
    assert moving.message == 'moving to [1.2, 0.9, -0.9]' and flight.state is GoalState.ACCEPTED
    np.testing.assert_allclose(flight.tick().position, START, atol=1e-5)  # no jump at the start


def test_joint_states_locate_the_carrier_only_without_a_position_for_0_3_s():
    from ccpr_ros.core.model import kinematics
    flight = Flight(start=None)
    theta = kinematics.winch_angles(START, RIG)
    assert flight.session.joint_states(theta) == []  # the first: wait for carrier_position
    flight.t += int(0.29 * NS)
    assert flight.session.joint_states(theta) == []
    flight.t += int(0.02 * NS)
    outs = flight.session.joint_states(theta)
    assert outs[0].source == 'forward kinematics of joint_states'
    np.testing.assert_allclose(outs[0].position, START, atol=1e-9)
    assert flight.state is GoalState.HOLDING


def test_accepted_then_reached_when_the_carrier_arrives():
    flight = Flight()
    outs = flight.goal(GOAL)
    accepted = [o for o in outs if isinstance(o, Status)][-1]
    duration = _trapezoid_duration(float(np.linalg.norm(GOAL - START)))  # 3.644 s
    assert accepted.duration == pytest.approx(duration, abs=1e-9)
    assert accepted.values() == {'state': 'accepted', 'duration': accepted.duration,
                                 'x': 1.2, 'y': 0.9, 'z': -0.9, 'frame_id': 'world',
                                 'stamp': '3.000000000'}
    (path,) = [o for o in outs if isinstance(o, PlannedPath)]
    np.testing.assert_allclose(path.positions[[0, -1]], [START, GOAL], atol=1e-9)
    assert len(path.positions) == int(np.ceil(duration / 0.05)) + 1
    flown = flight.fly(5.0, until=lambda: flight.state is GoalState.REACHED)
    # reached at the first tick the plan is at rest, with the carrier on the goal
    assert flown == pytest.approx(duration, abs=PERIOD + 1e-9)
    np.testing.assert_allclose(flight.carrier, GOAL, atol=1e-9)
    reached = flight.statuses()[-1]
    assert (reached.level, reached.message) == (Level.OK, 'reached [1.2, 0.9, -0.9]')
    speeds = [np.linalg.norm(r.velocity) for r in flight.references]
    assert max(speeds) == pytest.approx(V_MAX, rel=1e-9)
    assert flight.session.counts.accepted == 1


def test_failed_when_the_carrier_is_not_within_goal_tolerance_arrival_timeout_later():
    flight = Flight(Settings(arrival_timeout=0.3))
    flight.offset = np.array([0.0, 0.0, 0.012])  # a carrier that sags 12 mm (tolerance 5 mm)
    flight.goal(GOAL)
    duration = _trapezoid_duration(float(np.linalg.norm(GOAL - START)))
    flown = flight.fly(6.0, until=lambda: flight.state is not GoalState.ACCEPTED)
    assert flight.state is GoalState.FAILED
    # the plan ended at `duration`; failed at the first tick more than 0.3 s after that
    assert flown == pytest.approx(duration + 0.3 + PERIOD, abs=PERIOD + 1e-9)
    failed = flight.statuses()[-1]
    assert failed.level is Level.ERROR
    assert failed.message == ('failed: the plan ended 0.3 s ago but the carrier is 12.0 mm from '
                              'the goal (trajectory.goal_tolerance 5 mm)')
    assert flight.logs()[-1].text == f'goal [1.2, 0.9, -0.9] {failed.message}'


@pytest.mark.parametrize('goal, frame, words', [
    ([1.0, 0.6, -1.5], 'world', 'outside the workspace'),
    ([1.2, 0.9, -0.9], 'map', "'map'"),
    ([1.0, np.nan, -0.5], 'world', 'finite'),
])
def test_a_bad_goal_is_rejected_with_its_reason_and_the_motion_kept(goal, frame, words):
    flight = Flight()
    flight.goal(GOAL)
    flight.fly(0.5)
    before = flight.references[-1].position
    outs = flight.goal(goal, frame)
    log, status = outs
    assert status.level is Level.ERROR and status.values()['state'] == 'rejected'
    assert status.message.startswith('rejected: ') and words in status.message
    assert status.values()['frame_id'] == frame  # it names the goal refused
    assert log.text == f'goal rejected, keeping the current motion: {status.message[10:]}'
    assert not any(c.isdigit() for c in log.cause)  # one throttled line per kind of reason
    assert flight.state is GoalState.ACCEPTED and flight.session.counts.rejected == 1
    np.testing.assert_allclose(flight.session.planner.target, GOAL)
    level, message, counts = flight.session.goals_report()
    assert level is Level.WARN and counts['rejected'] == 1 and words in message
    # the motion goes on: one more tick moves on along the plan at full speed
    assert np.linalg.norm(flight.tick().position - before) == pytest.approx(V_MAX * PERIOD)


def test_a_plant_that_stops_following_aborts_the_goal_and_holds_at_the_carrier():
    flight = Flight()
    assert flight.session.safety_state('following', 'sim_plant: safety', 'ok') == [
        Log('info', 'the plant follows commands: the reference starts at the carrier')]
    flight.goal(GOAL)
    flight.fly(1.0)
    flight.plant = 'stuck'
    flight.carrier = flight.references[-1].position + [0.02, 0.0, 0.0]  # stopped 2 cm off
    outs = flight.take(flight.session.safety_state('stopping', 'sim_plant: safety',
                                                   'braking'))
    assert flight.state is GoalState.ABORTED
    assert outs[-1].message == 'aborted: sim_plant does not follow commands: braking'
    for _ in range(10):
        ref = flight.tick()
        np.testing.assert_allclose(ref.position, flight.carrier, atol=1e-12)
        np.testing.assert_allclose(ref.velocity, 0.0, atol=1e-12)
    outs = flight.goal(START)
    assert outs[-1].message == 'rejected: the plant does not follow commands (stopping: braking)'
    flight.session.safety_state('following', 'sim_plant: safety', 'ok')
    flight.plant = 'follow'
    here = flight.carrier.copy()
    flight.goal(START)
    assert flight.state is GoalState.ACCEPTED
    assert np.linalg.norm(flight.tick().position - here) < 1e-5  # it starts at the carrier


def test_a_stall_pauses_the_plan_and_it_resumes():
    flight = Flight(realtime=True)
    flight.goal(GOAL)
    flight.fly(1.0)
    flight.plant = 'silent'  # carrier_position stops coming
    last = flight.carrier.copy()
    flight.fly(0.3)
    frozen = flight.references[-1].position
    # the plan went on for at most STATE_LEAD (5) periods past the newest state, then waited
    ahead = np.linalg.norm(frozen - last)
    assert ahead == pytest.approx(5 * V_MAX * PERIOD, abs=1e-9)  # 3.0 mm
    assert flight.session.stalled_since is not None and flight.session.counts.stalls == 1
    assert flight.state is GoalState.ACCEPTED
    flight.plant = 'follow'
    flight.take(flight.session.position_arrived())  # the state returns, 3 mm behind
    flight.tick()
    assert flight.session.stalled_since is None
    resumed = flight.logs()[-1].text
    assert resumed.startswith('stalled 0.3') and '(3.0 mm from the carrier)' in resumed
    assert np.linalg.norm(flight.references[-1].position - frozen) == pytest.approx(
        V_MAX * PERIOD, abs=1e-9)  # on from where it waited, one step
    flight.fly(5.0, until=lambda: flight.state is GoalState.REACHED)
    assert flight.state is GoalState.REACHED


def test_after_a_stall_with_the_carrier_moved_away_the_plan_restarts_at_it():
    flight = Flight(realtime=True)
    flight.goal(GOAL)
    flight.fly(1.0)
    flight.plant = 'silent'
    flight.fly(0.3)
    flight.carrier = flight.carrier + [0.0, 0.0, -0.1]  # pushed 10 cm down meanwhile
    flight.plant = 'follow'
    flight.take(flight.session.position_arrived())
    moved = flight.carrier.copy()
    ref = flight.tick()
    warning = flight.logs()[-1]
    assert warning.level == 'warning' and 'the plan restarts from' in warning.text
    assert warning.text.endswith(' to [1.2, 0.9, -0.9]')
    assert np.linalg.norm(ref.position - moved) < A_MAX * PERIOD ** 2  # at the carrier
    np.testing.assert_allclose(flight.session.planner.target, GOAL)
    flight.fly(6.0, until=lambda: flight.state is GoalState.REACHED)
    assert flight.state is GoalState.REACHED


def test_left_behind_the_plan_restarts_at_the_carrier_without_a_jump():
    """A dead controller: the carrier stays at START while the reference runs off. Once the
    reference is more than replan_error (5 cm) from a carrier that stands, the plan restarts
    where the carrier is, towards the same goal: the reference lands on the carrier at rest
    and, with the controller back, flies to the goal within the limits."""
    flight = Flight()
    flight.goal(GOAL)
    flight.plant = 'stuck'
    flight.fly(2.0, until=lambda: flight.session.counts.replans == 1)
    before, after = flight.references[-2], flight.references[-1]
    # the first tick with the reference more than 5 cm ahead (0.26 s in: 0.18 s accelerating,
    # then 0.3 m/s) at which the carrier's speed over a 0.05-0.1 s window says it stands
    assert len(flight.references) * PERIOD == pytest.approx(0.26, abs=PERIOD / 2)
    assert np.linalg.norm(before.position - START) == pytest.approx(0.0504, abs=1e-4)
    # the restarted reference is on the carrier, one tick from rest along the trapezoid:
    # a dt^2 / 2 = 3.3 um from it (from 50.4 mm the tick before), at a dt = 3.3 mm/s
    gap = np.linalg.norm(after.position - START)
    assert gap == pytest.approx(0.5 * A_MAX * PERIOD ** 2, rel=1e-6), gap
    assert np.linalg.norm(after.velocity) == pytest.approx(A_MAX * PERIOD, rel=1e-6)
    assert flight.state is GoalState.ACCEPTED
    np.testing.assert_allclose(flight.session.planner.target, GOAL)
    warning = flight.logs()[-1]
    assert warning.throttle == 1.0 and warning.text.startswith('reference 0.05')
    assert warning.text.endswith('restarting the plan from [1.8, 0.3, -0.3] to '
                                 '[1.2, 0.9, -0.9]')
    flight.plant = 'follow'  # the controller is back
    restarted = len(flight.references)
    flown = flight.fly(6.0, until=lambda: flight.state is GoalState.REACHED)
    # the whole move again, from the carrier (3.644 s, less the restart tick: 3.642 s)
    assert flown == pytest.approx(_trapezoid_duration(np.linalg.norm(GOAL - START)) - PERIOD,
                                  abs=PERIOD)
    refs = flight.references[restarted - 1:]
    steps = np.linalg.norm(np.diff([r.position for r in refs], axis=0), axis=1)
    assert steps.max() <= V_MAX * PERIOD * (1 + 1e-9)  # 0.6 mm a tick at most: no jump
    assert flight.session.counts.replans == 1
    np.testing.assert_allclose(flight.carrier, GOAL, atol=1e-9)


def test_stop_brakes_to_stopping_then_stopped_and_holds():
    flight = Flight()
    flight.goal(GOAL)
    flight.fly(1.0)
    speed = np.linalg.norm(flight.references[-1].velocity)
    assert speed == pytest.approx(V_MAX)
    success, message, outs = flight.session.stop()
    flight.take(outs)
    braking = V_MAX / A_MAX  # 0.180 s
    assert success and message == f'stopping within the limits in {braking:.3f} s, then holding'
    assert flight.state is GoalState.STOPPING
    assert isinstance(outs[-1], PlannedPath)
    n = len(flight.references)
    flown = flight.fly(1.0, until=lambda: flight.state is GoalState.STOPPED)
    assert flown == pytest.approx(braking, abs=PERIOD + 1e-9)
    accels = [np.linalg.norm(r.acceleration) for r in flight.references[n:]]
    assert max(accels) <= A_MAX * (1 + 1e-9)
    stop_point = flight.references[-1].position
    assert flight.statuses()[-1].message == f'stopped at {np.round(stop_point, 4).tolist()}'
    # braked from 0.3 m/s at 1.668 m/s^2: v^2 / (2 a) = 27 mm past the point of the stop
    flight.fly(0.1)
    np.testing.assert_allclose(flight.references[-1].position, stop_point, atol=1e-12)
    assert np.linalg.norm(stop_point - GOAL) > 0.1


def test_a_new_goal_supersedes_the_one_under_way_without_a_jump():
    flight = Flight()
    flight.goal(GOAL)
    flight.fly(1.0)
    other = np.array([1.5, 0.6, -0.6])
    outs = flight.goal(other, stamp=5.0)
    status = [o for o in outs if isinstance(o, Status)][-1]
    assert status.message == 'moving to [1.5, 0.6, -0.6]' and status.values()['x'] == 1.5
    assert flight.state is GoalState.ACCEPTED and flight.session.counts.accepted == 2
    flight.fly(5.0, until=lambda: flight.state is GoalState.REACHED)
    np.testing.assert_allclose(flight.carrier, other, atol=1e-9)
    velocities = np.array([r.velocity for r in flight.references])
    assert np.linalg.norm(np.diff(velocities, axis=0), axis=1).max() <= \
        A_MAX * PERIOD * (1 + 1e-6)  # the velocity never jumps


def test_cmd_vel_supersedes_a_goal_and_a_goal_supersedes_teleop():
    flight = Flight()
    flight.goal(GOAL)
    flight.fly(0.5)
    outs = flight.take(flight.session.cmd_vel(np.array([0.1, 0.0, 0.0]), 'world'))
    assert outs[-1].message == 'teleop: cmd_vel drives the carrier (the goal under way is ' \
                               'superseded)'
    assert flight.state is GoalState.TELEOP
    flight.fly(0.1)
    outs = flight.goal(GOAL)
    assert [o for o in outs if isinstance(o, Status)][-1].message == \
        'moving to [1.2, 0.9, -0.9] (teleop superseded)'
    refused = flight.take(flight.session.cmd_vel(np.array([0.1, 0.0, 0.0]), 'map'))
    assert refused[-1].text == "cmd_vel refused, nothing changed: frame_id 'map' (cmd_vel is " \
                               "taken in 'world' only)"
    assert flight.state is GoalState.ACCEPTED


def test_a_goal_still_being_planned_is_superseded_by_a_later_stop():
    flight = Flight()
    (job,) = flight.session.goal(GoalCommand(GOAL, 'world', 3 * NS))  # not run yet
    assert isinstance(job, PlanJob)
    flight.session.stop()
    (log,) = job.run()
    assert log.text == 'goal [1.2, 0.9, -0.9] superseded by a later command before it was ' \
                       'planned'
    assert flight.session.planner.target is None or not np.allclose(
        flight.session.planner.target, GOAL)
    assert flight.session.counts.accepted == 0


def test_under_sim_time_a_command_waits_for_its_stamp_plus_command_delay():
    flight = Flight(Settings(command_delay=0.05))
    flight.tick()
    now = flight.t
    assert flight.session.schedule(now - NS // 1000, 'goal')  # stamped 1 ms ago: held
    assert flight.session.scheduled == 1
    due = now - NS // 1000 + NS // 20  # its stamp plus 0.05 s
    assert flight.session.clock_sample(due - NS // 1000) == []
    assert flight.session.clock_sample(due) == ['goal']
    assert flight.session.clock_sample(now) is None  # a re-sent instant is no tick
    assert not flight.session.schedule(now - NS // 5, 'late')  # 0.2 s old: take it now
    assert flight.session.counts.late_commands == 1


def test_a_moving_carrier_is_not_left_behind_and_restarts_are_held_off_0_2_s():
    from ccpr_ros.core.motion.goal_session import LeftBehindCheck
    check, ms = LeftBehindCheck(), NS // 1000
    reference = START + [0.1, 0.0, 0.0]  # 10 cm ahead (replan_error 5 cm)
    # a carrier catching up at 0.2 m/s (over 0.25 x 0.3 m/s): driven, not left behind
    assert check.check(0, START, reference, 0.05, V_MAX) is None  # no speed yet
    moved = START + [0.2 * 0.06, 0.0, 0.0]
    assert check.check(60 * ms, moved, reference, 0.05, V_MAX) is None
    # standing (0.01 m/s over the next 60 ms): left behind, by the reference's distance
    check.forget_speed()
    assert check.check(200 * ms, moved, reference, 0.05, V_MAX) is None
    error = check.check(260 * ms, moved + [0.0006, 0.0, 0.0], reference, 0.05, V_MAX)
    assert error == pytest.approx(0.1 - 0.012 - 0.0006, abs=1e-12)
    assert check.holding_off(260 * ms + 199 * ms) and not check.holding_off(260 * ms + 200 * ms)


def _circle_path(n: int) -> np.ndarray:
    """``n`` waypoints around the middle of the box (r 0.25 m, 50 a turn)."""
    angles = np.arange(n) * 2 * np.pi / 50
    return np.array([1.5, 0.6, -0.6]) + 0.25 * np.c_[np.cos(angles), np.sin(angles),
                                                      np.zeros(n)]


def test_a_path_longer_than_max_path_waypoints_is_refused_naming_both_and_nothing_changes():
    limit = RIG.trajectory.max_path_waypoints
    assert limit == 1000
    flight = Flight()
    flight.goal(GOAL)
    flight.fly(0.2)
    before = flight.session.planner.target.copy()
    points = _circle_path(limit + 1)
    outs = flight.take(flight.session.path(points, [''] * len(points), 'world', 0))
    assert not any(isinstance(o, PlanJob) for o in outs)  # refused before anything is checked
    (status,) = [o for o in outs if isinstance(o, Status)]
    assert status.message == ('rejected carrier_path: it has 1001 waypoints, more than '
                              'trajectory.max_path_waypoints (1000)')
    assert flight.state is GoalState.ACCEPTED and flight.session.counts.rejected == 1
    np.testing.assert_array_equal(flight.session.planner.target, before)
    points = _circle_path(limit)  # the maximum is taken
    flight.take(flight.session.path(points, [''] * len(points), 'world', 0))
    assert flight.state is GoalState.ACCEPTED and flight.session.planner.path is not None


def test_checking_a_path_of_max_path_waypoints_does_not_starve_the_loop():
    """Real threads: a loop thread ticks the session every 2 ms (500 Hz) while the planning
    thread checks and plans a path of ``max_path_waypoints``; the loop keeps most of the rate
    it had just before (doc/motion.md, "Paths": the figures)."""
    import threading
    import time
    carrier = START.copy()
    session = GoalSession(RIG, Settings(rope_check=True), realtime=True,
                          measured=lambda: carrier, clock=time.monotonic_ns)
    session.warm_up()
    session.position_arrived()
    points = _circle_path(RIG.trajectory.max_path_waypoints)
    (job,) = session.path(points, [''] * len(points), 'world', 0)
    ticks, done = [], threading.Event()

    def loop() -> None:
        deadline = time.monotonic()
        while not done.is_set():
            deadline += PERIOD
            time.sleep(max(deadline - time.monotonic(), 0.0))
            session.tick()
            session.position_arrived()
            ticks.append(time.monotonic())

    thread = threading.Thread(target=loop)
    thread.start()
    time.sleep(0.1)
    before = time.monotonic()
    time.sleep(0.5)  # the loop's own rate on this host now, nothing else in this process
    t0 = time.monotonic()
    outs = job.run()
    t1 = time.monotonic()
    done.set()
    thread.join()
    assert any(isinstance(o, Status) and o.message.startswith('following a path of 1000')
               for o in outs), outs
    idle = sum(before <= t < t0 for t in ticks) / (t0 - before)
    during = np.array([t for t in ticks if t0 <= t <= t1])
    rate = len(during) / (t1 - t0)
    gap = np.diff(during).max() if len(during) > 1 else t1 - t0
    print(f'checked and planned 1000 waypoints in {t1 - t0:.3f} s: the loop ticked at '
          f'{rate:.0f} Hz (before: {idle:.0f} Hz), longest gap {gap * 1e3:.1f} ms')
    # against its own rate just before, so that a loaded host does not decide it
    assert rate > 0.6 * idle, f'{rate:.0f} Hz while checking, {idle:.0f} Hz before'


def _circling_subject(t: float) -> np.ndarray:
    """A subject circling at 0.25 m/s on a 0.25 m circle around the middle of the box."""
    return np.array([1.5, 0.6, -0.6]) + 0.25 * np.array([np.cos(t), np.sin(t), 0.0])


def _track_circling(delivery: str, seconds: float, settled: float) -> tuple[Flight, np.ndarray]:
    """Stream the circling subject at 20 Hz, each goal stamped with its instant, delivered
    ``even`` (each at its stamp), in ``bursts`` (the newest two every 0.3 s, the rest lost) or
    as a 5 s ``backlog`` (the first 5 s of goals all at once at 5 s, then each at its stamp);
    the reference's distance from the subject [m] at every tick after ``settled`` seconds."""
    flight = Flight(start=_circling_subject(0.0))
    t0, sent, gaps = flight.t / NS, 0, []
    for i in range(1, int(round(seconds / PERIOD)) + 1):
        t = i * PERIOD
        if delivery == 'bursts':
            due = [round(t / 0.05) - 1, round(t / 0.05)] if i % 150 == 0 else []
        else:
            due = []
            while sent * 0.05 <= t - PERIOD + 1e-9 and (delivery == 'even' or t > 5.0):
                due.append(sent)
                sent += 1
        for k in due:
            flight.goal(_circling_subject(k * 0.05), stamp=t0 + k * 0.05)
        ref = flight.tick()
        if t > settled:
            gaps.append(np.linalg.norm(ref.position - _circling_subject(t)))
    return flight, np.array(gaps)


@pytest.mark.parametrize('delivery, seconds, settled, p95', [
    ('even', 3.0, 1.5, 0.5e-3), ('bursts', 8.0, 6.0, 6e-3), ('backlog', 17.0, 15.0, 0.5e-3)])
def test_a_stamped_stream_is_tracked_however_its_goals_arrive(delivery, seconds, settled, p95):
    """Stream and velocity are decided by the stamps: evenly, in bursts of two every 0.3 s or
    after a 5 s backlog, every goal after the first is tracked as the stream (no 'accepted'
    point goal), and once the carrier has caught up (at v_max - 0.25 m/s) the reference is
    within the tracking figures of doc/motion.md; the backlog's stale goals are dropped and
    counted."""
    flight, gaps = _track_circling(delivery, seconds, settled)
    print(f'{delivery}: p50 {np.percentile(gaps, 50) * 1e3:.2f} mm, p95 '
          f'{np.percentile(gaps, 95) * 1e3:.2f} mm, max {gaps.max() * 1e3:.2f} mm')
    assert np.percentile(gaps, 95) < p95, f'p95 {np.percentile(gaps, 95) * 1e3:.2f} mm'
    points = [o.text for o in flight.logs() if ' accepted: ' in o.text]
    assert len(points) == (2 if delivery == 'backlog' else 1), points  # each stream's first
    assert flight.session.planner.subject.moving
    stale = flight.session.counts.stale_goals
    assert stale == (79 if delivery == 'backlog' else 0)  # stamped over 1 s before 5 s
    assert flight.session.goals_report()[2]['stale goals dropped'] == stale
