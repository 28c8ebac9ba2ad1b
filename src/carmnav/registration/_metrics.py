"""Image similarity metrics for 2D/3D registration, on log-converted images (line integrals).

Every metric compares a fixed image (the X-ray, log-converted) with one DRR or a batch of DRRs, over an optional
boolean mask (collimation, overlays: False pixels are ignored). Larger is better; 1 is a perfect match for the
correlation metrics.

The correlation metrics (NCC, gradient correlation, patch and multiscale NCC) are also written as a residual
vector ``r`` with ``metric = 1 - |r|^2 / 2`` (the difference of unit-normalised images), which is what the
Gauss-Newton / Levenberg-Marquardt optimiser uses: ``residual(fixed, drr)``. Mutual information has no such form
and is optimised from its value alone.
"""

from __future__ import annotations

import numpy as np

from carmnav.drr._ncc import ncc_batch
from carmnav.drr._ncc import unit_normalised as _unit
from carmnav.errors import InputError

__all__ = ["METRICS", "Metric", "ncc", "gradient_correlation", "patch_ncc", "multiscale_ncc", "mutual_information",
           "get_metric"]

_EPS = 1e-12


def _batch(drr) -> tuple[np.ndarray, bool]:
    d = np.asarray(drr, dtype=np.float64)
    if d.ndim == 2:
        return d[None], True
    if d.ndim != 3:
        raise InputError(f"DRR must be (rows, cols) or a batch (B, rows, cols), got shape {d.shape}")
    return d, False


def _check(fixed, drr, mask):
    f = np.asarray(fixed, dtype=np.float64)
    d, single = _batch(drr)
    if f.shape != d.shape[1:]:
        raise InputError(f"images differ in size: fixed {f.shape} vs DRR {d.shape[1:]}")
    if mask is None:
        m = np.ones(f.shape, dtype=bool)
    else:
        m = np.asarray(mask, dtype=bool)
        if m.shape != f.shape:
            raise InputError(f"mask shape {m.shape} does not match the image shape {f.shape}")
    return f, d, m, single


# --- residual forms ---------------------------------------------------------------------------------------------
def _ncc_residual(f, d, m):
    """(B, N) residual of global NCC over the masked pixels."""
    return _unit(d[:, m]) - _unit(f[m])[None]


def _gradients(img: np.ndarray, m: np.ndarray):
    """Central-difference gradients along columns (u) and rows (v) of (..., rows, cols), and the valid mask."""
    gu = np.zeros_like(img)
    gv = np.zeros_like(img)
    gu[..., :, 1:-1] = 0.5 * (img[..., :, 2:] - img[..., :, :-2])
    gv[..., 1:-1, :] = 0.5 * (img[..., 2:, :] - img[..., :-2, :])
    valid = np.zeros_like(m)
    valid[1:-1, 1:-1] = m[1:-1, 1:-1] & m[2:, 1:-1] & m[:-2, 1:-1] & m[1:-1, 2:] & m[1:-1, :-2]
    return gu, gv, valid


def _gc_residual(f, d, m):
    """(B, 2N) residual of gradient correlation: the mean NCC of the u and v gradient images."""
    fu, fv, valid = _gradients(f, m)
    du, dv, _ = _gradients(d, m)
    ru = _unit(du[:, valid]) - _unit(fu[valid])[None]
    rv = _unit(dv[:, valid]) - _unit(fv[valid])[None]
    return np.concatenate([ru, rv], axis=1) / np.sqrt(2.0)


def _patches(img: np.ndarray, m: np.ndarray, size: int):
    """(..., P, size*size) non-overlapping patches fully inside the mask, and their count."""
    rows, cols = m.shape
    pr, pc = rows // size, cols // size
    if pr == 0 or pc == 0:
        raise InputError(f"patch size {size} is larger than the image ({rows}x{cols})")
    sl = (..., slice(0, pr * size), slice(0, pc * size))
    x = img[sl].reshape(img.shape[:-2] + (pr, size, pc, size))
    x = np.moveaxis(x, -3, -2).reshape(img.shape[:-2] + (pr * pc, size * size))
    mm = m[: pr * size, : pc * size].reshape(pr, size, pc, size).transpose(0, 2, 1, 3).reshape(pr * pc, -1)
    keep = mm.all(axis=1)
    return x[..., keep, :], int(keep.sum())


def _patch_residual(f, d, m, size: int):
    """(B, P*size^2) residual of the mean patch NCC over non-overlapping ``size`` x ``size`` patches."""
    fp, n = _patches(f, m, size)
    dp, _ = _patches(d, m, size)
    if n == 0:
        raise InputError(f"no {size}x{size} patch lies fully inside the mask; use a smaller patch size")
    fu = _unit(fp)
    # Patches where the fixed image is flat carry no information: drop them.
    informative = np.sqrt((fu * fu).sum(axis=-1)) > 0.5
    if not informative.any():
        raise InputError("every patch of the fixed image is constant; nothing to register")
    r = _unit(dp[:, informative]) - fu[None, informative]
    return r.reshape(len(d), -1) / np.sqrt(informative.sum())


class Metric:
    """A similarity metric by name: ``value(fixed, drr, mask) -> float or (B,)``; ``residual`` where it exists.

    name : "ncc", "gc", "patch_ncc", "multiscale_ncc" or "mi". patch_size : pixels (patch metrics).
    """

    def __init__(self, name: str, patch_size: int = 8, bins: int = 32):
        if name not in METRICS:
            raise InputError(f"unknown similarity metric {name!r}; use one of {', '.join(METRICS)}")
        self.name = name
        self.patch_size = int(patch_size)
        self.bins = int(bins)

    @property
    def has_residual(self) -> bool:
        return self.name != "mi"

    def residual(self, fixed, drr, mask=None) -> np.ndarray:
        """(B, N) residual with ``value = 1 - |r|^2 / 2`` (not for "mi")."""
        f, d, m, _ = _check(fixed, drr, mask)
        if self.name == "ncc":
            return _ncc_residual(f, d, m)
        if self.name == "gc":
            return _gc_residual(f, d, m)
        ps = max(2, min(self.patch_size, min(m.shape) // 2))
        if self.name == "patch_ncc":
            return _patch_residual(f, d, m, ps)
        if self.name == "multiscale_ncc":
            return np.concatenate([_ncc_residual(f, d, m), _patch_residual(f, d, m, ps)], axis=1) / np.sqrt(2.0)
        raise InputError("mutual information has no residual form; optimise it from its value")

    def value(self, fixed, drr, mask=None):
        """Similarity of ``fixed`` (rows, cols) and ``drr`` (rows, cols) -> float, or (B, rows, cols) -> (B,)."""
        f, d, m, single = _check(fixed, drr, mask)
        if self.name == "mi":
            v = np.array([_mi(f[m], x[m], self.bins) for x in d])
        elif self.name == "ncc":
            v = ncc_batch(f, d, m)  # the one NCC (carmnav.drr); NaN where an image is constant over the mask
        else:
            r = self.residual(f, d, m)
            v = 1.0 - 0.5 * (r * r).sum(axis=1)
        return float(v[0]) if single else v


def _mi(a: np.ndarray, b: np.ndarray, bins: int) -> float:
    """Mutual information (nats) of two pixel sets from their joint histogram (``bins`` equal bins each)."""
    def _q(x):
        lo, hi = x.min(), x.max()
        if hi - lo < _EPS:
            return np.zeros(len(x), dtype=np.int64)
        return np.minimum(((x - lo) / (hi - lo) * bins).astype(np.int64), bins - 1)

    joint = np.bincount(_q(a) * bins + _q(b), minlength=bins * bins).reshape(bins, bins).astype(np.float64)
    p = joint / joint.sum()
    pa = p.sum(axis=1, keepdims=True)
    pb = p.sum(axis=0, keepdims=True)
    nz = p > 0
    return float((p[nz] * np.log(p[nz] / (pa @ pb)[nz])).sum())


METRICS = ("ncc", "gc", "patch_ncc", "multiscale_ncc", "mi")


def get_metric(metric) -> Metric:
    return metric if isinstance(metric, Metric) else Metric(str(metric))


def ncc(fixed, drr, mask=None):
    """Normalised cross-correlation (the paper's correlation coefficient) over the masked pixels: float for one
    DRR (rows, cols), (B,) for a batch; NaN where an image is constant. Computed by :func:`carmnav.drr.ncc`'s
    batched form (one implementation), with this package's input checks."""
    return Metric("ncc").value(fixed, drr, mask)


def gradient_correlation(fixed, drr, mask=None):
    """Gradient correlation: mean of the NCCs of the column and row gradient images."""
    return Metric("gc").value(fixed, drr, mask)


def patch_ncc(fixed, drr, mask=None, patch_size: int = 8):
    """Mean NCC over non-overlapping ``patch_size`` x ``patch_size`` patches (patches where ``fixed`` is flat are
    skipped)."""
    return Metric("patch_ncc", patch_size=patch_size).value(fixed, drr, mask)


def multiscale_ncc(fixed, drr, mask=None, patch_size: int = 8):
    """Mean of global NCC and patch NCC (as DiffDRR's MultiscaleNormalizedCrossCorrelation2d with two scales)."""
    return Metric("multiscale_ncc", patch_size=patch_size).value(fixed, drr, mask)


def mutual_information(fixed, drr, mask=None, bins: int = 32):
    """Mutual information (nats) from a joint histogram of ``bins`` x ``bins`` equal bins."""
    return Metric("mi", bins=bins).value(fixed, drr, mask)
