"""Rigid transforms as 4x4 float64 arrays named ``a_from_b`` (``p_a = a_from_b @ p_b``)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from carmnav.errors import GeometryError

__all__ = [
    "make_transform",
    "from_rotvec",
    "from_euler",
    "from_axis_angle",
    "translation",
    "invert",
    "apply",
    "apply_direction",
    "interpolate",
    "check_rigid",
    "rotation_angle",
]


def make_transform(rotation=None, translation_mm=None) -> np.ndarray:
    """Build ``a_from_b`` from a 3x3 rotation and a translation (mm, frame a).

    Either may be omitted (identity rotation, zero translation).
    """
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = np.asarray(rotation, dtype=float)
    if translation_mm is not None:
        t[:3, 3] = np.asarray(translation_mm, dtype=float).reshape(3)
    return t


def _finite(values, what: str, size: int | None = 3) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
        if size is not None:
            arr = arr.reshape(size)
    except (TypeError, ValueError):
        raise GeometryError(f"{what} must be {size} numbers, got {values!r}") from None
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{what} contains NaN or infinite values: {arr.tolist()}")
    return arr


def from_rotvec(rotvec_rad, translation_mm=None) -> np.ndarray:
    """Transform from a rotation vector (axis times angle, rad) and a translation (mm)."""
    rot = Rotation.from_rotvec(_finite(rotvec_rad, "rotation vector")).as_matrix()
    if translation_mm is not None:
        translation_mm = _finite(translation_mm, "translation")
    return make_transform(rot, translation_mm)


def from_euler(seq: str, angles_rad, translation_mm=None) -> np.ndarray:
    """Transform from Euler angles (rad) in scipy's ``seq`` convention (lower case: extrinsic, upper: intrinsic)."""
    angles = _finite(angles_rad, "Euler angles", size=None)
    try:
        rot = Rotation.from_euler(seq, angles).as_matrix()
    except ValueError as e:
        raise GeometryError(f"Euler sequence {seq!r} with angles {angles.tolist()} is invalid: {e}") from None
    if translation_mm is not None:
        translation_mm = _finite(translation_mm, "translation")
    return make_transform(rot, translation_mm)


def from_axis_angle(axis, angle_rad: float, translation_mm=None) -> np.ndarray:
    """Transform from a rotation of ``angle_rad`` about the (not necessarily unit) ``axis``."""
    axis = np.asarray(axis, dtype=float).reshape(3)
    n = np.linalg.norm(axis)
    if not np.isfinite(n) or n == 0:
        raise GeometryError(f"rotation axis {axis.tolist()} has no direction; give a non-zero finite axis")
    return from_rotvec(axis / n * float(angle_rad), translation_mm)


def translation(translation_mm) -> np.ndarray:
    """Pure translation (mm)."""
    return make_transform(None, translation_mm)


def invert(a_from_b: np.ndarray) -> np.ndarray:
    """``b_from_a`` for a rigid (or similarity) ``a_from_b``, computed without a general matrix inverse."""
    a_from_b = np.asarray(a_from_b, dtype=float)
    lin = a_from_b[..., :3, :3]
    scale2 = np.sum(lin[..., :, 0] ** 2, axis=-1)[..., None, None]
    inv_lin = np.swapaxes(lin, -1, -2) / scale2
    out = np.zeros_like(a_from_b)
    out[..., :3, :3] = inv_lin
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", inv_lin, a_from_b[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def apply(a_from_b: np.ndarray, p_b) -> np.ndarray:
    """Map points ``p_b`` (..., 3) in frame b to frame a."""
    p_b = np.asarray(p_b, dtype=float)
    return p_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def apply_direction(a_from_b: np.ndarray, d_b) -> np.ndarray:
    """Map direction vectors (..., 3) from frame b to frame a (rotation only)."""
    return np.asarray(d_b, dtype=float) @ a_from_b[:3, :3].T


def interpolate(a_from_b0: np.ndarray, a_from_b1: np.ndarray, t: float) -> np.ndarray:
    """Pose between two poses: rotation by slerp, translation linearly; ``t`` in [0, 1]."""
    t = float(t)
    if not 0.0 <= t <= 1.0:
        raise GeometryError(f"interpolation parameter t must be in [0, 1], got {t}")
    a_from_b0 = check_rigid(a_from_b0, "first pose")
    a_from_b1 = check_rigid(a_from_b1, "second pose")
    rots = Rotation.from_matrix(np.stack([a_from_b0[:3, :3], a_from_b1[:3, :3]]))
    rot = Slerp([0.0, 1.0], rots)([float(t)]).as_matrix()[0]
    trans = (1 - t) * a_from_b0[:3, 3] + t * a_from_b1[:3, 3]
    return make_transform(rot, trans)


def rotation_angle(a_from_b: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of the rotation part.

    Computed as ``atan2(|sin|, cos)`` from the antisymmetric part and the trace, so it keeps its relative
    precision near 0 (where ``arccos`` of the trace loses all digits below about 1e-8 rad).
    """
    r = np.asarray(a_from_b, dtype=float)[:3, :3]
    c = (np.trace(r) - 1.0) / 2.0
    s = 0.5 * np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.arctan2(s, c))


def check_rigid(a_from_b, name: str = "transform", tol: float = 1e-6) -> np.ndarray:
    """Validate and return a 4x4 rigid transform; raise :class:`GeometryError` naming ``name`` otherwise."""
    try:
        t = np.asarray(a_from_b, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} is not a numeric 4x4 matrix: {exc}") from None
    if t.shape != (4, 4):
        raise GeometryError(f"{name} must be a 4x4 matrix, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise GeometryError(f"{name} contains NaN or infinite values")
    if not np.allclose(t[3], [0, 0, 0, 1], atol=tol):
        raise GeometryError(f"{name} last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise GeometryError(
            f"{name} rotation part is not a proper rotation (det {np.linalg.det(r):.4g}); "
            "give a rigid transform (orthonormal, det +1)"
        )
    return t
