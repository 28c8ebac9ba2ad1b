"""Digitally reconstructed radiographs (DRRs) and simulated X-rays.

A DRR pixel is the line integral of the linear attenuation mu (1/mm) along the ray from the focal spot to the
pixel centre (dimensionless). Geometry follows :class:`carmnav.geometry.Projector`: pixel (u, v) = column u, row v
of ``image[v, u]``, pixel centres at integers. See docs/drr.md.

- :func:`prepare` converts a CT once (HU to mu, mask / labels, HU window, crop to the body) into a
  :class:`DRRVolume` that caches ray-axis layouts and pyramid levels: reuse it across calls.
- :func:`render` casts rays: ``method="fast"`` (Joseph slice stepping, compiled, multithreaded) or
  ``method="exact"`` (Siddon's exact radiological path, the test oracle). One pose or a batch.
- :func:`simulate_xray` makes an exposure: ``I = I0 exp(-integral)``, scatter blur, Poisson noise.
"""

from carmnav.drr._ncc import ncc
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
    "prepare",
    "render",
    "simulate_xray",
]

