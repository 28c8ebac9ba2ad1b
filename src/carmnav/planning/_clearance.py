"""Clearances of many candidate source poses at once: hands to the X-ray cone, housings to surface and table.

Candidate poses are given as source positions S (M, 3) and rotations R (M, 3, 3) (``tracker_from_source``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["cone_signed_distance", "hand_clearance", "collision_clearances", "cone_shape", "field_mask"]


def cone_shape(projector, shape: str = "rectangular", radius_mm: float | None = None) -> dict:
    """The cone's directrix in the source frame: corners (rectangular) or centre and radius (circular)."""
    sdd = projector.sdd_mm
    if shape == "circular":
        sr, sc = projector.pixel_spacing_mm
        r = radius_mm if radius_mm is not None else 0.5 * min(projector.rows * sr, projector.cols * sc)
        return {"kind": "circular", "radius": float(r), "sdd": sdd}
    x0, x1, y0, y1 = projector.detector_extent_mm
    return {"kind": "rectangular", "corners": np.array([[x0, y0, sdd], [x1, y0, sdd], [x1, y1, sdd], [x0, y1, sdd]])}


def field_mask(projector, shape: str = "rectangular", radius_mm: float | None = None) -> np.ndarray:
    """Boolean (rows, cols): the pixels inside the cone's field (all of them for a rectangular cone; the disc of
    an image intensifier for a circular one)."""
    if shape != "circular":
        return np.ones(projector.size_px, dtype=bool)
    r = cone_shape(projector, "circular", radius_mm)["radius"]
    grid = projector.pixel_grid().reshape(-1, 2)
    xy = projector.pixel_to_detector_source(grid)[:, :2]
    return (np.hypot(xy[:, 0], xy[:, 1]) <= r).reshape(projector.size_px)


def _dist_to_rays(p, e):
    """Distance from points p (..., 3) to the ray t e (t >= 0), e unit (3,)."""
    t = np.maximum(p @ e, 0.0)
    return np.linalg.norm(p - t[..., None] * e, axis=-1)


def cone_signed_distance(p_src: np.ndarray, shape: dict) -> np.ndarray:
    """Signed distance (...,), mm, of source-frame points (..., 3) to the cone; negative inside.

    Same geometry as :class:`carmnav.geometry.XRayCone`, written for large batches.
    """
    if shape["kind"] == "circular":
        half = np.arctan2(shape["radius"], shape["sdd"])
        z = p_src[..., 2]
        rho = np.hypot(p_src[..., 0], p_src[..., 1])
        along = rho * np.sin(half) + z * np.cos(half)
        return np.where(along >= 0, rho * np.cos(half) - z * np.sin(half), np.linalg.norm(p_src, axis=-1))
    c = shape["corners"]
    e = c / np.linalg.norm(c, axis=1, keepdims=True)
    axis = e.mean(axis=0)
    dist = np.full(p_src.shape[:-1], np.inf)
    inside = np.ones(p_src.shape[:-1], dtype=bool)
    for i in range(4):
        e0, e1 = e[i], e[(i + 1) % 4]
        n = np.cross(e0, e1)
        n /= np.linalg.norm(n)
        if n @ axis < 0:
            n = -n
        h = p_src @ n
        inside &= h >= 0
        q = p_src - h[..., None] * n
        d_edges = np.minimum(_dist_to_rays(p_src, e0), _dist_to_rays(p_src, e1))
        dist = np.minimum(dist, np.where(_wedge_contains(q, e0, e1), np.abs(h), d_edges))
    return np.where(inside, -dist, dist)


def _wedge_contains(q, e0, e1):
    """Whether in-plane points q (..., 3) are non-negative combinations of e0 and e1."""
    g = np.array([[e0 @ e0, e0 @ e1], [e0 @ e1, e1 @ e1]])
    rhs = np.stack([q @ e0, q @ e1], axis=-1)
    coef = rhs @ np.linalg.inv(g).T
    return np.all(coef >= -1e-12, axis=-1)


def _to_source(points, src_pos, rot):
    """Points (P, 3) in the tracker frame to the source frames of M candidates: (M, P, 3)."""
    d = points[None, :, :] - src_pos[:, None, :]
    return np.einsum("mpi,mij->mpj", d, rot)


def hand_clearance(hands, src_pos, rot, shape) -> np.ndarray:
    """(M, H) distance (mm) from each hand capsule to each candidate's cone; negative when inside."""
    if not hands:
        return np.full((len(src_pos), 0), np.inf)
    out = np.empty((len(src_pos), len(hands)))
    for h, hand in enumerate(hands):
        sd = cone_signed_distance(_to_source(hand.samples(), src_pos, rot), shape)
        out[:, h] = sd.min(axis=1) - hand.radius_mm
    return out


def _surface_tree(request):
    tree = request.__dict__.get("_surface_tree")
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(request.surface_points_mm)
        object.__setattr__(request, "_surface_tree", tree)
    return tree


def collision_clearances(request, src_pos, rot, exact: bool = False) -> dict[str, np.ndarray]:
    """Clearances (M,) of the tube housing (a sphere of ``tube_radius_mm`` about the focal spot) and the detector
    housing (a box behind the detector plane, ``detector_depth_mm`` deep) to the patient surface points and the
    table; missing obstacles give +inf.

    Unless ``exact``, the detector-to-surface value is exact below the required clearance plus 50 mm and a lower
    bound above it (only surface points near the housing are examined), which is all feasibility needs.
    """
    m = len(src_pos)
    out = {}
    proj = request.projector
    x0, x1, y0, y1 = proj.detector_extent_mm
    lo = np.array([x0, y0, proj.sdd_mm])
    hi = np.array([x1, y1, proj.sdd_mm + request.detector_depth_mm])
    if request.surface_points_mm is not None and len(request.surface_points_mm):
        tree = _surface_tree(request)
        d_src, _ = tree.query(src_pos)
        out["source_to_surface"] = d_src - request.tube_radius_mm
        centre_src = (lo + hi) / 2
        half_diag = float(np.linalg.norm(hi - lo) / 2)
        reach = np.inf if exact else half_diag + request.detector_clearance_mm + 50.0
        centres = np.einsum("mij,j->mi", rot, centre_src) + src_pos
        d_det = np.full(m, reach - half_diag)
        near = tree.query_ball_point(centres, r=reach if np.isfinite(reach) else 1e12)
        pts_all = request.surface_points_mm
        for k, idx in enumerate(near):
            if not idx:
                continue
            p_src = (pts_all[idx] - src_pos[k]) @ rot[k]
            gap = np.maximum(np.maximum(lo - p_src, p_src - hi), 0.0)
            d_det[k] = min(d_det[k], float(np.sqrt((gap * gap).sum(axis=1)).min()))
        out["detector_to_surface"] = d_det
    else:
        out["source_to_surface"] = np.full(m, np.inf)
        out["detector_to_surface"] = np.full(m, np.inf)
    if request.table is not None:
        out["source_to_table"] = request.table.distance(src_pos) - request.tube_radius_mm
        box = _box_surface_samples(lo, hi)  # (K, 3) source frame
        det_pts = np.einsum("mij,kj->mki", rot, box) + src_pos[:, None]
        out["detector_to_table"] = request.table.distance(det_pts.reshape(-1, 3)).reshape(m, -1).min(axis=1)
    else:
        out["source_to_table"] = np.full(m, np.inf)
        out["detector_to_table"] = np.full(m, np.inf)
    return out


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
