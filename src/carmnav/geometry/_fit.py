"""Point-set registration in closed form: Kabsch (rigid) and Umeyama (similarity), weighted."""

from __future__ import annotations

import numpy as np

from carmnav.errors import GeometryError

__all__ = ["fit_rigid", "fit_similarity"]


def _weighted_umeyama(p_a, p_b, weights, with_scale: bool):
    p_a = np.asarray(p_a, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    if p_a.shape != p_b.shape or p_a.ndim != 2 or p_a.shape[1] != 3:
        raise GeometryError(f"point sets must both be (N, 3), got {p_a.shape} and {p_b.shape}")
    n = p_a.shape[0]
    if n < 3:
        raise GeometryError(f"need at least 3 point pairs to fit a transform, got {n}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(n)
    if np.any(w < 0) or w.sum() <= 0 or not np.all(np.isfinite(w)):
        raise GeometryError("weights must be finite, non-negative and not all zero")
    if not (np.all(np.isfinite(p_a)) and np.all(np.isfinite(p_b))):
        raise GeometryError("point sets contain NaN or infinite values")
    w = w / w.sum()
    mu_a = w @ p_a
    mu_b = w @ p_b
    qa = p_a - mu_a
    qb = p_b - mu_b
    cov = (qa * w[:, None]).T @ qb
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    if d == 0:
        d = 1.0
    signs = np.array([1.0, 1.0, d])
    rot = u @ np.diag(signs) @ vt
    if with_scale:
        var_b = np.sum(w * np.sum(qb**2, axis=1))
        if var_b <= 0:
            raise GeometryError("the source points are all identical; a similarity cannot be fitted")
        scale = float(np.sum(s * signs) / var_b)
    else:
        scale = 1.0
    t = np.eye(4)
    t[:3, :3] = scale * rot
    t[:3, 3] = mu_a - scale * rot @ mu_b
    return t, scale


def fit_rigid(p_a, p_b, weights=None) -> np.ndarray:
    """Least-squares rigid ``a_from_b`` with ``p_a ~= a_from_b @ p_b`` (Kabsch, weighted).

    p_a, p_b : ndarray (N, 3), corresponding points in frames a and b, mm.
    weights : ndarray (N,), optional non-negative weights.
    """
    return _weighted_umeyama(p_a, p_b, weights, with_scale=False)[0]


def fit_similarity(p_a, p_b, weights=None) -> tuple[np.ndarray, float]:
    """Least-squares similarity (Umeyama): ``p_a ~= s R p_b + t``; returns (4x4 with s R in the top-left, s)."""
    return _weighted_umeyama(p_a, p_b, weights, with_scale=True)
