"""Scatter: a convolution model (scatter-to-primary ratio growing with thickness, broad kernel) and a grid.

Model (after Love and Kruger, Med Phys 14:178, 1987, and Boone and Seibert, Med Phys 15:713, 1988): the scatter
signal on the detector is

    S = K (*) (SPR_inf(t) P)

with P the primary signal (DU), t the water-equivalent thickness along each ray (cm), ``SPR_inf(t) = a t (1 + b
t)`` the scatter-to-primary ratio under an infinitely wide uniform field, and K a normalised 2D Gaussian of sigma
``kernel_sigma_mm`` on the detector (zero outside the irradiated field, which is the detector here). A finite field
collects only part of the kernel, so the SPR grows with the field size too. With the defaults (a = 0.1 /cm, b =
0.06 /cm, sigma = 80 mm) a 20 cm water slab under a 30 x 30 cm field at the detector gives an SPR of about 3.9
without a grid, inside the 2-6 that Boone and Seibert (1988) and Bushberg et al. (The Essential Physics of
Medical Imaging, ch. 7) give for 15-25 cm of water, large fields, 70-90 kVp, no grid.

An anti-scatter grid passes ``grid_primary`` of the primary and ``grid_scatter`` of the scatter (defaults 0.72 and
0.12, a typical 10:1 grid), so it lowers the SPR by ``grid_scatter / grid_primary``.

The water-equivalent thickness is ``t = sum_m A_m (mu/rho)_m(E) / (mu/rho)_water(E)`` at the spectrum's mean
energy E, with A_m the mass per area of material m (g/cm^2), i.e. cm of unit-density water.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError

__all__ = ["ScatterModel", "scatter_signal", "spr_infinite"]


@dataclass(frozen=True)
class ScatterModel:
    """Parameters of the convolution scatter model (see the module docstring).

    spr_a_per_cm, spr_b_per_cm : SPR_inf(t) = a t (1 + b t), t in cm of water. kernel_sigma_mm : Gaussian kernel
    sigma on the detector, mm. grid : whether an anti-scatter grid is in. grid_primary, grid_scatter : the grid's
    transmission of primary and of scattered radiation.
    """

    spr_a_per_cm: float = 0.1
    spr_b_per_cm: float = 0.06
    kernel_sigma_mm: float = 80.0
    grid: bool = True
    grid_primary: float = 0.72
    grid_scatter: float = 0.12

    def __post_init__(self):
        for name in ("spr_a_per_cm", "spr_b_per_cm", "kernel_sigma_mm"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0 or (name == "kernel_sigma_mm" and v == 0):
                raise InputError(f"scatter {name} must be a positive number, got {v}")
        for name in ("grid_primary", "grid_scatter"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and 0 < v <= 1):
                raise InputError(f"scatter {name} must be in (0, 1], got {v}")

    @property
    def primary_transmission(self) -> float:
        return self.grid_primary if self.grid else 1.0

    @property
    def scatter_transmission(self) -> float:
        return self.grid_scatter if self.grid else 1.0


def spr_infinite(model: ScatterModel, thickness_cm) -> np.ndarray:
    """Scatter-to-primary ratio under an infinitely wide field, no grid, for water-equivalent thickness (cm)."""
    t = np.maximum(np.asarray(thickness_cm, dtype=float), 0.0)
    return model.spr_a_per_cm * t * (1.0 + model.spr_b_per_cm * t)


def _gaussian_zero_padded(img: np.ndarray, sigma_px: tuple[float, float]) -> np.ndarray:
    """``img`` convolved with a normalised Gaussian, zero outside the image: FFT on a grid padded by 4 sigma,
    computed on a coarser grid (block means) when sigma spans many pixels (the result is smooth)."""
    from scipy import fft

    rows, cols = img.shape
    f = max(1, int(min(sigma_px) // 4))  # block size: at least 4 coarse pixels per sigma
    if f > 1:
        rr, cc = -(-rows // f), -(-cols // f)
        pad = np.zeros((rr * f, cc * f))
        pad[:rows, :cols] = img
        coarse = pad.reshape(rr, f, cc, f).mean(axis=(1, 3))
        # blocks at the edge that stick out of the image hold zeros: the mean is the image's share of them
        sig = (sigma_px[0] / f, sigma_px[1] / f)
    else:
        coarse, sig = img, sigma_px
    n0, n1 = coarse.shape
    m = 1 if f > 1 else 0  # one coarse sample of margin, so that the fine edge pixels interpolate, not clamp
    p0, p1 = int(np.ceil(4 * sig[0])) + 1 + m, int(np.ceil(4 * sig[1])) + 1 + m
    s0, s1 = fft.next_fast_len(n0 + 2 * p0), fft.next_fast_len(n1 + 2 * p1)
    big = np.zeros((s0, s1))
    big[m:m + n0, m:m + n1] = coarse
    k0 = fft.fftfreq(s0)[:, None]
    k1 = fft.rfftfreq(s1)[None, :]
    transfer = np.exp(-2.0 * np.pi**2 * ((sig[0] * k0) ** 2 + (sig[1] * k1) ** 2))
    out = fft.irfft2(fft.rfft2(big) * transfer, s=(s0, s1))[:n0 + 2 * m, :n1 + 2 * m]
    if f == 1:
        return out
    # back to full resolution: coarse pixel j (at out[j + m]) is centred on fine index f j + (f - 1) / 2; bilinear
    # interpolation (map_coordinates order 1, mode "nearest") is separable: along the rows, then the columns
    i0, i1, w = _linear_weights((np.arange(rows) - (f - 1) / 2.0) / f + m, out.shape[0])
    out = out[i0] * (1.0 - w)[:, None] + out[i1] * w[:, None]
    i0, i1, w = _linear_weights((np.arange(cols) - (f - 1) / 2.0) / f + m, out.shape[1])
    return out[:, i0] * (1.0 - w)[None, :] + out[:, i1] * w[None, :]


def _linear_weights(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation at coordinates x of samples 0..n-1, clamped to the end samples (as
    scipy.ndimage.map_coordinates, order 1, mode "nearest", along one axis): indices i0, i1 and weight of i1."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, n - 1.0)
    i0 = np.minimum(np.floor(x).astype(int), n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    return i0, i1, x - i0


def scatter_signal(primary, thickness_cm, model: ScatterModel, pixel_spacing_mm) -> np.ndarray:
    """Scatter signal (DU) on the detector before the grid, from the primary signal ``primary`` (rows, cols) DU
    before the grid and the water-equivalent thickness (rows, cols) cm. pixel_spacing_mm : (row, col) mm."""
    p = np.asarray(primary, dtype=float)
    spr = spr_infinite(model, thickness_cm)
    sig = (model.kernel_sigma_mm / float(pixel_spacing_mm[0]), model.kernel_sigma_mm / float(pixel_spacing_mm[1]))
    return np.maximum(_gaussian_zero_padded(p * spr, sig), 0.0)
