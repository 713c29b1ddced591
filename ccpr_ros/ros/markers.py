# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""RViz / Foxglove markers of the rig: anchors, ropes coloured by tension, carrier, workspace box.

Rope colour: green at ``rope.tension_min`` through yellow to red at ``rope.tension_max``; a slack
rope (tension below ``tension_min``) is grey, so a rope that goes slack in a test stands out.
"""

from __future__ import annotations

import itertools

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Vector3
import numpy as np
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ccpr_ros.core.rig.config import Rig

_ANCHOR_SIZE = 0.06  # [m] display sizes, not rig constants
_CARRIER_SIZE = 0.10
_ROPE_WIDTH = 0.012
_BOX_WIDTH = 0.006
_SLACK = ColorRGBA(r=0.5, g=0.5, b=0.5, a=1.0)


def _point(p: np.ndarray) -> Point:
    x, y, z = (float(c) for c in p)
    return Point(x=x, y=y, z=z)


def tension_colour(tension: float, tension_min: float, tension_max: float) -> ColorRGBA:
    """Green (tension_min) to red (tension_max); grey when slack."""
    if not np.isfinite(tension) or tension < tension_min:
        return _SLACK
    s = min(max((tension - tension_min) / (tension_max - tension_min), 0.0), 1.0)
    return ColorRGBA(r=min(1.0, 2.0 * s), g=min(1.0, 2.0 * (1.0 - s)), b=0.0, a=1.0)


def box_edges(rig: Rig) -> np.ndarray:
    """The 12 edges of the workspace box as 24 end points, shape (24, 3) [m]."""
    a, b, c = rig.box
    corners = {(x, y, z) for x, y, z in itertools.product((0.0, a), (0.0, b), (-c, 0.0))}
    edges = [(p, q) for p, q in itertools.combinations(sorted(corners), 2)
             if sum(pi != qi for pi, qi in zip(p, q)) == 1]
    return np.array([end for edge in edges for end in edge])


def _marker(ns: str, kind: int, header: Header, scale: float, colour: ColorRGBA) -> Marker:
    marker = Marker(header=header, ns=ns, id=0, type=kind, action=Marker.ADD,
                    scale=Vector3(x=scale, y=scale, z=scale), color=colour)
    marker.pose.orientation.w = 1.0
    return marker


def rig_markers(rig: Rig, carrier: np.ndarray, tensions: np.ndarray, stamp: Time) -> MarkerArray:
    """Every marker of the rig for one carrier position and four rope tensions [N]."""
    header = Header(stamp=stamp, frame_id=rig.world_frame)
    anchors = _marker('anchors', Marker.SPHERE_LIST, header, _ANCHOR_SIZE,
                      ColorRGBA(r=0.8, g=0.8, b=0.8, a=1.0))
    anchors.points = [_point(a) for a in rig.anchors]

    ropes = _marker('ropes', Marker.LINE_LIST, header, _ROPE_WIDTH, _SLACK)
    for anchor, tension in zip(rig.anchors, tensions):
        colour = tension_colour(float(tension), rig.rope.tension_min, rig.rope.tension_max)
        ropes.points += [_point(anchor), _point(carrier)]
        ropes.colors += [colour, colour]

    body = _marker('carrier', Marker.SPHERE, header, _CARRIER_SIZE,
                   ColorRGBA(r=0.2, g=0.4, b=1.0, a=1.0))
    body.pose.position = _point(carrier)

    box = _marker('workspace', Marker.LINE_LIST, header, _BOX_WIDTH,
                  ColorRGBA(r=0.6, g=0.6, b=0.9, a=0.6))
    box.points = [_point(p) for p in box_edges(rig)]
    return MarkerArray(markers=[anchors, ropes, body, box])
