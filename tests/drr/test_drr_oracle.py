"""The exact (Siddon) path against analytic line integrals and against Siddon's original NumPy formulation."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import box_chords_mm, look_at, oblique_affine

from carmnav.ct import Volume
from carmnav.drr import prepare, render
from carmnav.drr._kernels import siddon_reference
from carmnav.drr._render import _voxel_from_source, ray_parameters

MU = 0.02  # HU 0 -> mu_water


def _homogeneous(shape, spacing, **kw) -> Volume:
    return Volume(np.zeros(shape, np.float32), oblique_affine(shape, spacing, **kw))


@pytest.mark.parametrize("method", ["exact", "fast"])
def test_homogeneous_box_equals_mu_times_chord(method):
    vol = _homogeneous((20, 14, 9), (1.5, 2.0, 3.0))
    for direction in ([0.2, 1.0, 0.1], [-1.0, 0.3, 0.4], [0.05, -0.1, -1.0]):
        proj = look_at(vol.centre_ct() + [2.0, -1.0, 1.5], direction, 300.0, sdd_mm=600.0, size=(24, 20), spacing=3.0)
        chord = box_chords_mm(vol, proj)
        img = render(vol, np.eye(4), proj, method=method)
        assert img.shape == (24, 20) and img.dtype == np.float32
        assert (chord > 0).sum() > 100 and (chord == 0).sum() > 0  # the box is hit and missed
        np.testing.assert_allclose(img, MU * chord, atol=2e-5, rtol=1e-5)


@pytest.mark.parametrize("method", ["exact", "fast"])
def test_source_inside_volume_rays_start_at_source(method):
    vol = _homogeneous((30, 30, 30), (2.0, 2.0, 2.0))
    proj = look_at(vol.centre_ct() + [3.0, 2.0, -4.0], [0.3, 0.2, 1.0], 0.0, sdd_mm=200.0, size=(16, 16), spacing=8.0)
    chord = box_chords_mm(vol, proj)
    img = render(vol, np.eye(4), proj, method=method)
    np.testing.assert_allclose(img, MU * chord, atol=2e-5, rtol=1e-5)
    # Each ray runs from the source to the box's face: shorter than the full chord through the box.
    assert chord.max() < 30 * 2.0 * np.sqrt(3)


def test_detector_inside_volume_rays_end_at_pixel():
    vol = _homogeneous((30, 30, 30), (2.0, 2.0, 2.0))
    proj = look_at(vol.centre_ct(), [0.0, 0.0, 1.0], 100.0, sdd_mm=100.0, size=(8, 8), spacing=2.0)
    img = render(vol, np.eye(4), proj, method="exact")
    chord = box_chords_mm(vol, proj)
    np.testing.assert_allclose(img, MU * chord, atol=2e-5, rtol=1e-5)
    # The same rays carried on past the pixels (detector 3x farther, pixels 3x larger) run longer in the box.
    far = look_at(vol.centre_ct(), [0.0, 0.0, 1.0], 100.0, sdd_mm=300.0, size=(8, 8), spacing=6.0)
    assert np.all(box_chords_mm(vol, far) > chord + 20.0)


def test_voxelised_sphere_matches_analytic_chord():
    n, h, radius = 81, 0.5, 18.0
    x = (np.arange(n) - (n - 1) / 2) * h
    xx, yy, zz = np.meshgrid(x, x, x, indexing="ij")
    hu = np.where(xx**2 + yy**2 + zz**2 <= radius**2, 1000.0, -1000.0).astype(np.float32)  # mu 0.04 inside
    aff = np.diag([h, h, h, 1.0])
    aff[:3, 3] = -(n - 1) / 2 * h
    vol = Volume(hu, aff)
    proj = look_at([0, 0, 0], [0.3, -0.5, 0.8], 500.0, sdd_mm=1000.0, size=(40, 40), spacing=2.0)
    img = render(vol, np.eye(4), proj, method="exact")
    o, d = proj.rays()
    # Distance of each ray from the sphere centre, and the analytic chord mu * 2 sqrt(r^2 - d^2).
    dist = np.linalg.norm(np.cross(d, -o), axis=1).reshape(40, 40)
    inner = dist < 0.9 * radius
    chord = 2 * np.sqrt(np.clip(radius**2 - dist**2, 0, None))
    err = img - 0.04 * chord
    assert inner.sum() > 300
    assert np.abs(err[inner]).max() < 0.04 * 4 * h  # staircase of the voxelised surface: a few voxels at most
    assert abs(err[inner].mean()) < 0.04 * 0.3 * h  # and unbiased
    assert np.all(img[dist > radius + 2 * h] == 0)


def test_numba_siddon_equals_original_siddon_formulation():
    rng = np.random.default_rng(1)
    shape = (13, 9, 11)
    vol = Volume(rng.uniform(-1000, 1500, shape).astype(np.float32), oblique_affine(shape, (1.2, 1.7, 0.9)))
    pv = prepare(vol, crop=False)
    for distance, direction in ((200.0, [0.4, 0.9, -0.2]), (2.0, [1.0, 0.0, 0.0]), (150.0, [0.0, 0.0, -1.0])):
        proj = look_at(vol.centre_ct(), direction, distance, sdd_mm=400.0, size=(9, 11), spacing=4.0)
        img = render(pv, np.eye(4), proj, method="exact")
        vfs = _voxel_from_source(pv, np.eye(4)[None], proj)
        s, a0, a1, a2, g = ray_parameters(vfs, proj)
        ref = siddon_reference(pv.mu, s[0], a0[0], a1[0], a2[0], g, 9, 11)
        assert np.any(ref > 0)
        np.testing.assert_allclose(img, ref, rtol=1e-5, atol=1e-6)


def test_rays_missing_the_volume_are_zero_and_volume_behind_source_is_zero():
    vol = _homogeneous((10, 10, 10), (1.0, 1.0, 1.0))
    away = look_at(vol.centre_ct() + [0, 0, 500.0], [0, 0, 1.0], 100.0, size=(8, 8))
    assert np.all(render(vol, np.eye(4), away, method="exact") == 0)
    assert np.all(render(vol, np.eye(4), away, method="fast") == 0)
