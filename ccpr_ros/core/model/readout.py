# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What a simulated plant reports about its ropes, in the units of ``cable_states``.

``cable_states`` carries, per rope, length [m], rate of length [m/s] and tension [N] (pulling
positive). The two plant models store rope forces differently (``paper``: F_i of eq. 18, the
negative of a tension; ``elastic``: the tension itself), so the sign is settled here once.
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.plants import PlantState


def rope_tensions(state: PlantState, model: str) -> np.ndarray:
    """Rope tensions [N] (4,), positive when the rope pulls the carrier up."""
    if model == 'paper':
        return -np.asarray(state.rope_force, dtype=float)
    return np.asarray(state.rope_force, dtype=float).copy()


def cable_readout(state: PlantState, rig: Rig, model: str
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths [m], rates [m/s], tensions [N])`` of the four ropes at the carrier position.

    Lengths are anchor-to-carrier distances (for the elastic model: stretched lengths), rates
    ``l_dot_i = u_i . p_dot`` (eq. 1 times R).
    """
    lengths = kinematics.rope_lengths(state.position, rig.anchors)
    rates = rig.winch_radius * kinematics.winch_rates(state.position, state.velocity, rig)
    return lengths, rates, rope_tensions(state, model)
