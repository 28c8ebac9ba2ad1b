"""Build a :class:`PlanRequest` from a labelled CT, its pose in the tracker, and a view kind."""

from __future__ import annotations

import numpy as np

from carmnav.ct import roi as roi_of
from carmnav.geometry import apply, apply_direction
from carmnav.planning._request import PlanRequest
from carmnav.planning._views import view_direction

__all__ = ["request_for_roi", "surface_from_mesh"]


def surface_from_mesh(mesh, tracker_from_frame=None, max_points: int = 20000):
    """(points, outward unit normals) in the tracker frame from a triangle mesh (area-weighted vertex normals).

    The mesh's faces must wind counter-clockwise seen from outside (as carmnav's isosurfaces do)."""
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    if len(v) > max_points:
        idx = np.linspace(0, len(v) - 1, max_points).astype(int)
        v, vn = v[idx], vn[idx]
    if tracker_from_frame is not None:
        v, vn = apply(tracker_from_frame, v), apply_direction(tracker_from_frame, vn)
    return v, vn


def request_for_roi(labels, roi_name: str, tracker_from_ct, projector, view: str = "ap", **kwargs) -> PlanRequest:
    """A request to image the labelled structure ``roi_name`` (e.g. "vertebrae_L3") with a standard ``view``.

    The ROI centre is the label's centroid; the anatomical axes come from its principal axes
    (:func:`carmnav.planning.anatomical_axes`). View options (``angle_deg``, ``tilt_deg``, ``axis_ct``,
    ``normal_ct``, ``source_side``) go to :func:`view_direction`; the rest to :class:`PlanRequest`.
    """
    view_keys = ("angle_deg", "tilt_deg", "axis_ct", "normal_ct", "source_side")
    view_kw = {k: kwargs.pop(k) for k in view_keys if k in kwargs}
    r = roi_of(labels, roi_name)
    beam_ct = view_direction(view, r.axes_ct, **view_kw)
    return PlanRequest(
        roi_centre_mm=apply(tracker_from_ct, r.centre_ct),
        beam_direction=apply_direction(tracker_from_ct, beam_ct),
        projector=projector,
        **kwargs,
    )
