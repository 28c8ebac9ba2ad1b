"""The X-ray cone: apex at the focal spot, the detector's outline as directrix.

Points are tested in the source frame (+z along the beam). The cone is the semi-infinite set of rays from the
apex through the detector outline (rectangular: the outer pixel edges; circular: a disc of given radius
centred on the principal point). Signed distance is negative inside, positive outside, in mm, exact
(Euclidean distance to the cone's lateral surface).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import GeometryError
from carmnav.geometry._projector import Projector
from carmnav.geometry._transforms import apply, invert

__all__ = ["XRayCone"]


def _dist_to_ray(p, d):
    """Distance from points p (..., 3) to the ray {t d, t >= 0}, d unit (3,)."""
    t = np.maximum(p @ d, 0.0)
    return np.linalg.norm(p - t[..., None] * d, axis=-1)


def _wedge_contains(q, e0, e1):
    """Whether in-plane points q (..., 3) are non-negative combinations of the unit rays e0 and e1."""
    g = np.array([[e0 @ e0, e0 @ e1], [e0 @ e1, e1 @ e1]])
    coef = np.stack([q @ e0, q @ e1], axis=-1) @ np.linalg.inv(g).T
    return np.all(coef >= -1e-12, axis=-1)


@dataclass(frozen=True)
class XRayCone:
    """X-ray beam volume.

    tracker_from_source : 4x4 pose of the apex frame.
    corners_source : (4, 3) detector outline corners in the source frame (rectangular cone), or None.
    radius_mm, centre_source : disc radius and centre (source frame) at the detector (circular cone), or None.
    """

    tracker_from_source: np.ndarray
    corners_source: np.ndarray | None = None
    radius_mm: float | None = None
    centre_source: np.ndarray | None = None

    @classmethod
    def from_projector(cls, projector: Projector, shape: str = "rectangular", radius_mm: float | None = None):
        """Cone of ``projector``'s beam. ``shape`` "rectangular" (detector edges) or "circular" (an image
        intensifier disc; ``radius_mm`` defaults to half the shorter detector side)."""
        cu, cv = projector.principal_point_px
        sr, sc = projector.pixel_spacing_mm
        sdd = projector.sdd_mm
        if shape == "rectangular":
            x0, x1, y0, y1 = projector.detector_extent_mm
            corners = np.array([[x0, y0, sdd], [x1, y0, sdd], [x1, y1, sdd], [x0, y1, sdd]])
            return cls(projector.tracker_from_source, corners_source=corners)
        if shape == "circular":
            if radius_mm is None:
                radius_mm = 0.5 * min(projector.rows * sr, projector.cols * sc)
            if not radius_mm > 0:
                raise GeometryError(f"cone radius must be positive, got {radius_mm}")
            return cls(projector.tracker_from_source, radius_mm=float(radius_mm), centre_source=np.array([0, 0, sdd]))
        raise GeometryError(f"unknown cone shape {shape!r}; use 'rectangular' or 'circular'")

    @property
    def kind(self) -> str:
        """"rectangular" (a pyramid through the detector corners) or "circular" (a disc's cone)."""
        return "rectangular" if self.corners_source is not None else "circular"

    def _to_source(self, p_tracker):
        return apply(invert(self.tracker_from_source), np.atleast_2d(np.asarray(p_tracker, dtype=float)))

    def contains(self, p_tracker) -> np.ndarray:
        """Boolean (N,): which tracker-frame points lie inside the beam."""
        return self.signed_distance(p_tracker) < 0

    def signed_distance(self, p_tracker) -> np.ndarray:
        """Signed distance (N,), mm, to the cone surface: negative inside the beam."""
        return self.signed_distance_source(self._to_source(p_tracker))

    def signed_distance_source(self, p_source) -> np.ndarray:
        """Signed distance (...,), mm, of source-frame points (..., 3) to the cone surface: negative inside.

        The pose is not used: this is the form for large batches of points already in the source frame (the
        planner evaluates many candidate poses at once this way)."""
        p = np.asarray(p_source, dtype=float)
        if self.corners_source is not None:
            return self._signed_distance_pyramid(p)
        return self._signed_distance_circular(p)

    def _signed_distance_pyramid(self, p):
        c = self.corners_source
        e = c / np.linalg.norm(c, axis=1, keepdims=True)
        axis = e.mean(axis=0)
        dist = np.full(p.shape[:-1], np.inf)
        inside = np.ones(p.shape[:-1], dtype=bool)
        for i in range(4):
            e0, e1 = e[i], e[(i + 1) % 4]
            n = np.cross(e0, e1)  # outward or inward depending on winding; fix by the axis
            n /= np.linalg.norm(n)
            if n @ axis < 0:
                n = -n
            h = p @ n
            inside &= h >= 0
            q = p - h[..., None] * n
            d_edges = np.minimum(_dist_to_ray(p, e0), _dist_to_ray(p, e1))
            dist = np.minimum(dist, np.where(_wedge_contains(q, e0, e1), np.abs(h), d_edges))
        return np.where(inside, -dist, dist)

    def _signed_distance_circular(self, p):
        centre = self.centre_source
        axis = centre / np.linalg.norm(centre)
        half = np.arctan2(self.radius_mm, np.linalg.norm(centre))
        z = p @ axis
        rho = np.linalg.norm(p - z[..., None] * axis, axis=-1)
        along_generator = rho * np.sin(half) + z * np.cos(half)
        d_surface = rho * np.cos(half) - z * np.sin(half)
        d_apex = np.linalg.norm(p, axis=-1)
        return np.where(along_generator >= 0, d_surface, d_apex)
