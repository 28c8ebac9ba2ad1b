"""Normalised cross-correlation, the image similarity used to compare DRRs."""

from __future__ import annotations

import numpy as np

__all__ = ["ncc"]


def ncc(a, b) -> float:
    """Normalised cross-correlation of two images of the same shape (1 = identical up to gain and offset)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"images differ in size: {a.size} vs {b.size} pixels")
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / den) if den > 0 else float("nan")
