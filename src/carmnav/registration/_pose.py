"""Pose parametrisation: a left perturbation in the tracker frame about the target centre.

``pose(x) = C @ M(x) @ C^-1 @ tracker_from_ct_ref`` with ``C`` the translation to the target centre ``c`` (tracker
frame, mm) and ``M(x) = [[R(rotvec), t], [0, 1]]``, x = [rotvec (rad, 3), t (mm, 3)]. Rotating about the target
rather than the CT origin decouples rotation from translation. The optimiser works in *scaled* parameters
``s = [rotvec * radius_mm, t]`` (all in mm: a rotation's displacement at the target's radius).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["perturb", "perturb_batch", "offset_params", "skew", "cov_about_origin"]


def skew(v) -> np.ndarray:
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def perturb_batch(tracker_from_ct_ref: np.ndarray, x: np.ndarray, centre_tracker: np.ndarray) -> np.ndarray:
    """(B, 4, 4) poses for parameters x (B, 6) = [rotvec rad, translation mm] about ``centre_tracker`` (3,)."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    rot = Rotation.from_rotvec(x[:, :3]).as_matrix()
    c = np.asarray(centre_tracker, dtype=float)
    m = np.tile(np.eye(4), (len(x), 1, 1))
    m[:, :3, :3] = rot
    m[:, :3, 3] = c - rot @ c + x[:, 3:]
    return m @ tracker_from_ct_ref


def perturb(tracker_from_ct_ref: np.ndarray, x, centre_tracker) -> np.ndarray:
    """One pose (4, 4) for parameters x (6,); see :func:`perturb_batch`."""
    return perturb_batch(tracker_from_ct_ref, np.asarray(x, dtype=float)[None], centre_tracker)[0]


def offset_params(tracker_from_ct: np.ndarray, tracker_from_ct_ref: np.ndarray, centre_tracker) -> np.ndarray:
    """The x (6,) with ``perturb(ref, x, c) == tracker_from_ct`` (rotvec rad, translation mm)."""
    d = tracker_from_ct @ np.linalg.inv(tracker_from_ct_ref)
    rot = d[:3, :3]
    c = np.asarray(centre_tracker, dtype=float)
    t = d[:3, 3] - c + rot @ c
    return np.r_[Rotation.from_matrix(rot).as_rotvec(), t]


def cov_about_origin(cov_centre: np.ndarray, centre_tracker) -> np.ndarray:
    """Covariance (6, 6) of a left perturbation about the tracker origin from one about ``centre_tracker``.

    About c: p' = R (p - c) + c + t; about the origin: p' = R p + t' with t' = t + c x rotvec (to first order).
    """
    j = np.eye(6)
    j[3:, :3] = skew(centre_tracker)
    return j @ cov_centre @ j.T
