# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The homing store: winch offsets that make the drives' encoder angles absolute.

Offsets from ``~/set_home`` are kept in a small YAML file so a restart of the driver keeps them
(the drives' position counters keep counting while the driver is down). A drive with an
incremental encoder that power-cycles loses its count, and the rig must be homed again
(``can.homing.encoder``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.errors import CcprError, ConfigError
from ccpr_ros.core.rig.files import load_yaml_file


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


class Home:
    """The winch offsets in force (``None``: not homed), and why there are none.

    :param settings: the CAN settings (``can.homing``: file, position, tolerance, encoder).
    """

    def __init__(self, settings, rig: Rig) -> None:
        self.settings = settings
        self.rig = rig
        self.message = ''  # why the winches are not homed, if there is more to say
        self.offsets: np.ndarray | None = None
        try:
            self.offsets = load_home(settings.home_file, tuple(settings.node_ids))
        except ConfigError as exc:
            self.message = str(exc)

    def set(self, theta_raw: np.ndarray, carrier: np.ndarray | None) -> tuple[bool, str]:
        """``~/set_home`` with the winches at ``theta_raw`` [rad]; ``carrier``: where the
        offsets in force put the carrier [m] (``None`` if not homed). Refused when a saved home
        puts it farther than ``can.homing.tolerance`` from the homing position (a wrong place,
        or a slipped rope): the message says where it seems to be and how to home anyway."""
        settings = self.settings
        file, position = settings.home_file, settings.home_position
        if carrier is not None and file.is_file():
            gap = float(np.linalg.norm(carrier - position))
            if gap > settings.home_tolerance:
                return False, (
                    f'cannot set home: the saved home puts the carrier at '
                    f'{np.round(carrier, 3).tolist()} m, {gap:.3f} m from can.homing.position '
                    f'{position.tolist()} m (more than can.homing.tolerance = '
                    f'{settings.home_tolerance:g} m). Move the carrier to the homing position, '
                    f'or, if the carrier is there and the saved home is wrong, delete '
                    f'{file} and call ~/set_home again')
        try:
            offsets = home_offsets(theta_raw, position, self.rig)
            save_home(file, offsets, position, tuple(settings.node_ids))
        except (CcprError, OSError) as exc:
            return False, f'cannot set home: {exc}'
        self.offsets = offsets
        self.message = ''
        return True, (f'home set at {position.tolist()} m; offsets '
                      f'{np.round(offsets, 4).tolist()} rad saved to {file}')

    def lost(self, who: str) -> str:
        """A drive power-cycled: with incremental encoders the home is gone (and its file, so
        that a restart does not take it for good). What to add to the trip's detail."""
        if self.settings.absolute_encoders or self.offsets is None:
            return ''
        self.offsets = None
        self.message = f'{who} power-cycled and its incremental encoder lost the position: ' \
            f'home again'
        try:
            self.settings.home_file.unlink()
        except OSError:
            pass
        return '; its position was lost (incremental encoder): home again'
