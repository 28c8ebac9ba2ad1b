"""The spectral sum per pixel, compiled (numba, multithreaded), beside its plain NumPy reference.

For pixel p with masses ``a[p, m]`` (g/cm^2) and mass attenuation ``mu[m, e]`` (cm^2/g), both return
``out[p, j] = sum_e w[e, j] exp(-sum_m a[p, m] mu[m, e])`` for the weight columns ``w[:, j]`` (the detector's
first and second moments times the fluence).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["spectral_sum", "spectral_sum_reference"]


def spectral_sum_reference(a: np.ndarray, mu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """NumPy reference: a (P, M), mu (M, E), w (E, J) -> (P, J) float64."""
    return np.exp(-(np.asarray(a, dtype=np.float64) @ mu)) @ w


@numba.njit(parallel=True, fastmath=True, cache=True)
def _spectral_sum(a, mu, wt, out):
    """a (P, M), mu (M, E), wt (2, E) float32; out (P, 2) float32. fastmath lets the exp vectorise; float32
    keeps the sums to about 1e-6 relative (terms that underflow are below 1e-38 of the unattenuated ones)."""
    n_pix, n_mat = a.shape
    n_e = wt.shape[1]
    for p in numba.prange(n_pix):
        s = np.zeros(n_e, dtype=np.float32)  # the exponent per energy: contiguous loops that vectorise
        for m in range(n_mat):
            am = a[p, m]
            for e in range(n_e):
                s[e] += am * mu[m, e]
        acc0 = np.float32(0.0)
        acc1 = np.float32(0.0)
        for e in range(n_e):
            t = np.exp(-s[e])
            acc0 += t * wt[0, e]
            acc1 += t * wt[1, e]
        out[p, 0] = acc0
        out[p, 1] = acc1


def spectral_sum(a: np.ndarray, mu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Compiled :func:`spectral_sum_reference` in float32 (two weight columns): a (P, M), mu (M, E), w (E, 2);
    returns (P, 2) float64. The weights are scaled to 1 at their largest for the float32 sums, then back."""
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 2:
        return spectral_sum_reference(a, mu, w)
    scale = np.maximum(np.abs(w).max(axis=0), 1e-300)
    a32 = np.ascontiguousarray(a, dtype=np.float32)
    mu32 = np.ascontiguousarray(mu, dtype=np.float32)
    wt = np.ascontiguousarray((w / scale).T, dtype=np.float32)
    out = np.empty((a32.shape[0], 2), dtype=np.float32)
    _spectral_sum(a32, mu32, wt, out)
    return out.astype(np.float64) * scale
