"""Rigid bodies from tracked markers: the body model, the Kabsch fit with its residual, and the paper's source
frame from three markers on the source housing.

A body whose markers are seen too rarely (fewer than ``min_markers``) or that fit badly (RMS residual above
``max_rms_mm``) is reported *missing*, with the reason; its pose is never guessed from an older frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.errors import GeometryError, InputError
from carmnav.geometry import fit_rigid, make_transform

__all__ = ["RigidBody", "BodyPose", "fit_body", "source_frame_from_markers"]


@dataclass(frozen=True, eq=False)
class RigidBody:
    """A tracked rigid body: its marker ids and their positions in the body's own frame.

    name : the body's name (e.g. "cart", "source").
    marker_ids : (N,) marker names, N >= 3.
    p_body : ndarray (N, 3), marker centres in the body frame, mm.
    min_markers : the fewest markers a pose is fitted from (>= 3).
    max_rms_mm : a fit with a larger RMS marker residual is reported missing (a swapped or reflected marker).
    """

    name: str
    marker_ids: tuple[str, ...]
    p_body: np.ndarray
    min_markers: int = 3
    max_rms_mm: float = 2.0
    _index: dict = field(init=False, repr=False)

    def __post_init__(self):
        p = np.array(self.p_body, dtype=float)
        ids = tuple(str(i) for i in self.marker_ids)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != len(ids):
            raise InputError(f"body {self.name!r}: p_body must be (N, 3) with one row per marker id, got {p.shape} "
                             f"for {len(ids)} ids")
        if len(set(ids)) != len(ids):
            raise InputError(f"body {self.name!r}: marker ids must be unique, got {list(ids)}")
        if self.min_markers < 3 or len(ids) < self.min_markers:
            raise InputError(f"body {self.name!r}: needs min_markers >= 3 and at least that many markers "
                             f"(min_markers={self.min_markers}, {len(ids)} markers)")
        if not np.all(np.isfinite(p)):
            raise InputError(f"body {self.name!r}: marker positions must be finite")
        if np.linalg.matrix_rank(p - p.mean(axis=0), tol=1.0) < 2:
            raise InputError(f"body {self.name!r}: its markers are collinear; a rigid pose needs a triangle")
        p.setflags(write=False)
        object.__setattr__(self, "p_body", p)
        object.__setattr__(self, "marker_ids", ids)
        object.__setattr__(self, "_index", {k: i for i, k in enumerate(ids)})


@dataclass(frozen=True)
class BodyPose:
    """One body in one tracker frame.

    name : the body's name; timestamp_s : when the markers were captured (the tracker's clock), s.
    tracker_from_body : (4, 4) pose, or None when the body is missing.
    rms_mm : RMS distance between the seen markers and the fitted model, mm (NaN when missing).
    n_markers : markers of the body seen in this frame.
    reason : why the body is missing ("" when it is not).
    """

    name: str
    timestamp_s: float
    tracker_from_body: np.ndarray | None
    rms_mm: float
    n_markers: int
    reason: str = ""

    @property
    def missing(self) -> bool:
        return self.tracker_from_body is None


def fit_body(body: RigidBody, markers: dict, timestamp_s: float) -> BodyPose:
    """Fit ``body`` to the markers of one frame (Kabsch, :func:`carmnav.geometry.fit_rigid`).

    markers : {marker id: (3,) position in the tracker frame, mm}; markers of other bodies are ignored, a NaN
        position counts as not seen.
    Returns a :class:`BodyPose`; missing (with the reason) when fewer than ``body.min_markers`` are seen, when the
    seen ones are (nearly) collinear, or when the RMS residual exceeds ``body.max_rms_mm``.
    """
    rows, seen = [], []
    for mid, i in body._index.items():
        p = markers.get(mid)
        if p is None:
            continue
        p = np.asarray(p, dtype=float).reshape(3)
        if np.all(np.isfinite(p)):
            rows.append(i)
            seen.append(p)
    n = len(rows)
    if n < body.min_markers:
        return BodyPose(body.name, timestamp_s, None, float("nan"), n,
                        f"{n} of {len(body.marker_ids)} markers seen, {body.min_markers} needed")
    p_model = body.p_body[rows]
    # the full set was checked when the body was made; a subset may be (nearly) collinear
    if n < len(body.marker_ids) and np.linalg.matrix_rank(p_model - p_model.mean(axis=0), tol=1.0) < 2:
        return BodyPose(body.name, timestamp_s, None, float("nan"), n, "the seen markers are collinear")
    p_seen = np.array(seen)
    try:
        t = fit_rigid(p_seen, p_model)
    except GeometryError as e:
        return BodyPose(body.name, timestamp_s, None, float("nan"), n, str(e))
    r = p_seen - (p_model @ t[:3, :3].T + t[:3, 3])
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    if rms > body.max_rms_mm:
        return BodyPose(body.name, timestamp_s, None, rms, n,
                        f"marker residual {rms:.2f} mm exceeds {body.max_rms_mm:.2f} mm (a swapped or stray marker)")
    return BodyPose(body.name, timestamp_s, t, rms, n)


def source_frame_from_markers(s1, s2, s3) -> np.ndarray:
    """The paper's frame of the source housing from its markers S1, S2, S3 (tracker frame, mm):
    origin at the midpoint of S1S2, +z from S1 towards S2, +x along the direction from the origin to S3 made
    perpendicular to z (Gram-Schmidt), +y = z x x. Returns ``tracker_from_housing`` (4, 4).

    s1, s2, s3 : (3,) marker centres in the tracker frame, mm. Raises GeometryError when S1 = S2 or S3 lies on
    the line S1S2 (no frame).
    """
    s1, s2, s3 = (np.asarray(s, dtype=float).reshape(3) for s in (s1, s2, s3))
    if not (np.all(np.isfinite(s1)) and np.all(np.isfinite(s2)) and np.all(np.isfinite(s3))):
        raise GeometryError("source markers must be finite")
    origin = 0.5 * (s1 + s2)
    z = s2 - s1
    nz = np.linalg.norm(z)
    if nz < 1e-6:
        raise GeometryError("source markers S1 and S2 coincide; the source frame's z axis is undefined")
    z = z / nz
    x = s3 - origin
    x = x - (x @ z) * z
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        raise GeometryError("source marker S3 lies on the line S1S2; the source frame's x axis is undefined")
    x = x / nx
    return make_transform(np.column_stack([x, np.cross(z, x), z]), origin)
