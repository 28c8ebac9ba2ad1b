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

__all__ = ["SourcePose", "beam_frame", "beam_frames", "source_pose_from_transform", "transform_from_source_pose"]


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


def beam_frames(directions, roll_rad=0.0) -> np.ndarray:
    """Rotations ``tracker_from_source`` (M, 3, 3) whose +z columns are the unit beams ``directions`` (M, 3),
    each turned by its ``roll_rad`` (scalar or (M,)) about the beam. The one beam-frame formula of carmnav:
    :func:`beam_frame` and the planner's candidate batches both call it.

    Axis-angle form R = c I + s [a]x + (1 - c) a a^T with c = d_z, s = |z x d| and unit axis a = z x d / s.
    Every term is computed without cancellation, so R stays orthonormal to rounding even for beams just off
    straight down (the Rodrigues form with 1 / (1 + c) loses about 1e-6 of orthonormality at 1e-5 rad). For a
    vertical beam (s = 0) the axis is taken as tracker +x: the identity going up, a turn of pi about +x going down.
    """
    d = np.asarray(directions, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3:
        raise GeometryError(f"beam directions must be an (M, 3) array, got shape {d.shape}")
    n = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-12):
        k = int(np.flatnonzero(~(np.isfinite(n) & (n >= 1e-12)))[0])
        raise GeometryError(f"beam direction {d[k].tolist()} is zero or not finite")
    d = d / n[:, None]
    m = len(d)
    c = d[:, 2]
    s = np.hypot(d[:, 0], d[:, 1])
    vertical = s == 0.0
    s_safe = np.where(vertical, 1.0, s)
    a = np.zeros((m, 3))
    a[:, 0] = np.where(vertical, 1.0, -d[:, 1] / s_safe)
    a[:, 1] = np.where(vertical, 0.0, d[:, 0] / s_safe)
    ax = np.zeros((m, 3, 3))
    ax[:, 0, 2], ax[:, 1, 2] = a[:, 1], -a[:, 0]
    ax[:, 2, 0], ax[:, 2, 1] = -a[:, 1], a[:, 0]
    r0 = (c[:, None, None] * np.eye(3) + s[:, None, None] * ax
          + (1.0 - c)[:, None, None] * a[:, :, None] * a[:, None, :])
    roll = np.broadcast_to(np.asarray(roll_rad, dtype=float), (m,))
    cr, sr = np.cos(roll), np.sin(roll)
    rz = np.zeros((m, 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = cr, -sr, sr, cr, 1.0
    return r0 @ rz


def beam_frame(direction, roll_rad: float = 0.0) -> np.ndarray:
    """3x3 rotation ``tracker_from_source`` whose +z column is the unit beam ``direction``, with ``roll_rad``
    (one pose of :func:`beam_frames`)."""
    return beam_frames(_unit(direction)[None], float(roll_rad))[0]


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
