# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Which stamped goals of a stream are planned: decided by their stamps, never their arrival.

A subject streamed on ``carrier_goal`` is a stream by its stamps: each goal stamped later than
the one before by at most the subject filter's ``max_gap``
(:class:`~ccpr_ros.core.motion.tracking.TrackingSettings`) continues it, however the goals
reach the node (evenly, in bursts, or as a backlog when discovery comes late). The subject
filter fits their stamps (:class:`~ccpr_ros.core.motion.tracking.SubjectFilter`). What the
arrival does decide is whether a goal is still worth planning: one of a stream that is more
than :data:`STALE_GOAL` older than the tick it would be planned at (the node's clock, which
stamps share on one host or a synchronised network) is a sample of the past, and planning onto
its prediction that far ahead would chase a point the subject left long ago. Such a sample is
dropped and counted; the stream goes on with the next fresh goal. A goal that starts a stream,
or an unstamped one, is always taken (an ordinary move, as before).
"""

from __future__ import annotations

from ccpr_ros.core.motion.tracking import TrackingSettings

# [s] a goal of a stream older than this when it would be planned is dropped: twice the gap after
# which the subject filter starts over, so a link that delivers late but steadily still tracks
STALE_GOAL = 2 * TrackingSettings().max_gap


class StreamIntake:
    """The stamps of the goals received, in order: which goal continues a stream, and which
    stale samples of one are dropped (:attr:`dropped` counts them)."""

    def __init__(self, max_gap: float = TrackingSettings().max_gap,
                 stale_after: float = STALE_GOAL) -> None:
        self._max_gap = int(round(max_gap * 1e9))  # [ns]
        self._stale_after = int(round(stale_after * 1e9))  # [ns]
        self._last: int | None = None  # [ns] the stamp of the last stamped goal
        self.dropped = 0

    def take(self, stamp: int, now: int | None) -> bool:
        """Whether to plan the goal stamped ``stamp`` [ns] (0: unstamped) at the tick ``now``
        [ns] (None: before the first tick); False: a stale sample of a stream, dropped."""
        if stamp == 0:
            self._last = None
            return True
        previous, self._last = self._last, stamp
        continues = previous is not None and 0 < stamp - previous <= self._max_gap
        if continues and now is not None and now - stamp > self._stale_after:
            self.dropped += 1
            return False
        return True
