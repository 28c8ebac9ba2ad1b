"""One view of an 8-bit X-ray without noise (what ``carmnav drr --out drr.png`` writes): the quantisation is a
deterministic error the covariance's noise model does not describe, so the depth must not be flagged reliable
(issue 9: 0.02 mm reported against 0.35 mm actual, flagged reliable, on a PNG X-ray)."""

import numpy as np
import pytest

from carmnav.drr import render
from carmnav.geometry import apply, from_rotvec
from carmnav.phantom import make_phantom
from carmnav.registration import carm_view, perturb, prepared_volume, register
from carmnav.registration._pose import offset_params
from carmnav.registration._views import View, quantisation


def _png_levels(li, body):
    """The 8-bit grey levels of a PNG windowed on the body (0.5 / 99.5 percentiles), as floats."""
    lo, hi = np.percentile(li[body], [0.5, 99.5])
    return np.round(np.clip((li - lo) / (hi - lo), 0, 1) * 255.0)


def test_quantisation_of_noisy_and_noise_free_images():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:64]
    smooth = 40.0 + 30.0 * np.sin(xx / 9.0) * np.cos(yy / 7.0)
    mask = np.ones(smooth.shape, bool)
    q = quantisation(View(np.round(smooth), None, mask))
    assert q["levels"] <= 71 and q["step"] == 1.0 and q["undithered"]
    noisy = quantisation(View(np.round(smooth + rng.normal(0, 2.0, smooth.shape)), None, mask))
    assert not noisy["undithered"] and noisy["noise"] == pytest.approx(2.0, rel=0.25)
    assert not quantisation(View(smooth + rng.normal(0, 1e-3, smooth.shape), None, mask))["undithered"]


@pytest.fixture(scope="module")
def chest_like():
    """The 1 mm phantom, L3, an AP view of 512^2 at 0.6 mm (the benchmark's geometry), noise-free line integrals."""
    ph = make_phantom(0)
    lab = ph.labels
    ijk = np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))
    pts = apply(lab.ct_from_voxel, ijk[:: max(1, len(ijk) // 4000)])
    truth = from_rotvec([0.02, -0.03, 0.05], [10.0, 5.0, 300.0])
    centre = apply(truth, pts.mean(axis=0))
    p = carm_view(centre, lao_deg=0.0, size_px=(512, 512), pixel_spacing_mm=(0.6, 0.6))
    dv = prepared_volume(ph.volume)
    li = render(dv, truth, p, method="exact")
    return dv, pts, truth, centre, p, li


def test_noise_free_8_bit_view_is_not_flagged_reliable(chest_like):
    dv, pts, truth, centre, p, li = chest_like
    init = perturb(truth, np.r_[np.deg2rad([1.0, -1.5, 1.0]), 3.0, -2.0, 2.5], centre)
    box = np.array([pts.min(axis=0), pts.max(axis=0)])
    res = register(dv, [(_png_levels(li, li > 0), p)], init, roi=box)
    depth_err = abs(offset_params(truth, res.tracker_from_ct, res.centre_tracker)[3:] @ p.beam_direction)
    # Whatever the covariance says, its std is no bound here: the depth must be flagged.
    assert not res.depth_reliable, (res.message, depth_err, res.depth_std_mm)
    assert "quantised" in res.message and res.depth_search["quantisation"]["undithered"]
