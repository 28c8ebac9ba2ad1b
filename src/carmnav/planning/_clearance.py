"""Clearances of many candidate source poses at once: hands to the X-ray cone, housings to surface and table.

Candidate poses are given as source positions S (M, 3) and rotations R (M, 3, 3) (``tracker_from_source``).
"""

from __future__ import annotations

import numpy as np

from carmnav.geometry import XRayCone
from carmnav.planning._request import PlanningError

__all__ = ["CONE_SHAPES", "cone_signed_distance", "hand_clearance", "collision_clearances", "cone_shape",
           "field_mask"]


CONE_SHAPES = ("rectangular", "circular")


def cone_shape(projector, shape: str = "rectangular", radius_mm: float | None = None) -> XRayCone:
    """The X-ray cone of ``projector`` (:class:`carmnav.geometry.XRayCone`; its pose is not used here: the
    planner evaluates it in the source frames of its candidates). ``shape`` is one of :data:`CONE_SHAPES`;
    anything else is a :class:`PlanningError` naming the valid ones."""
    if shape not in CONE_SHAPES:
        raise PlanningError(f"unknown cone {shape!r}; use one of {', '.join(CONE_SHAPES)}")
    return XRayCone.from_projector(projector, shape, radius_mm)


def field_mask(projector, shape: str = "rectangular", radius_mm: float | None = None) -> np.ndarray:
    """Boolean (rows, cols): the pixels inside the cone's field (all of them for a rectangular cone; the disc of
    an image intensifier for a circular one)."""
    cone = cone_shape(projector, shape, radius_mm)
    if cone.kind == "rectangular":
        return np.ones(projector.size_px, dtype=bool)
    grid = projector.pixel_grid().reshape(-1, 2)
    xy = projector.pixel_to_detector_source(grid)[:, :2]
    return (np.hypot(xy[:, 0], xy[:, 1]) <= cone.radius_mm).reshape(projector.size_px)


def cone_signed_distance(p_src: np.ndarray, cone: XRayCone) -> np.ndarray:
    """Signed distance (...,), mm, of source-frame points (..., 3) to ``cone``; negative inside
    (:meth:`carmnav.geometry.XRayCone.signed_distance_source`)."""
    return cone.signed_distance_source(p_src)


# The two point transforms below map one point set through M candidate poses at once (``geometry.apply`` takes
# one transform); they are the only hand-written ``R p + t`` of the planner.
def _to_source(p_tracker, src_pos, rot):
    """Points (P, 3) in the tracker frame to the source frames of M candidates (``tracker_from_source`` =
    [rot | src_pos]): (M, P, 3)."""
    d = p_tracker[None, :, :] - src_pos[:, None, :]
    return np.einsum("mpi,mij->mpj", d, rot)


def _to_tracker(p_source, src_pos, rot):
    """Points (K, 3) in the source frame to the tracker frame for M candidates: (M, K, 3)."""
    return np.einsum("mij,kj->mki", rot, p_source) + src_pos[:, None]


def hand_clearance(hands, src_pos, rot, cone: XRayCone) -> np.ndarray:
    """(M, H) distance (mm) from each hand capsule to each candidate's cone; negative when inside."""
    if not hands:
        return np.full((len(src_pos), 0), np.inf)
    out = np.empty((len(src_pos), len(hands)))
    for h, hand in enumerate(hands):
        sd = cone_signed_distance(_to_source(hand.samples(), src_pos, rot), cone)
        out[:, h] = sd.min(axis=1) - hand.radius_mm
    return out


def collision_clearances(request, src_pos, rot, exact: bool = False, surface_tree=None) -> dict[str, np.ndarray]:
    """Clearances (M,) of the tube housing (a sphere of ``tube_radius_mm`` about the focal spot) and the detector
    housing (a box behind the detector plane, ``detector_depth_mm`` deep) to the patient surface points and the
    table; missing obstacles give +inf.

    Unless ``exact``, the detector-to-surface value is exact below the required clearance plus 50 mm and a lower
    bound above it (only surface points near the housing are examined), which is all feasibility needs.
    ``surface_tree`` is a ``scipy.spatial.cKDTree`` of ``request.surface_points_mm`` (a planning call's
    workspace builds it once); None builds one here.
    """
    m = len(src_pos)
    out = {}
    proj = request.projector
    x0, x1, y0, y1 = proj.detector_extent_mm
    lo = np.array([x0, y0, proj.sdd_mm])
    hi = np.array([x1, y1, proj.sdd_mm + request.detector_depth_mm])
    if request.surface_points_mm is not None and len(request.surface_points_mm):
        tree = surface_tree if surface_tree is not None else _kd_tree(request.surface_points_mm)
        d_src, _ = tree.query(src_pos)
        out["source_to_surface"] = d_src - request.tube_radius_mm
        centre_src = (lo + hi) / 2
        half_diag = float(np.linalg.norm(hi - lo) / 2)
        reach = np.inf if exact else half_diag + request.detector_clearance_mm + 50.0
        centres = _to_tracker(centre_src[None], src_pos, rot)[:, 0]
        d_det = np.full(m, reach - half_diag)
        near = tree.query_ball_point(centres, r=reach if np.isfinite(reach) else 1e12)
        pts_all = request.surface_points_mm
        for k, idx in enumerate(near):
            if not idx:
                continue
            p_src = _to_source(pts_all[idx], src_pos[k:k + 1], rot[k:k + 1])[0]
            gap = np.maximum(np.maximum(lo - p_src, p_src - hi), 0.0)
            d_det[k] = min(d_det[k], float(np.sqrt((gap * gap).sum(axis=1)).min()))
        out["detector_to_surface"] = d_det
    else:
        out["source_to_surface"] = np.full(m, np.inf)
        out["detector_to_surface"] = np.full(m, np.inf)
    if request.table is not None:
        out["source_to_table"] = request.table.distance(src_pos) - request.tube_radius_mm
        box = _box_surface_samples(lo, hi)  # (K, 3) source frame
        det_pts = _to_tracker(box, src_pos, rot)
        out["detector_to_table"] = request.table.distance(det_pts.reshape(-1, 3)).reshape(m, -1).min(axis=1)
    else:
        out["source_to_table"] = np.full(m, np.inf)
        out["detector_to_table"] = np.full(m, np.inf)
    return out


def _kd_tree(points):
    from scipy.spatial import cKDTree

    return cKDTree(points)


def _box_surface_samples(lo, hi, n: int = 7) -> np.ndarray:
    """Points on the faces of the box [lo, hi] (an n x n grid per face). Distances from a convex obstacle to the
    box are then exact to within half the grid step (about a sixth of the detector side for n = 7)."""
    t = np.linspace(0.0, 1.0, n)
    a, b = np.meshgrid(t, t, indexing="ij")
    a, b = a.ravel(), b.ravel()
    pts = []
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        for side in (lo[axis], hi[axis]):
            p = np.empty((len(a), 3))
            p[:, axis] = side
            p[:, u] = lo[u] + a * (hi[u] - lo[u])
            p[:, v] = lo[v] + b * (hi[v] - lo[v])
            pts.append(p)
    return np.concatenate(pts)
