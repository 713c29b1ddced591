# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Paths through waypoints (core/motion/paths.py) and presets in config, headless."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccpr_ros.core.rig.config import ConfigError, load_rig
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError

RIG = load_rig()
DT = RIG.control.period
LIM = RIG.trajectory
SQUARE = [[1.2, 0.4, -0.6], [1.8, 0.4, -0.6], [1.8, 0.8, -0.6], [1.2, 0.8, -0.6]]
ZIGZAG = [[0.9, 0.6, -0.6], [1.3, 0.5, -0.6], [1.7, 0.6, -0.6], [2.1, 0.5, -0.6]]  # 28 deg turns


def fly(planner, seconds):
    states = [planner.update() for _ in range(int(round(seconds / DT)))]
    return (np.array([s.position for s in states]), np.array([s.velocity for s in states]),
            np.array([s.acceleration for s in states]))


def distance_to_polyline(p, points):
    best = np.full(len(p), np.inf)
    for a, b in zip(points[:-1], points[1:]):
        d = b - a
        s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + s[:, None] * d), axis=1))
    return best


@pytest.mark.parametrize('jerk', [0.0, 20.0])
@pytest.mark.parametrize('name, points, corner_speed, time_ratio', [
    ('square', SQUARE, 0.0, 1.0), ('zigzag', ZIGZAG, 0.2, 0.9)])
def test_a_path_is_flown_through_without_stopping_within_the_limits(
        jerk, name, points, corner_speed, time_ratio):
    """Blended: never at rest before the last waypoint; at right angles the fastest re-plan
    nearly stops in the corner, at 28 degrees it keeps more than half the speed."""
    # at the paper's path speed (not the config's, which may change) the zigzag takes 0.82-0.88
    # of the stop-and-go time (jerk 20 / unlimited); at 0.3 m/s the stops cost too little to
    # tell apart from the blend
    limits = dataclasses.replace(LIM, max_speed=0.417, max_jerk=jerk)
    SQUARE = points  # noqa: N806 (the waypoints of this case)
    first = np.array(SQUARE[1]) - SQUARE[0]
    start = SQUARE[0] - 0.3 * first / np.linalg.norm(first)  # in line with the first leg
    planner = OnlinePlanner(DT, limits, start)
    planner.follow_path(SQUARE, blend=0.05)
    p, v, a = fly(planner, 12.0)
    assert planner.done
    np.testing.assert_array_equal(p[-1], SQUARE[-1])
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= limits.max_speed * (1 + 1e-6)
    assert np.linalg.norm(a, axis=1).max() <= limits.max_acceleration * (1 + 1e-6)
    last = np.nonzero(speed > 0)[0][-1]
    fast = np.nonzero(speed > 0.2)[0]
    # once up to speed, never at rest (square) or slower than 0.2 m/s (zigzag) until the
    # braking for the last waypoint
    assert speed[fast[0]:fast[-1]].min() > corner_speed
    # each corner passed within the blend radius, the legs followed closely
    for corner in SQUARE[1:-1]:
        assert np.linalg.norm(p - corner, axis=1).min() <= 0.05 + 1e-6
    assert distance_to_polyline(p, np.array([start] + SQUARE)).max() <= 0.05
    # faster than stopping at each waypoint (three rest-to-rest moves plus the first)
    stop_and_go = OnlinePlanner(DT, limits, start)
    total = 0.0
    for point in SQUARE:
        total += stop_and_go.set_target(point)
        fly(stop_and_go, total - stop_and_go.clock + DT)
    assert last * DT < time_ratio * total


@pytest.mark.parametrize('mode', ['loop', 'ping-pong'])
def test_loop_and_ping_pong_go_on(mode):
    planner = OnlinePlanner(DT, LIM, SQUARE[0])
    planner.follow_path(SQUARE, mode=mode)
    p, v, _ = fly(planner, 20.0)
    assert not planner.done and planner.path is not None
    visits = [np.linalg.norm(p - corner, axis=1) <= 0.05 for corner in SQUARE]
    assert all(v.any() for v in visits)
    if mode == 'loop':
        assert planner.path.laps >= 2
    # a goal ends it
    planner.set_target([1.5, 0.6, -0.6])
    assert planner.path is None
    fly(planner, 5.0)
    assert planner.done


def test_bad_paths_are_refused_and_change_nothing():
    planner = OnlinePlanner(DT, LIM, SQUARE[0])
    for bad, match in (([], 'at least one'), ([[0, 0]], 'list of'),
                       ([[1, 1, float('nan')]], 'finite')):
        with pytest.raises(TrajectoryError, match=match):
            planner.follow_path(bad)
    with pytest.raises(TrajectoryError, match='mode'):
        planner.follow_path(SQUARE, mode='circle')
    assert planner.done and planner.path is None


def test_presets_are_read_typed_and_checked(tmp_path):
    assert set(RIG.presets) >= {'paper_start', 'paper_end', 'centre'}
    np.testing.assert_array_equal(RIG.presets['paper_end'], [1.2, 0.9, -0.9])
    text = (tmp_path / 'c.yaml')
    source = open(__import__('ccpr_ros.core.rig.config', fromlist=['x']).default_config_path()).read()
    text.write_text(source.replace('centre: [1.5, 0.6, -0.6]', 'centre: [1.5, 0.6, 0.5]'))
    with pytest.raises(ConfigError, match=r'presets.centre = \[1.5, 0.6, 0.5\] is outside'):
        load_rig(text)
    text.write_text(source.replace('centre: [1.5, 0.6, -0.6]', 'centre: [1.5, 0.6]'))
    with pytest.raises(ConfigError, match='presets.centre must have 3 elements'):
        load_rig(text)


def test_ccpr_goto_takes_a_preset_or_a_point(capsys):
    from ccpr_ros.tools.goto import goal_point, main
    np.testing.assert_array_equal(goal_point((None, None, None), 'paper_end', None),
                                  [1.2, 0.9, -0.9])
    np.testing.assert_array_equal(goal_point((1.0, 0.5, -0.5), None, None), [1.0, 0.5, -0.5])
    with pytest.raises(ConfigError, match="no preset 'nope'.*centre, paper_end, paper_start"):
        goal_point((None, None, None), 'nope', None)
    with pytest.raises(ConfigError, match='not both'):
        goal_point((1.0, 0.5, -0.5), 'centre', None)
    assert main(['--preset', 'nope']) == 2
    assert "ccpr_goto: error: no preset 'nope'" in capsys.readouterr().err
    assert main(['1.0', '0.5']) == 2
