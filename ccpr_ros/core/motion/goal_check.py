# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Whether a carrier goal may be accepted: frame, finiteness, workspace and static tensions.

The trajectory generator refuses a goal, and keeps its current motion, when this module gives a
reason. A goal is checked where the carrier would hang at rest, i.e. with the ropes carrying the
weight ``m g`` alone (no acceleration, no disturbance): a point where no tension distribution in
``[tension_min, tension_max]`` holds the carrier up cannot be a place to stop.
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.kinematics import workspace_violation
from ccpr_ros.core.model.statics import required_rope_force, tension_distribution


def goal_rejection(position: np.ndarray, frame_id: str, rig: Rig) -> str | None:
    """Say why a goal must be refused, or ``None`` if it is acceptable.

    :param position: goal carrier position [m], shape (3,).
    :param frame_id: frame the goal is expressed in; only ``rig.world_frame`` is accepted (the
        nodes do not use tf).
    :returns: a sentence naming the bad value and what would be valid, or ``None``.
    """
    if frame_id != rig.world_frame:
        return f'frame {frame_id!r} is not the world frame {rig.world_frame!r}'
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        return f'goal {p.tolist()} is not a finite 3-D point'
    reason = workspace_violation(p, rig)
    if reason is not None:
        return f'goal {p.tolist()} is outside the workspace: {reason}'
    weight = required_rope_force(np.zeros(3), np.zeros(3), rig)
    tensions = tension_distribution(p, weight, rig)
    if not tensions.feasible:
        return (f'goal {p.tolist()} has no feasible static tension distribution: the best '
                f'tensions {np.round(tensions.tensions, 1).tolist()} N break '
                f'[rope.tension_min, rope.tension_max] = '
                f'[{rig.rope.tension_min}, {rig.rope.tension_max}] N by '
                f'{-tensions.margin:.3g} N')
    return None
