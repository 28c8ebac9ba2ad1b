"""Accuracy of an :class:`AppearanceModel` against a simulated capture's ground truth: the paper's Fig. 14
(distances from M1 to the other markers), marker positions, the dense cloud against the true surface
(distance, coverage of the visible skin), camera centres, and the surface-to-CT pose."""

from __future__ import annotations

import numpy as np

from carmnav.geometry import rotation_angle
from carmnav.reconstruction._markers import distance_errors_from_first

__all__ = ["evaluate"]


def evaluate(model, capture, coverage_tol_mm: float = 1.5) -> dict:
    """Numbers (mm, deg) comparing ``model`` with the truth of ``capture`` (a :class:`Capture`)."""
    from carmnav.reconstruction._dense import surface_distances, visible_coverage

    out: dict = {}
    idx = sorted(model.tracker_from_camera)
    c_err = [np.linalg.norm(model.tracker_from_camera[i][:3, 3] - capture.tracker_from_camera[i][:3, 3])
             for i in idx]
    r_err = [np.degrees(rotation_angle(model.tracker_from_camera[i][:3, :3].T @ capture.tracker_from_camera[i][:3, :3]))
             for i in idx]
    out["cameras"] = {"centre_error_mm_mean": float(np.mean(c_err)), "centre_error_mm_max": float(np.max(c_err)),
                      "angle_error_deg_mean": float(np.mean(r_err))}
    truth = dict(zip(capture.marker_ids, capture.markers_tracker, strict=True))
    rec = {m: p for m, p in zip(model.marker_ids, model.markers, strict=True) if m in truth}
    pos = {m: float(np.linalg.norm(p - truth[m])) for m, p in rec.items()}
    first = "M1" if "M1" in rec else (sorted(rec, key=lambda s: int(s[1:]))[0] if rec else "M1")
    fig14 = distance_errors_from_first(rec, truth, first)
    errs = np.abs([v["error_mm"] for v in fig14.values()]) if fig14 else np.zeros(0)
    out["markers"] = {
        "found": len(rec), "of": len(truth),
        "unmatched": int(sum(1 for m in model.marker_ids if m not in truth)),
        "position_error_mm": pos,
        "distance_reference": first,
        "distance_errors": fig14,
        "distance_error_mm_mean": float(errs.mean()) if len(errs) else None,
        "distance_error_mm_max": float(errs.max()) if len(errs) else None,
    }
    if len(model.points):
        skin = capture.skin_tracker
        d = surface_distances(model.points, skin.vertices, skin.faces)
        near = d < 20.0  # the skin's points (the rest is table and background)
        cov, nvis = visible_coverage(model.points, skin.vertices, skin.faces,
                                     [capture.tracker_from_camera[i][:3, 3] for i in idx], tol_mm=coverage_tol_mm)
        out["dense"] = {"points": len(model.points), "skin_points": int(near.sum()),
                        "distance_mm_median": float(np.median(d[near])) if near.any() else None,
                        "distance_mm_p90": float(np.percentile(d[near], 90)) if near.any() else None,
                        "coverage_visible_skin": cov, "visible_skin_vertices": nvis,
                        "coverage_tol_mm": coverage_tol_mm}
    if model.tracker_from_ct is not None:
        diff = np.linalg.inv(capture.tracker_from_ct) @ model.tracker_from_ct
        # translation error at the CT centre (the spine) and the rotation angle
        out["surface_to_ct"] = {"translation_error_mm": float(np.linalg.norm(diff[:3, 3])),
                                "rotation_error_deg": float(np.degrees(rotation_angle(diff[:3, :3])))}
    return out
