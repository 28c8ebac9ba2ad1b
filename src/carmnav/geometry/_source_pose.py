"""The paper's source pose [x, y, z, alpha, beta, gamma] (+ roll) and its conversion to ``tracker_from_source``.

alpha, beta, gamma are the direction angles of the central beam (source +z axis) with the tracker's x, y, z
axes, so the beam direction is ``(cos alpha, cos beta, cos gamma)``. They fix the beam, not the image roll.

Roll convention (documented in docs/conventions.md): the zero-roll source frame is the tracker frame turned by
the smallest rotation that takes tracker +z onto the beam. For a vertical beam going up (tube under the table,
the usual C-arm set-up) the zero-roll image columns (+x) run along tracker +x and rows (+y) along tracker +y. For
a beam going straight down (the one direction where the smallest rotation is not unique) the rotation of pi about
tracker +x is used. ``roll`` then turns the frame about the beam, right-handed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import GeometryError
from carmnav.geometry._transforms import check_rigid, make_transform

__all__ = ["SourcePose", "beam_frame", "source_pose_from_transform", "transform_from_source_pose"]


@dataclass(frozen=True)
class SourcePose:
    """Source position (mm, tracker frame), beam direction angles and roll (rad)."""

    x: float
    y: float
    z: float
    alpha: float
    beta: float
    gamma: float
    roll: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])

    @property
    def direction(self) -> np.ndarray:
        return np.cos([self.alpha, self.beta, self.gamma])

    def to_dict_deg(self) -> dict:
        """The plan-file form: ``x_mm ... gamma_deg, roll_deg``."""
        return {
            "x_mm": self.x,
            "y_mm": self.y,
            "z_mm": self.z,
            "alpha_deg": float(np.degrees(self.alpha)),
            "beta_deg": float(np.degrees(self.beta)),
            "gamma_deg": float(np.degrees(self.gamma)),
            "roll_deg": float(np.degrees(self.roll)),
        }


def _unit(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-12:
        raise GeometryError(f"beam direction {d.tolist()} is zero or not finite")
    return d / n


def beam_frame(direction, roll_rad: float = 0.0) -> np.ndarray:
    """3x3 rotation ``tracker_from_source`` whose +z column is the unit beam ``direction``, with ``roll_rad``."""
    d = _unit(direction)
    # Axis-angle form R = c I + s [a]x + (1 - c) a a^T with c = d_z, s = |z x d| and unit axis a = z x d / s.
    # Every term is computed without cancellation, so R stays orthonormal to rounding even for beams just off
    # straight down (the Rodrigues form with 1 / (1 + c) loses about 1e-6 of orthonormality at 1e-5 rad).
    c = float(d[2])
    s = float(np.hypot(d[0], d[1]))
    if s == 0.0:
        r0 = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        a = np.array([-d[1], d[0], 0.0]) / s
        ax = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        r0 = c * np.eye(3) + s * ax + (1.0 - c) * np.outer(a, a)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    roll_about_z = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
    return r0 @ roll_about_z


def transform_from_source_pose(pose: SourcePose) -> np.ndarray:
    """``tracker_from_source`` from a :class:`SourcePose`."""
    try:
        vals = np.array([pose.x, pose.y, pose.z, pose.alpha, pose.beta, pose.gamma, pose.roll], dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"source pose values must be numbers, got {pose}") from None
    if not np.all(np.isfinite(vals)):
        raise GeometryError(f"source pose contains NaN or infinite values: {vals.tolist()}")
    d = pose.direction
    if abs(np.linalg.norm(d) - 1.0) > 1e-3:
        raise GeometryError(
            "direction angles must satisfy cos^2(alpha) + cos^2(beta) + cos^2(gamma) = 1, got "
            f"{np.linalg.norm(d) ** 2:.4f}"
        )
    return make_transform(beam_frame(d, pose.roll), pose.position)


def source_pose_from_transform(tracker_from_source: np.ndarray) -> SourcePose:
    """Inverse of :func:`transform_from_source_pose` (roll in (-pi, pi])."""
    t = check_rigid(tracker_from_source, "tracker_from_source")
    d = t[:3, 2] / np.linalg.norm(t[:3, 2])
    r0 = beam_frame(d, 0.0)
    rel = r0.T @ t[:3, :3]  # rotation about z by roll
    roll = float(np.arctan2(rel[1, 0], rel[0, 0]))
    alpha, beta, gamma = np.arccos(np.clip(d, -1.0, 1.0))
    return SourcePose(*map(float, t[:3, 3]), float(alpha), float(beta), float(gamma), roll)
