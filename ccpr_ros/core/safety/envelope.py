# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The safety envelope: the region the supervisor trips outside of, built from ``safety.*``."""

from __future__ import annotations

from ccpr_ros.core.model.region import Region
from ccpr_ros.core.rig.config import Rig


class Envelope(Region):
    """The safety envelope of ``rig``: where the carrier may be (:meth:`Region.envelope`).

    The goal workspace (``workspace.*``) lies strictly inside it (checked by the config), so a
    carrier tracking a plan never reaches it.

    :param grow: widen the allowed region by this [m] (negative: narrow it, e.g. for the
        planner's view).
    """

    def __init__(self, rig: Rig, grow: float = 0.0) -> None:
        e = Region.envelope(rig, grow)
        super().__init__(e.low, e.high, e.anchors, e.clearance, e.boxes, e.names, e.label,
                         e.clearance_key)
