"""Pose errors of a reached source against the plan, and the time model shared by the positioning settings."""

from __future__ import annotations

import numpy as np

__all__ = ["source_errors", "roll_error_deg", "EXPOSURE_TIME_S", "JOINT_SPEEDS"]

EXPOSURE_TIME_S = 5.0
"""Simulated time per exposure (s): staff step back, the shot, the image read on the monitor."""
JOINT_SPEEDS = np.array([250.0, 250.0, np.radians(15.0), 60.0, np.radians(10.0), 60.0, np.radians(20.0),
                         np.radians(20.0)])
"""Joint speeds of a person moving the C-arm (mm/s, rad/s), those of :class:`carmnav.guidance.SimulatedOperator`."""


def source_errors(tracker_from_source, tracker_from_source_plan) -> tuple[float, float]:
    """(focal-spot distance mm, central-beam angle deg) of a source pose (4, 4) from the planned one (4, 4)."""
    a, b = np.asarray(tracker_from_source, float), np.asarray(tracker_from_source_plan, float)
    e_mm = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    e_deg = float(np.degrees(np.arccos(np.clip(a[:3, 2] @ b[:3, 2], -1.0, 1.0))))
    return e_mm, e_deg


def roll_error_deg(tracker_from_source, tracker_from_source_plan) -> float:
    """The image roll (deg, unsigned) of a source pose (4, 4) against the planned one: the angle between their
    detector column axes (+x) after turning the pose's beam onto the planned beam (the shortest rotation). A
    5-DoF (beam-only) target leaves it free."""
    from scipy.spatial.transform import Rotation

    a, b = np.asarray(tracker_from_source, float), np.asarray(tracker_from_source_plan, float)
    za, zb = a[:3, 2], b[:3, 2]
    axis = np.cross(za, zb)
    s, c = np.linalg.norm(axis), float(np.clip(za @ zb, -1.0, 1.0))
    r = np.eye(3) if s < 1e-12 else Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
    xa = r @ a[:3, 0]
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(xa, b[:3, 0])), xa @ b[:3, 0])))
