"""Retro-reflective skin markers: bright-disc detection in 2D, multi-view triangulation with the refined camera
poses, and matching to the tracker's marker set without known correspondence.

Pixel coordinates are OpenCV's (centres at integers). COLMAP's are +0.5 px (centres at half-integers); this
module never mixes them: it projects with :class:`Intrinsics` and the tracker-frame poses only.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, permutations

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import fit_rigid
from carmnav.reconstruction._intrinsics import Intrinsics

__all__ = ["Detection", "detect_markers", "triangulate_markers", "match_markers", "MarkerMatch",
           "distance_errors_from_first"]


@dataclass(frozen=True)
class Detection:
    """A bright disc in one image: ``uv`` centre (px, OpenCV convention, intensity weighted), area (px),
    circularity (4 pi area / perimeter^2 of the blob, 1 for a disc)."""

    image: int
    uv: np.ndarray
    area: float
    circularity: float


def detect_markers(image: np.ndarray, image_index: int = 0, threshold: float = 225.0, min_area: float = 12.0,
                   max_area_fraction: float = 0.02, min_circularity: float = 0.6) -> list[Detection]:
    """Bright, nearly saturated discs of an (H, W, 3) uint8 or (H, W) image: the darkest channel above
    ``threshold``, connected components of ``min_area`` px up to ``max_area_fraction`` of the image, not touching
    the border, with circularity >= ``min_circularity``. The centre is the intensity-weighted centroid."""
    from scipy import ndimage

    img = np.asarray(image, dtype=float)
    grey = img.min(axis=2) if img.ndim == 3 else img
    mask = grey >= threshold
    mask = ndimage.binary_opening(mask, iterations=1)
    lab, n = ndimage.label(mask)
    out = []
    h, w = grey.shape
    if n == 0:
        return out
    objects = ndimage.find_objects(lab)
    for i, sl in enumerate(objects, start=1):
        if sl is None:
            continue
        blob = lab[sl] == i
        area = float(blob.sum())
        if area < min_area or area > max_area_fraction * h * w:
            continue
        if sl[0].start == 0 or sl[1].start == 0 or sl[0].stop == h or sl[1].stop == w:
            continue
        edge = blob & ~ndimage.binary_erosion(blob)
        perimeter = max(float(edge.sum()), 1.0) * 1.05  # boundary-pixel count of a digital disc ~ 0.95 of 2 pi r
        circ = 4 * np.pi * area / perimeter**2
        if circ < min_circularity:
            continue
        vv, uu = np.nonzero(blob)
        wts = grey[sl][vv, uu] - threshold + 1.0
        u = float(np.sum((uu + sl[1].start) * wts) / wts.sum())
        v = float(np.sum((vv + sl[0].start) * wts) / wts.sum())
        out.append(Detection(image_index, np.array([u, v]), area, float(min(circ, 1.5))))
    return out


def _rays_tracker(dets, intrinsics: Intrinsics, tracker_from_camera):
    o = np.array([tracker_from_camera[d.image][:3, 3] for d in dets])
    dc = intrinsics.rays(np.array([d.uv for d in dets]))
    dt = np.einsum("nij,nj->ni", np.array([tracker_from_camera[d.image][:3, :3] for d in dets]), dc)
    return o, dt


def _nearest_point(o, d):
    """Least-squares point closest to the lines o + t d (d unit)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for oi, di in zip(o, d, strict=True):
        p = np.eye(3) - np.outer(di, di)
        a += p
        b += p @ oi
    return np.linalg.solve(a, b)


def _refine(p0, obs, intrinsics, tracker_from_camera):
    """Gauss-Newton on the reprojection error (px) of one point over its observations (image index, uv)."""
    from scipy.optimize import least_squares

    cams = [np.linalg.inv(tracker_from_camera[i]) for i, _ in obs]
    uv = np.array([u for _, u in obs])

    def resid(p):
        pc = np.array([c[:3, :3] @ p + c[:3, 3] for c in cams])
        return (intrinsics.project(pc) - uv).ravel()

    r = least_squares(resid, p0, method="lm")
    return r.x, float(np.sqrt(np.mean(r.fun.reshape(-1, 2) ** 2 * 2)))


def _residuals_px(p, ks, detections, intrinsics, tracker_from_camera):
    """Reprojection residual (px) of point ``p`` (tracker frame) in each detection of ``ks``."""
    cams = [np.linalg.inv(tracker_from_camera[detections[k].image]) for k in ks]
    pc = np.array([c[:3, :3] @ p + c[:3, 3] for c in cams])
    return np.linalg.norm(intrinsics.project(pc) - np.array([detections[k].uv for k in ks]), axis=1)


def _refine_robust(ks, o, d, detections, intrinsics, tracker_from_camera, min_views, reject_px):
    """The marker from the views ``ks`` that agree: the largest set of views whose reprojection residuals stay
    within ``reject_px`` of a two-view point (every pair tried), refined on the reprojection error, then the
    worst view dropped while above ``reject_px`` (a disc partly hidden by the skin at an oblique view: its
    centroid is pulled off the sphere's centre by pixels), keeping >= ``min_views``. Returns (point, rms, ks)."""
    ks = np.asarray(ks)
    if np.isfinite(reject_px) and len(ks) > min_views:
        best = ks
        best_n = 0
        for a, b in combinations(range(len(ks)), 2):
            p2 = _nearest_point(o[ks[[a, b]]], d[ks[[a, b]]])
            inl = _residuals_px(p2, ks, detections, intrinsics, tracker_from_camera) < 2 * reject_px
            if inl.sum() > best_n:
                best, best_n = ks[inl], int(inl.sum())
        if best_n >= min_views:
            ks = best
    p0 = _nearest_point(o[ks], d[ks])
    while True:
        p, r = _refine(p0, [(detections[k].image, detections[k].uv) for k in ks], intrinsics, tracker_from_camera)
        res = _residuals_px(p, ks, detections, intrinsics, tracker_from_camera)
        worst = int(np.argmax(res))
        if len(ks) <= min_views or res[worst] <= reject_px:
            return p, r, ks
        ks = np.delete(ks, worst)
        p0 = p


def triangulate_markers(detections: list[Detection], intrinsics: Intrinsics, tracker_from_camera,
                        min_views: int = 3, ray_tol_mm: float = 2.0, reject_px: float = 0.4):
    """Marker centres (K, 3) in the tracker frame, mm, from 2D detections in several images: rays are grouped
    greedily around the candidate (closest point of a ray pair) that the most images' rays pass within
    ``ray_tol_mm`` of (one ray per image), triangulated by least squares and refined on the reprojection error,
    dropping views whose residual stays above ``reject_px`` (discs partly hidden at oblique views).
    Returns (points (K, 3), views (K,) count, reprojection rms (K,) px)."""
    if not detections:
        return np.zeros((0, 3)), np.zeros(0, int), np.zeros(0)
    o, d = _rays_tracker(detections, intrinsics, tracker_from_camera)
    img = np.array([det.image for det in detections])
    n = len(detections)
    cands = []
    for i in range(n):
        for j in range(i + 1, n):
            if img[i] == img[j]:
                continue
            w0 = o[i] - o[j]
            b = d[i] @ d[j]
            den = 1 - b * b
            if den < 1e-4:
                continue
            s = (b * (d[j] @ w0) - (d[i] @ w0)) / den
            t = ((d[j] @ w0) - b * (d[i] @ w0)) / den
            pi, pj = o[i] + s * d[i], o[j] + t * d[j]
            if s > 0 and t > 0 and np.linalg.norm(pi - pj) < ray_tol_mm:
                cands.append((pi + pj) / 2)
    used = np.zeros(n, bool)
    points, views, rms = [], [], []
    cands = np.array(cands).reshape(-1, 3)
    while len(cands):
        # distance of every candidate to every free ray
        v = cands[:, None, :] - o[None]
        along = np.einsum("cnk,nk->cn", v, d)
        dist = np.linalg.norm(v - along[..., None] * d[None], axis=2)
        dist[:, used] = np.inf
        dist[along <= 0] = np.inf
        best_score, best = -1, None
        for c in range(len(cands)):
            near = dist[c] < ray_tol_mm
            score = len(set(img[near]))
            if score > best_score:
                best_score, best = score, c
        if best_score < min_views:
            break
        near = np.nonzero(dist[best] < ray_tol_mm)[0]
        chosen = {}
        for k in near[np.argsort(dist[best][near])]:
            chosen.setdefault(img[k], k)
        ks = np.array(list(chosen.values()))
        p, r, kept = _refine_robust(ks, o, d, detections, intrinsics, tracker_from_camera, min_views, reject_px)
        used[ks] = True  # the dropped views saw this marker too: they must not seed another
        ks = kept
        points.append(p)
        views.append(len(ks))
        rms.append(r)
        keep = np.linalg.norm(cands - p, axis=1) > 3 * ray_tol_mm
        cands = cands[keep]
    return np.array(points).reshape(-1, 3), np.array(views, int), np.array(rms)


@dataclass(frozen=True)
class MarkerMatch:
    """index : (K,) for each reconstructed marker the index into the reference set, -1 unmatched;
    reference_from_reconstructed : rigid 4x4 (Kabsch on the matched pairs); rms_mm : residual of that fit."""

    index: np.ndarray
    reference_from_reconstructed: np.ndarray
    rms_mm: float


def match_markers(p_rec: np.ndarray, p_ref: np.ndarray, tol_mm: float = 3.0) -> MarkerMatch:
    """Match reconstructed markers to a reference set (the tracker's) with no known correspondence: triples of
    reconstructed markers are paired with reference triples of the same side lengths (within ``tol_mm``), each
    pairing fitted by Kabsch and scored by how many markers then lie within ``tol_mm`` of a reference one; the
    best fit's one-to-one assignment (Hungarian) is refitted. Needs >= 3 reconstructed markers."""
    from scipy.optimize import linear_sum_assignment

    p_rec = np.asarray(p_rec, float).reshape(-1, 3)
    p_ref = np.asarray(p_ref, float).reshape(-1, 3)
    if len(p_rec) < 3 or len(p_ref) < 3:
        raise InputError(f"marker matching needs at least 3 markers on each side, got {len(p_rec)} reconstructed "
                         f"and {len(p_ref)} reference; make sure at least 3 markers are seen from >= 3 views")
    d_rec = np.linalg.norm(p_rec[:, None] - p_rec[None], axis=2)
    d_ref = np.linalg.norm(p_ref[:, None] - p_ref[None], axis=2)
    # reconstructed triples with the longest sides first: the best-conditioned fits
    triples = sorted(combinations(range(len(p_rec)), 3),
                     key=lambda t: -min(d_rec[t[0], t[1]], d_rec[t[1], t[2]], d_rec[t[0], t[2]]))[:20]
    best = (-1, np.inf, None)
    for a, b, c in triples:
        for i, j, k in permutations(range(len(p_ref)), 3):
            if (abs(d_ref[i, j] - d_rec[a, b]) > tol_mm or abs(d_ref[j, k] - d_rec[b, c]) > tol_mm
                    or abs(d_ref[i, k] - d_rec[a, c]) > tol_mm):
                continue
            t = fit_rigid(p_ref[[i, j, k]], p_rec[[a, b, c]])
            moved = p_rec @ t[:3, :3].T + t[:3, 3]
            dist = np.linalg.norm(moved[:, None] - p_ref[None], axis=2)
            nn = dist.min(axis=1)
            count = int((nn < tol_mm).sum())
            err = float(np.sum(nn[nn < tol_mm]))
            if count > best[0] or (count == best[0] and err < best[1]):
                best = (count, err, t)
        if best[0] == len(p_rec):
            break
    if best[2] is None or best[0] < 3:
        raise InputError("the reconstructed markers match no part of the tracker's marker set (no three markers "
                         "with the same distances); check the marker set and that the markers were seen")
    t = best[2]
    moved = p_rec @ t[:3, :3].T + t[:3, 3]
    cost = np.linalg.norm(moved[:, None] - p_ref[None], axis=2)
    rows, cols = linear_sum_assignment(cost)
    index = np.full(len(p_rec), -1)
    ok = cost[rows, cols] < tol_mm
    index[rows[ok]] = cols[ok]
    m = index >= 0
    t = fit_rigid(p_ref[index[m]], p_rec[m])
    res = np.linalg.norm(p_rec[m] @ t[:3, :3].T + t[:3, 3] - p_ref[index[m]], axis=1)
    return MarkerMatch(index, t, float(np.sqrt(np.mean(res**2))))


def distance_errors_from_first(p_rec_by_id: dict, p_true_by_id: dict, first: str = "M1") -> dict:
    """The paper's Fig. 14: for every marker id other than ``first`` seen in both sets, the distance from
    ``first`` reconstructed and true, and their difference (mm)."""
    if first not in p_rec_by_id or first not in p_true_by_id:
        return {}
    out = {}
    for mid, p in p_rec_by_id.items():
        if mid == first or mid not in p_true_by_id:
            continue
        dr = float(np.linalg.norm(np.asarray(p) - p_rec_by_id[first]))
        dt = float(np.linalg.norm(np.asarray(p_true_by_id[mid]) - p_true_by_id[first]))
        out[mid] = {"reconstructed_mm": dr, "true_mm": dt, "error_mm": dr - dt}
    return out
