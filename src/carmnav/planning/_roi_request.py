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


def request_for_roi(labels, roi_name: str, tracker_from_ct, projector, view: str = "ap",
                    image_up: str | None = "superior", **kwargs) -> PlanRequest:
    """A request to image the labelled structure ``roi_name`` (e.g. "vertebrae_L3") with a standard ``view``.

    The ROI centre is the label's centroid; the anatomical axes come from its principal axes
    (:func:`carmnav.planning.anatomical_axes`). ``image_up`` names the anatomical direction ("superior",
    "anterior", "right", or their opposites "inferior", "posterior", "left") shown at the top of the image, which
    sets the wanted roll (None: roll 0 of the beam-frame convention; a view along that direction falls back to
    "anterior", then "right"). View options (``angle_deg``, ``tilt_deg``, ``axis_ct``, ``normal_ct``,
    ``source_side``) go to :func:`view_direction`; the rest to :class:`PlanRequest`.
    """
    view_keys = ("angle_deg", "tilt_deg", "axis_ct", "normal_ct", "source_side")
    view_kw = {k: kwargs.pop(k) for k in view_keys if k in kwargs}
    r = roi_of(labels, roi_name)
    beam_ct = view_direction(view, r.axes_ct, **view_kw)
    if image_up is not None and "roll_rad" not in kwargs:
        kwargs["roll_rad"] = _roll_for(beam_ct, r.axes_ct, image_up, tracker_from_ct)
    return PlanRequest(
        roi_centre_mm=apply(tracker_from_ct, r.centre_ct),
        beam_direction=apply_direction(tracker_from_ct, beam_ct),
        projector=projector,
        **kwargs,
    )


_OPPOSITE = {"inferior": "superior", "posterior": "anterior", "left": "right"}


def _roll_for(beam_ct, axes_ct, image_up: str, tracker_from_ct) -> float:
    from carmnav.planning._request import PlanningError
    from carmnav.planning._views import anatomical_axes, roll_for_image_up

    ax = anatomical_axes(axes_ct)
    names = list(ax) + list(_OPPOSITE)
    if image_up not in names:
        raise PlanningError(f"image_up must be one of {', '.join(names)}, got {image_up!r}")
    for name in (image_up, "anterior", "right"):
        sign = -1.0 if name in _OPPOSITE else 1.0
        up_ct = sign * ax[_OPPOSITE.get(name, name)]
        if abs(up_ct @ beam_ct) < 0.99:
            return roll_for_image_up(apply_direction(tracker_from_ct, beam_ct), apply_direction(tracker_from_ct, up_ct))
    raise PlanningError("no anatomical direction is across the beam")  # pragma: no cover - axes are orthogonal
