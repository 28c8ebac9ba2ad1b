"""Beam directions for the standard views, from the ROI's anatomy in the CT frame (RAS+).

Every function returns a unit beam direction (source towards detector) in the CT frame; the caller maps it to the
tracker with ``tracker_from_ct``. Sign rules (documented in docs/planning.md): the AP family puts the source
posterior-to-anterior-wise on the side given by ``source_side`` ("anterior" or "posterior"); lateral views put the
source on ``source_side`` "left" or "right".
"""

from __future__ import annotations

import numpy as np

from carmnav.planning._request import PlanningError

__all__ = ["VIEW_KINDS", "anatomical_axes", "roll_for_image_up", "view_direction"]

VIEW_KINDS = ("normal", "ap", "lateral", "oblique", "bullseye", "needle_progression")
_RAS = np.eye(3)


def _unit(v, name):
    v = np.asarray(v, dtype=float).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise PlanningError(f"{name} must be a non-zero finite 3-vector, got {v.tolist()}")
    return v / n


def anatomical_axes(axes_ct: np.ndarray) -> dict[str, np.ndarray]:
    """Match an ROI's principal axes (columns) to the anatomical directions "right", "anterior", "superior".

    Each axis is the principal axis closest to that CT direction, signed to point the same way, so a vertebra
    tilted by lordosis gets its own AP and SI axes.
    """
    axes = np.asarray(axes_ct, dtype=float)
    out = {}
    used: set[int] = set()
    for name, ref in (("right", _RAS[0]), ("anterior", _RAS[1]), ("superior", _RAS[2])):
        scores = [abs(axes[:, c] @ ref) if c not in used else -1 for c in range(3)]
        c = int(np.argmax(scores))
        used.add(c)
        a = axes[:, c]
        out[name] = a if a @ ref >= 0 else -a
    return out


def view_direction(kind: str, axes_ct: np.ndarray | None = None, *, normal_ct=None, angle_deg: float = 0.0,
                   tilt_deg: float = 0.0, axis_ct=None, source_side: str | None = None) -> np.ndarray:
    """Unit beam direction (CT frame) of a view.

    kind : "normal" (along ``normal_ct``), "ap" (source ``source_side`` "anterior" or default "posterior"...),
        "lateral", "oblique" (AP turned by ``angle_deg`` about the superior axis, towards the patient's left for
        positive angles, then tilted cranially by ``tilt_deg``), "bullseye" (along ``axis_ct``, e.g. a screw hole,
        so it appears as a circle), "needle_progression" (perpendicular to ``axis_ct``, the one closest to AP).
    axes_ct : (3, 3) principal axes of the ROI (columns), for the anatomical views; identity (the CT axes) if None.
    """
    if kind not in VIEW_KINDS:
        raise PlanningError(f"unknown view kind {kind!r}; use one of {', '.join(VIEW_KINDS)}")
    ax = anatomical_axes(np.eye(3) if axes_ct is None else axes_ct)
    if kind == "normal":
        if normal_ct is None:
            raise PlanningError("view 'normal' needs the ROI normal (normal_ct)")
        return _unit(normal_ct, "ROI normal")
    if kind in ("bullseye", "needle_progression") and axis_ct is None:
        raise PlanningError(f"view {kind!r} needs the axis (axis_ct: screw hole or needle direction)")
    if kind == "bullseye":
        return _unit(axis_ct, "bull's-eye axis")
    # AP family: beam from the source side through the patient. Default source anterior (tube under the table
    # for a prone patient, the usual spine set-up), so the beam runs anterior -> posterior.
    side = source_side or ("anterior" if kind != "lateral" else "right")
    if kind in ("ap", "oblique", "needle_progression"):
        if side not in ("anterior", "posterior"):
            raise PlanningError(f"source side for an AP view must be 'anterior' or 'posterior', got {side!r}")
        beam = -ax["anterior"] if side == "anterior" else ax["anterior"]
        if kind == "oblique":
            beam = _rotate(beam, ax["superior"], np.deg2rad(angle_deg) * (1 if side == "anterior" else -1))
            beam = _rotate(beam, np.cross(ax["superior"], beam), -np.deg2rad(tilt_deg))
        if kind == "needle_progression":
            n = _unit(axis_ct, "needle axis")
            perp = beam - (beam @ n) * n
            if np.linalg.norm(perp) < 1e-6:  # needle along AP: use the lateral axis instead
                perp = ax["right"] - (ax["right"] @ n) * n
            beam = perp
        return _unit(beam, "beam")
    if side not in ("left", "right"):
        raise PlanningError(f"source side for a lateral view must be 'left' or 'right', got {side!r}")
    return -ax["right"] if side == "right" else ax["right"]


def _rotate(v, axis, angle):
    axis = axis / np.linalg.norm(axis)
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * (axis @ v) * (1 - np.cos(angle))


def roll_for_image_up(beam_direction, up_direction) -> float:
    """Image roll (rad, the convention of :func:`carmnav.geometry.beam_frame`) that puts ``up_direction`` (same
    frame as the beam) at the top of the image: image rows (+v, source +y) then run opposite to it.

    Raises :class:`PlanningError` when ``up_direction`` is parallel to the beam (no "up" in that image)."""
    from carmnav.geometry import beam_frame

    b = _unit(beam_direction, "beam direction")
    up = _unit(up_direction, "image up direction")
    down = -(up - (up @ b) * b)
    if np.linalg.norm(down) < 1e-6:
        raise PlanningError("the image-up direction is parallel to the beam; choose another one")
    d = beam_frame(b, 0.0).T @ down
    return float(np.arctan2(-d[0], d[1]))
