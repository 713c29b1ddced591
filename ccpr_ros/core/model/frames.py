# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Frames of the rig for TF, and look-at: pan and tilt that aim the camera at a subject.

Frames (REP-103, x forward, z up):

* ``world``: the rig's fixed frame;
* ``carrier``: at the carrier, axes parallel to ``world`` (the model's carrier is a point mass
  hung from four ropes: it translates, it does not turn);
* ``camera_mount``: the pan-tilt head's base, fixed on the carrier (``camera.mount``: x, y, z,
  roll, pitch, yaw; a static transform);
* ``camera`` (``camera.frame``): the camera, x along its line of sight, turned from the mount
  by ``Rz(pan) Ry(tilt)``: pan about the mount's z, then tilt about the panned y, so a positive
  tilt looks down.

:func:`look_at` inverts that: the line of sight ``d`` to the subject, expressed in the mount
frame, gives ``pan = atan2(d_y, d_x)`` and ``tilt = atan2(-d_z, sqrt(d_x^2 + d_y^2))``, then
both are clipped to the head's limits (``camera.pan_limits``, ``camera.tilt_limits``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ccpr_ros.core.rig.config import Rig

CARRIER_FRAME = 'carrier'
MOUNT_FRAME = 'camera_mount'
PAN_JOINT, TILT_JOINT = 'camera_pan', 'camera_tilt'


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (3, 3), the fixed-axis roll-pitch-yaw of REP-103."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` (w >= 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i], q[j], q[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def head_rotation(pan: float, tilt: float) -> np.ndarray:
    """The camera's orientation in the mount frame, ``Rz(pan) Ry(tilt)`` (module docstring)."""
    return rotation_rpy(0.0, tilt, pan)


@dataclasses.dataclass(frozen=True)
class Transform:
    """A TF transform: ``child`` in ``parent``, translation [m] and quaternion [x, y, z, w]."""

    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray


def carrier_transform(position, rig: Rig) -> Transform:
    """``world -> carrier``: the carrier's position, no rotation."""
    return Transform(rig.world_frame, CARRIER_FRAME, np.asarray(position, dtype=float).copy(),
                     np.array([0.0, 0.0, 0.0, 1.0]))


def mount_transform(rig: Rig) -> Transform:
    """``carrier -> camera_mount``: the static mount of the head (``camera.mount``)."""
    x, y, z, roll, pitch, yaw = rig.camera.mount
    return Transform(CARRIER_FRAME, MOUNT_FRAME, np.array([x, y, z]),
                     quaternion(rotation_rpy(roll, pitch, yaw)))


def camera_transform(pan: float, tilt: float, rig: Rig) -> Transform:
    """``camera_mount -> camera``: the head turned by ``pan`` and ``tilt``."""
    return Transform(MOUNT_FRAME, rig.camera.frame, np.zeros(3),
                     quaternion(head_rotation(pan, tilt)))


@dataclasses.dataclass(frozen=True)
class Aim:
    """Pan and tilt [rad] that aim the camera; ``clipped`` when a head limit kept them from
    pointing at the subject exactly."""

    pan: float
    tilt: float
    clipped: bool


def look_at(carrier, subject, rig: Rig) -> Aim:
    """Pan and tilt that aim the camera at ``subject`` (3,) [m, world] from a carrier at
    ``carrier`` (3,) (module docstring). A subject at the mount itself keeps pan = tilt = 0."""
    x, y, z, roll, pitch, yaw = rig.camera.mount
    base = np.asarray(carrier, dtype=float) + [x, y, z]
    d = rotation_rpy(roll, pitch, yaw).T @ (np.asarray(subject, dtype=float) - base)
    if not np.any(d):
        return Aim(0.0, 0.0, False)
    pan = math.atan2(d[1], d[0])
    tilt = math.atan2(-d[2], math.hypot(d[0], d[1]))
    lo, hi = rig.camera.pan_limits
    clipped_pan = min(max(pan, lo), hi)
    lo, hi = rig.camera.tilt_limits
    clipped_tilt = min(max(tilt, lo), hi)
    return Aim(clipped_pan, clipped_tilt, clipped_pan != pan or clipped_tilt != tilt)


__all__ = ['Aim', 'camera_transform', 'CARRIER_FRAME', 'carrier_transform', 'head_rotation',
           'look_at', 'MOUNT_FRAME', 'mount_transform', 'PAN_JOINT', 'quaternion',
           'rotation_rpy', 'TILT_JOINT', 'Transform']
