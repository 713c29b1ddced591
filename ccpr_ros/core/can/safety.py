# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Winch limits derived from the workspace, and the homing store.

A winch angle outside the range the workspace allows means a wrong home, a slipping rope or a
runaway; a winch faster than the trajectory limits allow (times a factor) means the same. Either
stops the rig. Offsets from ``~/set_home`` are kept in a small YAML file so a restart of the
driver keeps them (the drives' position counters keep counting while the driver is down; after a
drive power cycle the rig must be homed again).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

from ccpr_ros.core import kinematics
from ccpr_ros.core.config import Rig
from ccpr_ros.core.errors import ConfigError
from ccpr_ros.core.files import load_yaml_file


@dataclasses.dataclass(frozen=True)
class WinchLimits:
    """Per-winch bounds: angle ``[theta_min, theta_max]`` [rad] and ``|theta_dot| <= speed``."""

    theta_min: np.ndarray
    theta_max: np.ndarray
    speed: np.ndarray

    def violation(self, theta: np.ndarray | None, theta_dot: np.ndarray) -> tuple[int, str] | None:
        """First ``(winch index, reason)`` outside the limits, else ``None``.

        :param theta: winch angles [rad], or ``None`` before homing (speed check only).
        """
        for i in range(len(theta_dot)):
            if abs(theta_dot[i]) > self.speed[i]:
                return i, (f'winch speed {theta_dot[i]:+.3f} rad/s exceeds the limit '
                           f'{self.speed[i]:.3f} rad/s')
            if theta is not None and not self.theta_min[i] <= theta[i] <= self.theta_max[i]:
                return i, (f'winch angle {theta[i]:.3f} rad outside [{self.theta_min[i]:.3f}, '
                           f'{self.theta_max[i]:.3f}] rad allowed by the workspace')
        return None


def winch_limits(rig: Rig, length_margin: float, speed_factor: float) -> WinchLimits:
    """Limits from the workspace box (shrunk by ``workspace.margin``) and the path speed.

    The rope length from an anchor is a convex function of the carrier position, so over the
    box its maximum is at a corner and its minimum at the box point nearest the anchor (and never
    below ``workspace.anchor_clearance``). Lengths are widened by ``length_margin``.
    """
    m = rig.workspace_margin
    lows = np.array([m, m, -rig.box[2] + m])
    highs = np.array([rig.box[0] - m, rig.box[1] - m, -m])
    corners = np.array([[x, y, z] for x in (lows[0], highs[0]) for y in (lows[1], highs[1])
                        for z in (lows[2], highs[2])])
    longest = kinematics.rope_lengths(corners, rig.anchors).max(axis=0)
    nearest = np.clip(rig.anchors, lows, highs)
    shortest = np.maximum(np.linalg.norm(nearest - rig.anchors, axis=1), rig.anchor_clearance)
    r = rig.winch_radius
    speed = np.full(len(rig.joints), speed_factor * rig.trajectory.max_speed / r)
    return WinchLimits(theta_min=(shortest - length_margin) / r,
                       theta_max=(longest + length_margin) / r, speed=speed)


def home_offsets(raw_theta: np.ndarray, home_position: np.ndarray, rig: Rig) -> np.ndarray:
    """Offsets that make ``raw_theta + offset`` the absolute winch angles at ``home_position``.

    :raises WorkspaceError: if the home position is outside the workspace.
    """
    kinematics.check_workspace(home_position, rig)
    return kinematics.winch_angles(home_position, rig) - np.asarray(raw_theta, dtype=float)


def save_home(path: Path, offsets: np.ndarray, home_position: np.ndarray,
              node_ids: tuple[int, ...]) -> None:
    """Write the offsets file atomically (write a temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    document = {'offsets': [float(v) for v in offsets],
                'home_position': [float(v) for v in home_position],
                'node_ids': list(node_ids)}
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text('# ccpr_ros winch offsets [rad] written by ~/set_home\n'
                   + yaml.safe_dump(document))
    tmp.replace(path)


def load_home(path: Path, node_ids: tuple[int, ...]) -> np.ndarray | None:
    """Offsets from the file, or ``None`` if there is none.

    :raises ConfigError: if the file is unreadable or was written for other drives.
    """
    if not path.is_file():
        return None
    try:
        document = load_yaml_file(path, 'winch offsets file')
        offsets = np.array(document['offsets'], dtype=float)
        ids = tuple(document['node_ids'])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f'cannot read winch offsets from {path}: {exc}; delete it and '
                          f'call ~/set_home again') from exc
    if offsets.shape != (len(node_ids),) or not np.all(np.isfinite(offsets)):
        raise ConfigError(f'{path} holds {offsets.tolist()}, not {len(node_ids)} finite offsets')
    if ids != tuple(node_ids):
        raise ConfigError(f'{path} was written for drives {list(ids)}, not {list(node_ids)}; '
                          f'call ~/set_home again')
    return offsets
