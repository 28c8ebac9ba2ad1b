"""Normalised cross-correlation, the image similarity used to compare DRRs: the one implementation in carmnav.

``carmnav.registration`` builds its NCC metric, its residual forms and its verdict on :func:`unit_normalised` and
:func:`ncc_batch` (this floor knows no optimiser; registration imports it, not the reverse).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ncc", "ncc_batch", "unit_normalised"]

_EPS = 1e-12


def unit_normalised(x: np.ndarray, axis=-1) -> np.ndarray:
    """``x`` minus its mean, divided by its norm, along ``axis`` (zero where ``x`` is constant)."""
    x = x - x.mean(axis=axis, keepdims=True)
    n = np.sqrt((x * x).sum(axis=axis, keepdims=True))
    return np.where(n > _EPS, x / np.maximum(n, _EPS), 0.0)


def ncc_batch(fixed: np.ndarray, images: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(B,) NCC of ``fixed`` (rows, cols) with each of ``images`` (B, rows, cols) over ``mask`` (rows, cols) bool
    (None: every pixel); NaN where ``fixed`` or an image is constant over the mask (no correlation defined).

    The Pearson correlation coefficient of the masked pixels: the dot product of the unit-normalised images."""
    f = np.asarray(fixed, dtype=np.float64)
    d = np.asarray(images, dtype=np.float64)
    if d.ndim != f.ndim + 1 or d.shape[1:] != f.shape:
        raise ValueError(f"images differ in size: fixed {f.shape} vs batch {d.shape}")
    if mask is None:
        fm, dm = f.reshape(-1), d.reshape(len(d), -1)
    else:
        m = np.asarray(mask, dtype=bool)
        if m.shape != f.shape:
            raise ValueError(f"mask shape {m.shape} does not match the image shape {f.shape}")
        fm, dm = f[m], d[:, m]
    uf, ud = unit_normalised(fm), unit_normalised(dm)
    out = ud @ uf
    flat = ~((uf * uf).sum() > 0.5) | ~((ud * ud).sum(axis=1) > 0.5)
    return np.where(flat, np.nan, out)


def ncc(a, b, mask=None) -> float:
    """Normalised cross-correlation of two images of the same shape (1 = identical up to gain and offset), over
    ``mask`` (bool, same shape; None: every pixel); NaN when either is constant. :func:`ncc_batch` of one image."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        if a.size != b.size or mask is not None:
            raise ValueError(f"images differ in size: {a.size} vs {b.size} pixels")
        a, b = a.ravel(), b.ravel()
    return float(ncc_batch(a, b[None], mask)[0])
