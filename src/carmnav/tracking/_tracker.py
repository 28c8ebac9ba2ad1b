"""The tracker interface: timestamped frames of markers and rigid bodies.

A :class:`Tracker` hands out its most recent *delivered* frame (``latest(now_s)``); it never invents one. A
frame's ``timestamp_s`` is when the markers were captured, on the clock ``now_s`` is given in (seconds), so that a
consumer can tell how old the data are (capture to use: latency plus waiting).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from carmnav.tracking._bodies import BodyPose

__all__ = ["TrackerFrame", "Tracker"]


@dataclass(frozen=True)
class TrackerFrame:
    """One frame of the tracker.

    timestamp_s : capture time, s (the tracker's clock).
    index : the frame's sequence number (increasing).
    markers : {marker id: (3,) centre in the tracker frame, mm}: the markers seen (a marker tracker).
    bodies : {body name: :class:`BodyPose`}: bodies the tracker reports as poses itself (OpenIGTLink, a tool
        tracker); a marker tracker leaves this empty and the bodies are fitted by the reader.
    """

    timestamp_s: float
    index: int
    markers: dict = field(default_factory=dict)
    bodies: dict = field(default_factory=dict)

    def marker_array(self, ids) -> np.ndarray:
        """Positions (len(ids), 3) of the given marker ids, NaN rows for those not seen (tracker frame, mm)."""
        out = np.full((len(ids), 3), np.nan)
        for i, k in enumerate(ids):
            if k in self.markers:
                out[i] = self.markers[k]
        return out


@runtime_checkable
class Tracker(Protocol):
    """Anything that hands out its most recent delivered :class:`TrackerFrame` (or None before the first)."""

    def latest(self, now_s: float) -> TrackerFrame | None:
        """The newest frame delivered by time ``now_s`` (s, the frames' clock), or None if none yet."""
        ...


def body_from_frame(frame: TrackerFrame, name: str) -> BodyPose | None:
    """The pose the tracker itself reported for body ``name``, or None."""
    return frame.bodies.get(name)
