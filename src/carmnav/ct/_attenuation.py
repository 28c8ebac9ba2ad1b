"""Hounsfield units to linear attenuation coefficients.

mu = mu_water * (1 + HU / 1000), clipped at 0, in 1/mm. ``mu_water`` defaults to 0.02 /mm (water at about
60-70 keV effective energy, typical of a C-arm's filtered 70-80 kVp beam; 0.0206 /mm at 60 keV per NIST XCOM).
Air (-1000 HU) maps to 0. This is the linear (single-energy) model; bone hardening is not modelled.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MU_WATER_PER_MM", "hu_to_mu", "mu_to_hu"]

MU_WATER_PER_MM = 0.02


def hu_to_mu(hu, mu_water_per_mm: float = MU_WATER_PER_MM, threshold_hu: float | None = None) -> np.ndarray:
    """Linear attenuation (float32, 1/mm) from HU. Voxels below ``threshold_hu`` (if given) become 0."""
    hu = np.asarray(hu, dtype=np.float32)
    mu = np.maximum(np.float32(mu_water_per_mm) * (1.0 + hu / np.float32(1000.0)), 0.0).astype(np.float32)
    if threshold_hu is not None:
        mu[hu < threshold_hu] = 0.0
    return mu


def mu_to_hu(mu, mu_water_per_mm: float = MU_WATER_PER_MM) -> np.ndarray:
    """Inverse of :func:`hu_to_mu` (for mu > 0)."""
    return (np.asarray(mu, dtype=float) / mu_water_per_mm - 1.0) * 1000.0
