"""How registration and tracking errors move the ROI in the planned image and tilt the beam off the ROI normal.

Error model: the true CT pose is ``exp(xi) @ tracker_from_ct`` with xi = [rotation vector (rad), translation
(mm)] in the tracker frame (registration error, covariance ``cov_ct``); the achieved source pose is
``tracker_from_source @ exp(eta)`` with eta in the source frame (positioning/tracking error, ``cov_source``).
Outputs are propagated linearly (central finite differences, 12 parameters) or by seeded sampling.
"""

from __future__ import annotations

import numpy as np

from carmnav.geometry import apply, apply_direction, from_rotvec

__all__ = ["plan_uncertainty"]


def _se3(x):
    return from_rotvec(x[:3], x[3:])


def _outputs(x, plan, tracker_from_ct, roi_centre_ct, roi_normal_ct):
    xi, eta = x[:6], x[6:]
    t_ct = _se3(xi) @ tracker_from_ct
    t_src = plan.tracker_from_source @ _se3(eta)
    proj = plan.projector.with_pose(t_src)
    uv = proj.project(apply(t_ct, roi_centre_ct))[0]
    out = [uv[0], uv[1]]
    if roi_normal_ct is not None:
        n = apply_direction(t_ct, roi_normal_ct)
        b = t_src[:3, 2]
        planned = apply_direction(tracker_from_ct, roi_normal_ct)
        # angle of the beam off the ROI normal, relative to the planned angle (signed components in 2 axes)
        e1, e2 = plan.tracker_from_source[:3, 0], plan.tracker_from_source[:3, 1]
        d = (n - planned) - (b - plan.tracker_from_source[:3, 2])
        out += [d @ e1, d @ e2]
    return np.array(out)


def plan_uncertainty(plan, tracker_from_ct, roi_centre_ct, cov_ct=None, cov_source=None, roi_normal_ct=None,
                     method: str = "linear", n_samples: int = 2000, seed: int = 0) -> dict:
    """Predicted error of the planned image.

    plan : a :class:`carmnav.planning.Plan`.
    tracker_from_ct : the registered CT pose; roi_centre_ct (3,), roi_normal_ct (3,) optional, CT frame.
    cov_ct, cov_source : (6, 6) covariances of [rotvec rad, translation mm] (None: zero).
    method : "linear" (first-order propagation) or "sampling" (``n_samples`` seeded draws).

    Returns a dict: ``roi_shift_px_cov`` (2, 2), ``roi_shift_px_std`` (u, v), ``roi_shift_px_95`` (radius holding
    95 % of the shifts under a Gaussian model), ``roi_shift_mm_at_roi_std`` (the same in mm at the ROI plane),
    and ``beam_angle_std_deg`` (beam tilt relative to the ROI normal) when a normal is given.
    """
    cov = np.zeros((12, 12))
    if cov_ct is not None:
        cov[:6, :6] = np.asarray(cov_ct, dtype=float)
    if cov_source is not None:
        cov[6:, 6:] = np.asarray(cov_source, dtype=float)
    c_ct = np.asarray(roi_centre_ct, dtype=float)
    n_ct = None if roi_normal_ct is None else np.asarray(roi_normal_ct, dtype=float) / np.linalg.norm(roi_normal_ct)
    f0 = _outputs(np.zeros(12), plan, tracker_from_ct, c_ct, n_ct)
    if method == "linear":
        jac = np.empty((len(f0), 12))
        for k in range(12):
            h = 1e-6 if k % 6 < 3 else 1e-3
            dx = np.zeros(12)
            dx[k] = h
            jac[:, k] = (_outputs(dx, plan, tracker_from_ct, c_ct, n_ct) -
                         _outputs(-dx, plan, tracker_from_ct, c_ct, n_ct)) / (2 * h)
        cov_out = jac @ cov @ jac.T
    elif method == "sampling":
        rng = np.random.default_rng(seed)
        xs = rng.multivariate_normal(np.zeros(12), cov, size=n_samples, method="cholesky" if np.all(
            np.linalg.eigvalsh(cov) > 0) else "eigh")
        fs = np.array([_outputs(x, plan, tracker_from_ct, c_ct, n_ct) for x in xs])
        cov_out = np.cov((fs - f0).T, bias=True) if len(f0) > 1 else np.var(fs - f0)
    else:
        raise ValueError(f"method must be 'linear' or 'sampling', got {method!r}")
    cov_px = cov_out[:2, :2]
    mag = float(plan.projector.sdd_mm / plan.distance_mm)
    sr, sc = plan.projector.pixel_spacing_mm
    std_px = np.sqrt(np.diag(cov_px))
    out = {
        "roi_shift_px_cov": cov_px,
        "roi_shift_px_std": std_px,
        "roi_shift_px_95": float(np.sqrt(np.linalg.eigvalsh(cov_px).max() * 5.991)),
        "roi_shift_mm_at_roi_std": std_px * np.array([sc, sr]) / mag,
        "method": method,
    }
    if n_ct is not None:
        ang = np.sqrt(np.trace(cov_out[2:4, 2:4]))
        out["beam_angle_std_deg"] = float(np.degrees(ang))
    return out
