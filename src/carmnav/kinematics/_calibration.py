"""Calibration from tracked markers: the direct least-squares ellipse fit (Fitzgibbon, in the numerically stable
form of Halir and Flusser), plane and circle fits, the orbital-sweep fit, and identification of the device
parameters (link lengths, column offset, joint zeros) from tracked source poses at known joint readings by
nonlinear least squares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from carmnav.errors import InputError
from carmnav.geometry import fit_rigid
from carmnav.kinematics._kernels import fk_batch
from carmnav.kinematics._profile import JOINT_NAMES, Device

__all__ = ["Ellipse", "fit_ellipse", "fit_plane", "fit_circle", "OrbitalFit", "fit_orbital_sweep",
           "CalibrationResult", "identify_parameters", "PARAMETER_INDEX", "DEFAULT_PARAMETERS"]


def _points(p, dim, name, n_min):
    try:
        p = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an (N, {dim}) array of numbers") from None
    if p.ndim != 2 or p.shape[1] != dim:
        raise InputError(f"{name} must be an (N, {dim}) array, got shape {p.shape}")
    if p.shape[0] < n_min:
        raise InputError(f"{name}: need at least {n_min} points, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} contains NaN or infinite values")
    return p


@dataclass(frozen=True)
class Ellipse:
    """centre (2,), semi_axes (a >= b) in input units, angle of the major axis (rad), conic (6,) coefficients of
    a x^2 + b xy + c y^2 + d x + e y + f = 0, rms algebraic-to-geometric residual (approximate distance)."""

    centre: np.ndarray
    semi_axes: tuple[float, float]
    angle: float
    conic: np.ndarray
    rms: float


def fit_ellipse(xy) -> Ellipse:
    """Direct least-squares ellipse fit (Fitzgibbon, Pilu, Fisher 1999; Halir and Flusser 1998) to (N, 2) points,
    N >= 6. The constraint 4ac - b^2 = 1 guarantees an ellipse."""
    xy = _points(xy, 2, "ellipse points", 6)
    mu = xy.mean(axis=0)
    s = max(float(np.abs(xy - mu).max()), 1e-300)
    x, y = ((xy - mu) / s).T
    d1 = np.column_stack([x * x, x * y, y * y])
    d2 = np.column_stack([x, y, np.ones_like(x)])
    s1, s2, s3 = d1.T @ d1, d1.T @ d2, d2.T @ d2
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError:
        raise InputError("ellipse points are degenerate (collinear or repeated)") from None
    m = s1 + s2 @ t
    m = np.array([m[2] / 2.0, -m[1], m[0] / 2.0])
    w, v = np.linalg.eig(m)
    v = np.real(v)
    cond = 4 * v[0] * v[2] - v[1] ** 2
    ok = np.flatnonzero(cond > 0)
    if ok.size == 0:
        raise InputError("no ellipse fits these points (they may lie on a line or a hyperbola)")
    a1 = v[:, ok[np.argmin(np.abs(np.real(w[ok])))]]
    conic_n = np.concatenate([a1, t @ a1])
    # undo the normalisation x' = (x - mu) / s
    a, b, c, d, e, f = conic_n
    a, b, c, d, e = a / s**2, b / s**2, c / s**2, d / s, e / s
    mx, my = mu
    conic = np.array([
        a, b, c,
        d - 2 * a * mx - b * my,
        e - 2 * c * my - b * mx,
        a * mx * mx + b * mx * my + c * my * my - d * mx - e * my + f,
    ])
    conic = conic / np.linalg.norm(conic)
    return _ellipse_from_conic(conic, xy)


def _ellipse_from_conic(conic, xy) -> Ellipse:
    a, b, c, d, e, f = conic
    mat = np.array([[a, b / 2], [b / 2, c]])
    centre = np.linalg.solve(mat, [-d / 2, -e / 2])
    f0 = f + 0.5 * (d * centre[0] + e * centre[1])
    w, v = np.linalg.eigh(mat)
    axes = np.sqrt(np.abs(-f0 / w))
    i = int(np.argmax(axes))
    angle = float(np.arctan2(v[1, i], v[0, i]))
    angle = (angle + np.pi / 2) % np.pi - np.pi / 2
    # approximate geometric residual: algebraic value over gradient norm
    x, y = xy.T
    val = a * x * x + b * x * y + c * y * y + d * x + e * y + f
    gx, gy = 2 * a * x + b * y + d, b * x + 2 * c * y + e
    rms = float(np.sqrt(np.mean((val / np.maximum(np.hypot(gx, gy), 1e-300)) ** 2)))
    return Ellipse(centre, (float(axes.max()), float(axes.min())), angle, conic, rms)


def fit_plane(points):
    """Least-squares plane through (N, 3) points: (centroid (3,), unit normal (3,), rms distance)."""
    p = _points(points, 3, "plane points", 3)
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[2]
    return c, n, float(s[2] / np.sqrt(p.shape[0]))


def _plane_basis(n):
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def fit_circle(points):
    """Circle through (N, 3) points: plane fit, algebraic (Kasa) circle in the plane, then geometric least
    squares. Returns (centre (3,), unit normal (3,), radius, rms distance to the circle)."""
    p = _points(points, 3, "circle points", 3)
    c0, n, _ = fit_plane(p)
    u, v = _plane_basis(n)
    xy = np.column_stack([(p - c0) @ u, (p - c0) @ v])
    a = np.column_stack([2 * xy, np.ones(len(xy))])
    sol, *_ = np.linalg.lstsq(a, (xy**2).sum(axis=1), rcond=None)
    cx, cy = sol[:2]
    r0 = np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
    centre0 = c0 + cx * u + cy * v

    def resid(x):
        cen, nn, r = x[:3], x[3:6] / np.linalg.norm(x[3:6]), x[6]
        d = p - cen
        h = d @ nn
        rad = np.linalg.norm(d - np.outer(h, nn), axis=1)
        return np.concatenate([rad - r, h])

    res = least_squares(resid, np.concatenate([centre0, n, [r0]]))
    cen, nn, r = res.x[:3], res.x[3:6] / np.linalg.norm(res.x[3:6]), float(res.x[6])
    rms = float(np.sqrt(np.mean(resid(res.x) ** 2) * 2))
    return cen, nn, r, rms


@dataclass(frozen=True)
class OrbitalFit:
    """The ellipse of a marker's trajectory during an orbital sweep, in 3D.

    centre (3,) mm: the orbital centre (tracker frame); normal (3,): the orbital axis direction; semi_axes (2,)
    mm; major_axis (3,): unit direction of the major axis; radius_mm: mean of the semi-axes; plane_rms_mm and
    ellipse_rms_mm: residuals."""

    centre: np.ndarray
    normal: np.ndarray
    semi_axes: tuple[float, float]
    major_axis: np.ndarray
    radius_mm: float
    plane_rms_mm: float
    ellipse_rms_mm: float


def fit_orbital_sweep(p_tracker) -> OrbitalFit:
    """Plane fit, then Fitzgibbon's ellipse in that plane, of (N, 3) tracked marker positions (mm)."""
    p = _points(p_tracker, 3, "marker trajectory", 6)
    c0, n, prms = fit_plane(p)
    u, v = _plane_basis(n)
    e = fit_ellipse(np.column_stack([(p - c0) @ u, (p - c0) @ v]))
    centre = c0 + e.centre[0] * u + e.centre[1] * v
    major = np.cos(e.angle) * u + np.sin(e.angle) * v
    return OrbitalFit(centre, n, e.semi_axes, major, float(np.mean(e.semi_axes)), prms, e.rms)


PARAMETER_INDEX = {"a1_mm": 0, "a2_mm": 1, "a3_mm": 2, "a4_mm": 3, "column_x_mm": 4, "column_y_mm": 5,
                   "column_z_mm": 6, **{f"zero_{n}": 8 + i for i, n in enumerate(JOINT_NAMES)}}
# identifiable from a fixed base with tracker_from_base unknown (the column offset and the lift, swivel and
# horizontal zeros are absorbed by tracker_from_base and a1)
DEFAULT_PARAMETERS = ("a1_mm", "a2_mm", "a3_mm", "a4_mm", "zero_angular", "zero_orbital")


@dataclass
class CalibrationResult:
    """Identified device, tracker_from_base (4x4), per-pose residuals (mm, rad), their RMS, the estimates and
    their standard deviations (from the Jacobian at the solution) by parameter name."""

    device: Device
    tracker_from_base: np.ndarray
    residuals_mm: np.ndarray
    residuals_rad: np.ndarray
    rms_mm: float
    rms_rad: float
    estimates: dict
    std: dict


def identify_parameters(device: Device, q_readings, tracker_from_source, parameters=DEFAULT_PARAMETERS,
                        tracker_from_base=None, orientation_length_mm: float = 1000.0) -> CalibrationResult:
    """Identify device parameters from N tracked source poses ``tracker_from_source`` (N, 4, 4) at joint
    readings ``q_readings`` (N, 8) (mm, rad), by nonlinear least squares on position (mm) and orientation
    (rad, weighted by ``orientation_length_mm``) residuals. ``tracker_from_base`` is estimated too unless given.
    Parameters by name (PARAMETER_INDEX); angles of joint zeros in rad."""
    q = np.asarray(q_readings, dtype=float)
    tm = np.asarray(tracker_from_source, dtype=float)
    if q.ndim != 2 or q.shape[1] != 8 or tm.shape != (q.shape[0], 4, 4):
        raise InputError(f"need q_readings (N, 8) and tracker_from_source (N, 4, 4); got {q.shape}, {tm.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tm))):
        raise InputError("calibration data contain NaN or infinite values")
    unknown = [p for p in parameters if p not in PARAMETER_INDEX]
    if unknown:
        raise InputError(f"unknown calibration parameters {unknown}; choose from {sorted(PARAMETER_INDEX)}")
    idx = np.array([PARAMETER_INDEX[p] for p in parameters], dtype=int)
    n_unknown = len(idx) + (6 if tracker_from_base is None else 0)
    if 6 * q.shape[0] < n_unknown + 1:
        raise InputError(f"{q.shape[0]} poses are too few for {n_unknown} unknowns; record more poses")
    prm0 = device.params.copy()
    if tracker_from_base is None:
        pred = fk_batch(q, prm0)
        pts_b = np.concatenate([pred[:, :3, 3], pred[:, :3, 3] + 100 * pred[:, :3, 2]])
        pts_t = np.concatenate([tm[:, :3, 3], tm[:, :3, 3] + 100 * tm[:, :3, 2]])
        t0 = fit_rigid(pts_t, pts_b)
        x_pose = np.concatenate([Rotation.from_matrix(t0[:3, :3]).as_rotvec(), t0[:3, 3]])
    else:
        t_fixed = np.asarray(tracker_from_base, dtype=float)
        x_pose = np.zeros(0)

    def unpack(x):
        prm = prm0.copy()
        prm[idx] = x[: len(idx)]
        if tracker_from_base is None:
            tb = np.eye(4)
            tb[:3, :3] = Rotation.from_rotvec(x[len(idx): len(idx) + 3]).as_matrix()
            tb[:3, 3] = x[len(idx) + 3:]
        else:
            tb = t_fixed
        return prm, tb

    def resid(x):
        prm, tb = unpack(x)
        pred = tb @ fk_batch(q, prm)
        ep = pred[:, :3, 3] - tm[:, :3, 3]
        rel = np.einsum("nji,njk->nik", tm[:, :3, :3], pred[:, :3, :3])
        eo = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], 1)
        return np.concatenate([ep.ravel(), 0.5 * orientation_length_mm * eo.ravel()])

    x0 = np.concatenate([prm0[idx], x_pose])
    res = least_squares(resid, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
    prm, tb = unpack(res.x)
    pred = tb @ fk_batch(q, prm)
    r_mm = np.linalg.norm(pred[:, :3, 3] - tm[:, :3, 3], axis=1)
    rel = np.einsum("nji,njk->nik", tm[:, :3, :3], pred[:, :3, :3])
    r_rad = np.arccos(np.clip(0.5 * (np.trace(rel, axis1=1, axis2=2) - 1), -1, 1))
    dof = max(res.fun.size - res.x.size, 1)
    sigma2 = float(res.fun @ res.fun) / dof
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac) * sigma2
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        std = np.full(res.x.size, np.inf)
    names = list(parameters)
    est = {n: float(prm[i]) for n, i in zip(names, idx, strict=True)}
    sd = {n: float(std[k]) for k, n in enumerate(names)}
    links = dict(a1_mm=prm[0], a2_mm=prm[1], a3_mm=prm[2], a4_mm=prm[3], column_offset_mm=tuple(prm[4:7]),
                 zeros=prm[8:16].copy())
    new = device.with_params(**links)
    return CalibrationResult(new, tb, r_mm, r_rad, float(np.sqrt(np.mean(r_mm**2))),
                             float(np.sqrt(np.mean(r_rad**2))), est, sd)
