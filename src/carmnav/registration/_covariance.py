"""Effective number of independent pixels: scaling the independent-pixel Gauss-Newton covariance.

The Gauss-Newton covariance ``s^2 (J^T J)^-1`` takes the N residuals as independent. When they are correlated with
a stationary correlation rho(lag) over a length that is short against the scale on which the Jacobian varies, the
sandwich ``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` is ``s^2 (J^T J)^-1 * F`` with ``F = sum over lags of rho(lag)``:
the data hold ``N_eff = N / F`` independent pixels. ``F`` is estimated from the residual image itself (its
autocorrelation, zero outside the mask, summed over lags up to ``max_lag`` pixels in each direction).
"""

from __future__ import annotations

import numpy as np

__all__ = ["autocorrelation_factor", "residual_autocorrelation_factor"]


def autocorrelation_factor(image: np.ndarray, mask: np.ndarray | None = None, max_lag: int = 8) -> float:
    """F = sum of the autocorrelation coefficients rho(du, dv) of ``image`` (rows, cols) over |du|, |dv| <= max_lag
    (pixels), the image's mean over ``mask`` removed and pixels outside it ignored. 1 for white noise, about
    ``4 pi sigma^2`` for white noise blurred by a Gaussian of sigma pixels (sigma << max_lag). Clipped to >= 1."""
    x = np.asarray(image, dtype=np.float64)
    m = np.ones(x.shape, bool) if mask is None else np.asarray(mask, bool)
    if m.sum() < 4:
        return 1.0
    x = np.where(m, x - x[m].mean(), 0.0)
    w = m.astype(np.float64)
    shape = [int(2 ** np.ceil(np.log2(n + max_lag + 1))) for n in x.shape]

    def corr(a):
        fa = np.fft.rfft2(a, shape)
        return np.fft.irfft2(fa * np.conj(fa), shape)

    c, n = corr(x), corr(w)
    lags = np.r_[0:max_lag + 1, -max_lag:0]
    c = c[np.ix_(lags % shape[0], lags % shape[1])]
    n = np.round(n[np.ix_(lags % shape[0], lags % shape[1])])
    ok = n >= max(4, 0.1 * n[0, 0])
    cov = np.where(ok, c / np.maximum(n, 1), 0.0)
    if not cov[0, 0] > 0:
        return 1.0
    return float(max(1.0, cov.sum() / cov[0, 0]))


def _valid_masks(metric_name: str, mask: np.ndarray) -> list[np.ndarray] | None:
    """The pixel masks of the residual's segments for one view (their order in the residual vector)."""
    if metric_name == "ncc":
        return [mask]
    if metric_name == "gc":
        m = mask
        valid = np.zeros_like(m)
        valid[1:-1, 1:-1] = m[1:-1, 1:-1] & m[2:, 1:-1] & m[:-2, 1:-1] & m[1:-1, 2:] & m[1:-1, :-2]
        return [valid, valid]
    return None


def residual_autocorrelation_factor(metric, views, r: np.ndarray, max_lag: int = 8) -> float:
    """F (see :func:`autocorrelation_factor`) of a stage residual ``r`` (N,) over ``views`` (each with ``mask``),
    averaged over the residual's segments weighted by their length; 1.0 for metrics without a pixel layout
    (patch NCC, multiscale NCC, MI: then the covariance is left unscaled)."""
    segs, pos = [], 0
    for v in views:
        ms = _valid_masks(metric.name, v.mask)
        if ms is None:
            return 1.0
        for m in ms:
            k = int(m.sum())
            if pos + k > r.size:
                return 1.0
            img = np.zeros(m.shape)
            img[m] = r[pos:pos + k]
            segs.append((autocorrelation_factor(img, m, max_lag), k))
            pos += k
    if pos != r.size or not segs:
        return 1.0
    return float(sum(f * k for f, k in segs) / sum(k for _, k in segs))
