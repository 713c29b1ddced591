# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""core/model/region.py: one region type for the goal workspace and the safety envelope."""

import dataclasses

import numpy as np
import pytest

from ccpr_ros.core.model.region import Region
from ccpr_ros.core.rig.config import load_rig

RIG = load_rig()
LAMP = dataclasses.replace(RIG, safety=dataclasses.replace(
    RIG.safety, keep_out=(((1.3, 0.5, -0.7), (1.7, 0.7, -0.4)),)))


@pytest.mark.parametrize('rig', [RIG, LAMP], ids=['shipped', 'keep-out'])
def test_vectorised_membership_agrees_with_the_named_violation(rig):
    points = np.random.default_rng(3).uniform([-0.2, -0.2, -1.4], [3.2, 1.4, 0.2], (4000, 3))
    for region in (Region.goal_workspace(rig), Region.envelope(rig), Region.envelope(rig, 0.02)):
        inside = region.contains(points)
        named = np.array([region.violation(p.tolist()) is None for p in points])
        assert np.array_equal(inside, named)
        assert 0.2 < inside.mean() < 0.9  # the sample straddles the walls


@pytest.mark.parametrize('rig', [RIG, LAMP], ids=['shipped', 'keep-out'])
def test_the_goal_workspace_lies_inside_the_envelope(rig):
    points = np.random.default_rng(4).uniform([0, 0, -1.2], [3.0, 1.2, 0.0], (20000, 3))
    goals = points[Region.goal_workspace(rig).contains(points)]
    assert len(goals) > 5000
    assert Region.envelope(rig).contains(goals).all()


def test_a_violation_names_the_limit_and_its_value():
    envelope = Region.envelope(LAMP)
    assert envelope.violation([1.5, 0.6, -0.6]) is not None  # inside the lamp's box
    assert 'keep-out box 0' in envelope.violation([1.5, 0.6, -0.6])
    assert 'x = 3.0500 m is outside the envelope' in envelope.violation([3.05, 0.6, -0.6])
    near_anchor = envelope.violation([0.05, 0.05, -0.05])  # 0.087 m from anchor 4
    assert 'anchor of cable_4' in near_anchor and 'safety.anchor_clearance' in near_anchor
    assert 'outside the goal workspace' in Region.goal_workspace(RIG).violation([1.5, 0.6, 0.0])
    assert 'not finite' in envelope.violation([float('nan'), 0.6, -0.6])


def test_a_path_that_crosses_a_keep_out_box_is_refused_though_both_ends_are_free():
    envelope = Region.envelope(LAMP)
    start, end = [1.0, 0.6, -0.55], [2.0, 0.6, -0.55]
    assert envelope.violation(start) is None and envelope.violation(end) is None
    assert 'cross keep-out box 0' in envelope.path_violation(start, end)
    assert envelope.path_violation(start, [1.0, 0.6, -0.9]) is None


def test_growing_the_envelope_moves_every_wall_out_by_the_same_amount():
    base, grown = Region.envelope(RIG), Region.envelope(RIG, 0.03)
    assert np.allclose(np.subtract(base.low, grown.low), 0.03)
    assert np.allclose(np.subtract(grown.high, base.high), 0.03)
    assert grown.clearance == pytest.approx(base.clearance - 0.03)
