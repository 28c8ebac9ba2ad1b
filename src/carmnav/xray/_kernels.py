"""The spectral sum per pixel, compiled (numba, multithreaded), beside its plain NumPy reference; and the last
per-pixel step of an exposure (clip and log) in one parallel pass.

For pixel p with masses ``a[p, m]`` (g/cm^2) and mass attenuation ``mu[m, e]`` (cm^2/g), both return
``out[p, j] = sum_e w[e, j] exp(-sum_m a[p, m] mu[m, e])`` for the weight columns ``w[:, j]`` (the detector's
first and second moments times the fluence).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["reading_and_log", "spectral_sum", "spectral_sum_reference"]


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


@numba.njit(parallel=True, fastmath=True, cache=True)
def _spectral_sum(ab, mu, wt, out):
    """ab (n_chunk, M, CHUNK) float32: the masses, each chunk of pixels a contiguous block; mu (M, E), wt (2, E)
    float32; out (n_chunk, 2, CHUNK) float32. Float32 keeps the sums to about 1e-6 relative. Per energy, straight
    loops over the chunk's pixels (which vectorise: numba's own exp is a scalar call without Intel SVML) compute
    the exponent x, exp(-x) as 2^-k 2^f (k = round(x log2 e), 2^f a polynomial, 2^-k written as the float's
    exponent bits) and both weighted sums. Exponents beyond 126 ln 2 are clamped there (terms below 1e-38 of the
    unattenuated ones)."""
    n_chunk, n_mat, _ = ab.shape
    n_e = wt.shape[1]
    for q in numba.prange(n_chunk):
        blk = ab[q]
        acc0 = np.zeros(_CHUNK, dtype=np.float32)
        acc1 = np.zeros(_CHUNK, dtype=np.float32)
        x = np.empty(_CHUNK, dtype=np.float32)
        ebits = np.empty(_CHUNK, dtype=np.int32)
        pow2 = ebits.view(np.float32)  # 2^-k: exponent field 127 - k, mantissa 0
        for e in range(n_e):
            row = blk[0]
            me = mu[0, e]
            for i in range(_CHUNK):
                x[i] = row[i] * me
            for m in range(1, n_mat):
                row = blk[m]
                me = mu[m, e]
                for i in range(_CHUNK):
                    x[i] += row[i] * me
            for i in range(_CHUNK):
                z = min(x[i] * _LOG2E, np.float32(126.0))  # -log2 of the transmission, >= 0
                k = np.int32(z + np.float32(0.5))  # round to nearest (truncation of a non-negative number)
                x[i] = _exp2_fraction(np.float32(k) - z)
                ebits[i] = (np.int32(127) - k) << np.int32(23)
            w0 = wt[0, e]
            w1 = wt[1, e]
            for i in range(_CHUNK):
                t = x[i] * pow2[i]
                acc0[i] += t * w0
                acc1[i] += t * w1
        o0 = out[q, 0]
        o1 = out[q, 1]
        for i in range(_CHUNK):
            o0[i] = acc0[i]
            o1[i] = acc1[i]


def spectral_sum(a: np.ndarray, mu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Compiled :func:`spectral_sum_reference` in float32 (two weight columns): a (P, M), mu (M, E), w (E, 2);
    returns (P, 2) float64. The weights are scaled to 1 at their largest for the float32 sums, then back."""
    w = np.asarray(w, dtype=np.float64)
    a = np.asarray(a)
    if w.ndim != 2 or w.shape[1] != 2 or a.ndim != 2 or a.shape[1] == 0:
        return spectral_sum_reference(a, mu, w)
    scale = np.maximum(np.abs(w).max(axis=0), 1e-300)
    n_pix, n_mat = a.shape
    n_chunk = -(-n_pix // _CHUNK)
    ab = np.zeros((n_chunk * _CHUNK, n_mat), dtype=np.float32)  # padded pixels: zero mass
    ab[:n_pix] = a
    ab = np.ascontiguousarray(ab.reshape(n_chunk, _CHUNK, n_mat).transpose(0, 2, 1))
    mu32 = np.ascontiguousarray(mu, dtype=np.float32)
    wt = np.ascontiguousarray((w / scale).T, dtype=np.float32)
    out = np.empty((n_chunk, 2, _CHUNK), dtype=np.float32)
    _spectral_sum(ab, mu32, wt, out)
    return out.transpose(0, 2, 1).reshape(-1, 2)[:n_pix].astype(np.float64) * scale


@numba.njit(parallel=True, cache=True)
def _reading_and_log(reading, flat, scale, floor, saturation, out_reading, out_log):
    """Per pixel (flat arrays, float64 in, float32 out): the reading clipped to [0, saturation] and the log image
    ``-log(max(reading, floor) / flat)`` inside the irradiated field (scale > 0 and flat > 0), 0 outside."""
    for i in numba.prange(reading.size):
        r = reading[i]
        r = 0.0 if r < 0.0 else (saturation if r > saturation else r)
        out_reading[i] = r
        f = flat[i]
        out_log[i] = -math.log(max(r, floor) / f) if scale[i] > 0.0 and f > 0.0 else 0.0


def reading_and_log(reading: np.ndarray, flat: np.ndarray, scale: np.ndarray, floor: float,
                    saturation: float) -> tuple[np.ndarray, np.ndarray]:
    """The detector reading clipped to [0, saturation] (DU) and ``-log(max(reading, floor) / flat)`` where the
    field is irradiated (``scale > 0`` and ``flat > 0``), 0 elsewhere: both float32 (rows, cols), computed in
    float64 as ``np.clip`` and ``np.log`` would, in one parallel pass."""
    shape = np.shape(reading)
    r = np.ascontiguousarray(reading, dtype=np.float64).reshape(-1)
    f = np.ascontiguousarray(np.broadcast_to(flat, shape), dtype=np.float64).reshape(-1)
    s = np.ascontiguousarray(np.broadcast_to(scale, shape), dtype=np.float64).reshape(-1)
    out_r = np.empty(r.size, dtype=np.float32)
    out_l = np.empty(r.size, dtype=np.float32)
    _reading_and_log(r, f, s, float(floor), float(saturation), out_r, out_l)
    return out_r.reshape(shape), out_l.reshape(shape)
