"""Simulated X-ray exposures: Beer-Lambert intensity with optional scatter blur and Poisson noise.

``I_primary = i0 * exp(-line_integral)``; scatter adds ``scatter_fraction`` times a Gaussian blur (sigma in
detector mm) of the primary; noise draws each pixel from Poisson(I). The log image is ``-log(I / I_flat)`` with
``I_flat = i0 * (1 + scatter_fraction)`` (the reading without an object), so without noise and scatter it equals
the line integral. By default the line integrals come from the exact (Siddon) path. That is the same exact
radiological path as the default "fast" renderer registration uses (they agree to float rounding), so X-rays
simulated here share their line integrals with the model: a registration test on them does not test a
forward-model mismatch (issue 10 adds a physical model that does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.ct import MU_WATER_PER_MM
from carmnav.drr._render import render
from carmnav.errors import InputError

__all__ = ["SimulatedXRay", "simulate_xray", "intensity_from_line_integral"]


@dataclass(frozen=True, eq=False)
class SimulatedXRay:
    """intensity : (rows, cols) float32 detector reading (photons); log : (rows, cols) float32 ``-log(I / I_flat)``;
    line_integral : (rows, cols) float32 noise-free DRR it was made from; i_flat : reading without an object."""

    intensity: np.ndarray
    log: np.ndarray
    line_integral: np.ndarray
    i_flat: float


def intensity_from_line_integral(line_integral, *, i0: float = 1e4, noise: bool = True,
                                 scatter_fraction: float = 0.0, scatter_sigma_mm: float = 20.0,
                                 pixel_spacing_mm=(1.0, 1.0), rng=None) -> SimulatedXRay:
    """Detector intensity from a DRR (rows, cols); see the module docstring for the model."""
    li = np.asarray(line_integral, dtype=np.float64)
    if li.ndim != 2:
        raise InputError(f"line integral image must be 2D (rows, cols), got shape {li.shape}")
    i0 = float(i0)
    if not np.isfinite(i0) or i0 <= 0:
        raise InputError(f"i0 (photons per pixel without an object) must be positive, got {i0}")
    sf = float(scatter_fraction)
    if not np.isfinite(sf) or sf < 0:
        raise InputError(f"scatter_fraction must be >= 0, got {scatter_fraction}")
    intensity = i0 * np.exp(-li)
    if sf > 0:
        from scipy.ndimage import gaussian_filter

        sig = float(scatter_sigma_mm)
        if not np.isfinite(sig) or sig <= 0:
            raise InputError(f"scatter_sigma_mm must be positive, got {scatter_sigma_mm}")
        sigma_px = (sig / pixel_spacing_mm[0], sig / pixel_spacing_mm[1])
        intensity = intensity + sf * gaussian_filter(intensity, sigma_px, mode="nearest")
    if noise:
        rng = np.random.default_rng(rng)
        intensity = rng.poisson(intensity).astype(np.float64)
    i_flat = i0 * (1.0 + sf)
    log = -np.log(np.maximum(intensity, 0.5) / i_flat)
    return SimulatedXRay(intensity.astype(np.float32), log.astype(np.float32), li.astype(np.float32), i_flat)


def simulate_xray(volume, tracker_from_ct, projector, *, i0: float = 1e4, noise: bool = True,
                  scatter_fraction: float = 0.0, scatter_sigma_mm: float = 20.0, rng=None, method: str = "exact",
                  mask=None, labels=None, hu_threshold: float | None = None, mu_water_per_mm: float = MU_WATER_PER_MM,
                  ) -> SimulatedXRay:
    """A simulated exposure of ``volume`` (Volume or DRRVolume) at one pose.

    i0 : photons per pixel without an object. noise : Poisson noise (seeded by ``rng``: a Generator or a seed).
    scatter_fraction, scatter_sigma_mm : scatter as a blurred fraction of the primary (sigma in detector mm).
    method : "exact" (default, Siddon) or "fast". Other options as :func:`render`.
    """
    li = render(volume, tracker_from_ct, projector, method=method, mask=mask, labels=labels,
                hu_threshold=hu_threshold, mu_water_per_mm=mu_water_per_mm)
    if li.ndim != 2:
        raise InputError("simulate_xray() renders one pose; pass a single 4x4 tracker_from_ct")
    return intensity_from_line_integral(li, i0=i0, noise=noise, scatter_fraction=scatter_fraction,
                                        scatter_sigma_mm=scatter_sigma_mm,
                                        pixel_spacing_mm=projector.pixel_spacing_mm, rng=rng)
