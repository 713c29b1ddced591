# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Frames and look-at (core/model/frames.py) against geometry: the camera's line of sight, built
from the TF transforms alone, must pass through the subject."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccpr_ros.core.model import frames
from ccpr_ros.core.rig.config import load_rig

RIG = load_rig()


def rotation_of(q):
    """Rotation matrix of a quaternion [x, y, z, w] (the textbook formula)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def camera_in_world(carrier, aim, rig):
    """Chain world -> carrier -> camera_mount -> camera from the transforms."""
    position, rotation = np.zeros(3), np.eye(3)
    for t in (frames.carrier_transform(carrier, rig), frames.mount_transform(rig),
              frames.camera_transform(aim.pan, aim.tilt, rig)):
        position = position + rotation @ t.translation
        rotation = rotation @ rotation_of(t.rotation)
    return position, rotation


@pytest.mark.parametrize('mount', [[0.0, 0.0, -0.05, 0.0, 0.0, 0.0],
                                   [0.02, -0.01, -0.08, 0.1, -0.2, 0.7]])
def test_the_line_of_sight_passes_through_the_subject(mount):
    rig = RIG.replace({'camera.mount': mount, 'camera.tilt_limits': [-math.pi, math.pi]})
    rng = np.random.default_rng(0)
    for _ in range(500):
        carrier = rng.uniform([0.1, 0.1, -1.1], [2.9, 1.1, -0.1])
        subject = rng.uniform([-1.0, -1.0, -3.0], [4.0, 2.0, 0.0])
        aim = frames.look_at(carrier, subject, rig)
        position, rotation = camera_in_world(carrier, aim, rig)
        sight = rotation[:, 0]  # the camera's x axis
        to_subject = (subject - position) / np.linalg.norm(subject - position)
        assert not aim.clipped
        angle = math.atan2(np.linalg.norm(np.cross(sight, to_subject)), sight @ to_subject)
        assert angle < 1e-9
        # the camera does not roll: its y axis stays level in the mount frame
        mount_rotation = frames.rotation_rpy(*mount[3:])
        assert abs((mount_rotation.T @ rotation[:, 1])[2]) < 1e-12


def test_angles_and_limits():
    carrier = np.array([1.5, 0.6, -0.5])
    below = carrier + [0.0, 0.0, -0.05] + [1.0, 1.0, -math.sqrt(2.0)]  # 45 deg left, 45 down
    aim = frames.look_at(carrier, below, RIG)
    assert aim.pan == pytest.approx(math.pi / 4) and aim.tilt == pytest.approx(math.pi / 4)
    above = carrier + [1.0, 0.0, 5.0]  # steeply up: beyond the 30 deg tilt limit
    aim = frames.look_at(carrier, above, RIG)
    assert aim.clipped and aim.tilt == pytest.approx(RIG.camera.tilt_limits[0])
    narrow = RIG.replace({'camera.pan_limits': [-1.0, 1.0]})
    aim = frames.look_at(carrier, carrier + [-1.0, 0.1, -1.0], narrow)
    assert aim.clipped and aim.pan == pytest.approx(1.0)


def test_quaternions_are_unit_and_match_the_rotation():
    rng = np.random.default_rng(1)
    for roll, pitch, yaw in rng.uniform(-math.pi, math.pi, (200, 3)):
        m = frames.rotation_rpy(roll, pitch, yaw)
        q = frames.quaternion(m)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0.0
        np.testing.assert_allclose(rotation_of(q), m, atol=1e-12)
