"""The spectral sum per pixel, compiled (numba, multithreaded), beside its plain NumPy reference.

For pixel p with masses ``a[p, m]`` (g/cm^2) and mass attenuation ``mu[m, e]`` (cm^2/g), both return
``out[p, j] = sum_e w[e, j] exp(-sum_m a[p, m] mu[m, e])`` for the weight columns ``w[:, j]`` (the detector's
first and second moments times the fluence).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["spectral_sum", "spectral_sum_reference"]


def spectral_sum_reference(a: np.ndarray, mu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """NumPy reference: a (P, M), mu (M, E), w (E, J) -> (P, J) float64."""
    return np.exp(-(np.asarray(a, dtype=np.float64) @ mu)) @ w


_CHUNK = 256  # pixels per parallel task (one scratch row of exponents each)
_LOG2E = np.float32(1.4426950408889634)
_LN2_POWERS = tuple(np.float32(np.log(2.0) ** i / math.factorial(i)) for i in range(8))  # 2^f = sum c_i f^i


@numba.njit(cache=True, inline="always")
def _exp2_fraction(f):
    """2^f for f in [-0.5, 0.5], float32: the degree-7 Taylor polynomial of exp(f ln 2) (truncation below 6e-9
    relative, under float32 rounding), in Horner form so that it vectorises."""
    c = _LN2_POWERS
    return c[0] + f * (c[1] + f * (c[2] + f * (c[3] + f * (c[4] + f * (c[5] + f * (c[6] + f * c[7]))))))


_POW2_NEG = np.array([2.0**-k for k in range(127)], dtype=np.float32)  # 2^-k, k = 0..126 (normal float32)


@numba.njit(parallel=True, fastmath=True, cache=True)
def _spectral_sum(at, mu, wt, pow2, out):
    """at (M, P), mu (M, E), wt (2, E) float32; out (P, 2) float32. Float32 keeps the sums to about 1e-6
    relative. The pixels go in chunks; per energy, one loop over the chunk's pixels computes the exponent, exp(-x)
    as 2^-k 2^f (k = round(x log2 e) from the table ``pow2``, 2^f a polynomial) and both weighted sums: straight
    loops over contiguous pixels that vectorise (numba's own exp is a scalar call without Intel SVML). Exponents
    beyond 126 ln 2 are clamped there (terms below 1e-38 of the unattenuated ones)."""
    n_mat, n_pix = at.shape
    n_e = wt.shape[1]
    n_chunk = (n_pix + _CHUNK - 1) // _CHUNK
    for q in numba.prange(n_chunk):
        p0 = q * _CHUNK
        n = min(_CHUNK, n_pix - p0)
        acc0 = np.zeros(_CHUNK, dtype=np.float32)
        acc1 = np.zeros(_CHUNK, dtype=np.float32)
        x = np.empty(_CHUNK, dtype=np.float32)
        for e in range(n_e):
            x[:n] = 0.0
            for m in range(n_mat):
                me = mu[m, e]
                for i in range(n):
                    x[i] += at[m, p0 + i] * me
            w0 = wt[0, e]
            w1 = wt[1, e]
            for i in range(n):
                z = min(x[i] * _LOG2E, np.float32(126.0))  # -log2 of the transmission, >= 0
                k = np.int32(z + np.float32(0.5))  # round to nearest (truncation of a non-negative number)
                t = _exp2_fraction(np.float32(k) - z) * pow2[k]
                acc0[i] += t * w0
                acc1[i] += t * w1
        for i in range(n):
            out[p0 + i, 0] = acc0[i]
            out[p0 + i, 1] = acc1[i]


def spectral_sum(a: np.ndarray, mu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Compiled :func:`spectral_sum_reference` in float32 (two weight columns): a (P, M), mu (M, E), w (E, 2);
    returns (P, 2) float64. The weights are scaled to 1 at their largest for the float32 sums, then back."""
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 2:
        return spectral_sum_reference(a, mu, w)
    scale = np.maximum(np.abs(w).max(axis=0), 1e-300)
    a32 = np.ascontiguousarray(np.asarray(a).T, dtype=np.float32)  # (M, P): pixels contiguous
    mu32 = np.ascontiguousarray(mu, dtype=np.float32)
    wt = np.ascontiguousarray((w / scale).T, dtype=np.float32)
    out = np.empty((a32.shape[1], 2), dtype=np.float32)
    _spectral_sum(a32, mu32, wt, _POW2_NEG, out)
    return out.astype(np.float64) * scale
