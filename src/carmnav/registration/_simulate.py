"""Test and benchmark scenes: C-arm views of a target, and simulated exposures of them.

The exposures start from exact (Siddon) line integrals; registration renders ``method="fast"``, the same line
integrals summed in column runs, so a simulated exposure differs from a DRR by noise, scatter and resolution only,
not by the forward model (this is not an independent-model test)."""

from __future__ import annotations

import numpy as np

from carmnav.drr import intensity_from_line_integral, render
from carmnav.geometry import Projector, from_rotvec, make_transform

__all__ = ["carm_view", "simulate_views"]


def carm_view(centre_tracker, *, lao_deg: float = 0.0, sad_mm: float = 600.0, sdd_mm: float = 1000.0,
              size_px=(256, 256), pixel_spacing_mm=(0.8, 0.8)) -> Projector:
    """A C-arm projector aimed at ``centre_tracker`` (3,) mm, tracker frame = patient frame (RAS+: +y anterior,
    +z superior). ``lao_deg`` 0 is an AP view (source anterior, beam -y); 90 is lateral (source at the patient's
    left, beam +x). Image rows run inferior (v up = superior at row 0), source at ``sad_mm`` from the centre."""
    c = np.asarray(centre_tracker, dtype=float)
    # AP: beam -y; detector x = -x (patient right at low u), y = -z (superior at row 0).
    base = np.column_stack([[-1.0, 0, 0], [0, 0, -1.0], [0, -1.0, 0]])
    rot = from_rotvec([0, 0, np.deg2rad(lao_deg)])[:3, :3] @ base
    src = c - rot[:, 2] * sad_mm
    return Projector(sdd_mm, tuple(size_px), tuple(pixel_spacing_mm), None, make_transform(rot, src))


def simulate_views(volume, tracker_from_ct, projectors, *, i0: float = 3e4, scatter_fraction: float = 0.2,
                   scatter_sigma_mm: float = 20.0, seed: int = 0, line_integrals=None):
    """Simulated X-rays [(log image, projector)] of ``volume`` at ``tracker_from_ct``: exact (Siddon) line
    integrals at full detector resolution, scatter blur and Poisson noise (seeded). ``line_integrals`` reuses
    precomputed exact DRRs (one per projector) so that many noise draws cost little."""
    rng = np.random.default_rng(seed)
    out = []
    for k, p in enumerate(projectors):
        li = line_integrals[k] if line_integrals is not None else render(volume, tracker_from_ct, p, method="exact")
        sx = intensity_from_line_integral(li, i0=i0, noise=True, scatter_fraction=scatter_fraction,
                                          scatter_sigma_mm=scatter_sigma_mm, pixel_spacing_mm=p.pixel_spacing_mm,
                                          rng=rng)
        out.append((sx.log, p))
    return out
