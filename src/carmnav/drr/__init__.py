"""Digitally reconstructed radiographs (DRRs) and simulated X-rays.

A DRR pixel is the line integral of the linear attenuation mu (1/mm) along the ray from the focal spot to the
pixel centre (dimensionless). Geometry follows :class:`carmnav.geometry.Projector`: pixel (u, v) = column u, row v
of ``image[v, u]``, pixel centres at integers. See docs/drr.md.

- :func:`prepare` converts a CT once (HU to mu, mask / labels, HU window, crop to the body) into a
  :class:`DRRVolume` that caches ray-axis layouts and pyramid levels: reuse it across calls.
- :func:`render` casts rays: ``method="fast"`` (the exact radiological path walked in voxel-column runs from
  cumulative sums, compiled, multithreaded; the default), ``method="exact"`` (incremental Siddon, the same path,
  the test oracle) or ``method="joseph"`` (slice stepping with bilinear interpolation). One pose or a batch.
- :func:`ncc`, :func:`ncc_batch`: the normalised cross-correlation used across carmnav (one implementation).
- :func:`simulate_xray` makes an exposure: ``I = I0 exp(-integral)``, scatter blur, Poisson noise.
"""

from carmnav.drr._ncc import ncc, ncc_batch, unit_normalised
from carmnav.drr._prepare import MAX_LEVEL, DRRVolume, prepare
from carmnav.drr._render import METHODS, render
from carmnav.drr._xray import SimulatedXRay, intensity_from_line_integral, simulate_xray

__all__ = [
    "MAX_LEVEL",
    "METHODS",
    "DRRVolume",
    "SimulatedXRay",
    "intensity_from_line_integral",
    "ncc",
    "ncc_batch",
    "prepare",
    "render",
    "simulate_xray",
    "unit_normalised",
]

