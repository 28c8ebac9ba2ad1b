"""Options: masks and labels, HU thresholds and windows, pyramid levels, prepared-volume reuse."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at, ncc

from carmnav.drr import prepare, render
from carmnav.errors import InputError, LabelError


@pytest.fixture(scope="module")
def view(phantom):
    return look_at(phantom.volume.centre_ct(), [0.2, 1.0, 0.1], 600.0, size=(48, 56), spacing=6.0)


@pytest.mark.parametrize("method", ["fast", "exact", "joseph"])
def test_mask_and_its_complement_add_up_to_the_whole(phantom, view, method):
    """Line integrals are linear in mu: render(mask) + render(~mask) == render(all)."""
    vol = phantom.volume
    bone = phantom.labels.labels > 0
    whole = render(vol, np.eye(4), view, method=method)
    parts = render(vol, np.eye(4), view, method=method, mask=bone) + render(vol, np.eye(4), view, method=method,
                                                                             mask=~bone)
    np.testing.assert_allclose(parts, whole, rtol=1e-4, atol=1e-5)
    assert render(vol, np.eye(4), view, method=method, mask=bone).max() < whole.max()


def test_single_vertebra_renders_only_where_it_projects(phantom, view):
    lm = phantom.labels
    img = render(phantom.volume, np.eye(4), view, mask=lm, labels=["vertebrae_L3"])
    pts = np.argwhere(lm.labels == lm.id_of("vertebrae_L3")).astype(float)
    p_ct = np.c_[pts, np.ones(len(pts))] @ lm.ct_from_voxel.T
    uv = view.project(p_ct[:, :3])
    lo, hi = uv.min(axis=0) - 2, uv.max(axis=0) + 2
    v, u = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    outside = (u < lo[0]) | (u > hi[0]) | (v < lo[1]) | (v > hi[1])
    assert img.max() > 0.1
    assert np.all(img[outside] == 0)
    l3_and_l4 = render(phantom.volume, np.eye(4), view, mask=lm, labels=["vertebrae_L3", "vertebrae_L4"])
    l4 = render(phantom.volume, np.eye(4), view, mask=lm, labels="vertebrae_L4")
    np.testing.assert_allclose(l3_and_l4, img + l4, rtol=1e-4, atol=1e-5)


def test_hu_threshold_and_window(phantom, view):
    vol = phantom.volume
    full = render(vol, np.eye(4), view)
    thr = render(vol, np.eye(4), view, hu_threshold=200.0)
    win = render(vol, np.eye(4), view, hu_range=(200.0, 1e6))
    np.testing.assert_allclose(thr, win, rtol=1e-5, atol=1e-6)  # the same voxels kept
    assert 0 < thr.max() < full.max()
    hu_bone = np.where(vol.hu >= 200.0, vol.hu, -1000.0)
    from carmnav.ct import Volume

    np.testing.assert_allclose(thr, render(Volume(hu_bone, vol.ct_from_voxel), np.eye(4), view), rtol=1e-5,
                               atol=1e-6)
    narrow = render(vol, np.eye(4), view, hu_range=(-100.0, 100.0))  # soft tissue only
    assert 0 < narrow.max() < full.max()


def test_pyramid_level_approximates_the_full_resolution_image(phantom):
    proj = look_at(phantom.volume.centre_ct(), [0.2, 1.0, 0.1], 600.0, size=(96, 112), spacing=3.0)
    pv = prepare(phantom.volume)
    full = render(pv, np.eye(4), proj, method="exact")
    coarse = render(pv, np.eye(4), proj, level=1)
    assert coarse.shape == (48, 56)
    assert pv.at_level(1).shape[0] <= (pv.shape[0] + 1) // 2 + 1
    block = full.reshape(48, 2, 56, 2).mean(axis=(1, 3))
    assert ncc(coarse, block) > 0.995
    assert abs(coarse.sum() / block.sum() - 1) < 0.01  # pooling keeps the attenuation
    assert pv.at_level(1) is pv.at_level(1)  # cached


def test_prepared_volume_is_reused_and_rejects_re_preparation(phantom, view):
    vol = phantom.volume
    a = render(vol, np.eye(4), view)
    b = render(vol, np.eye(4), view)
    np.testing.assert_array_equal(a, b)
    assert any(k[0] == "drr.prepare" for k in vol.cache_keys() if isinstance(k, tuple))
    pv = prepare(vol)
    with pytest.raises(InputError, match="prepare"):
        render(pv, np.eye(4), view, hu_threshold=0.0)


def test_mask_errors(phantom):
    vol = phantom.volume
    with pytest.raises(LabelError, match="no voxel"):
        prepare(vol, mask=phantom.labels, labels=[99])
    with pytest.raises(LabelError, match="unknown label"):
        prepare(vol, mask=phantom.labels, labels=["vertebrae_T99"])
    with pytest.raises(InputError, match="shape"):
        prepare(vol, mask=np.ones((3, 3, 3), bool))
    with pytest.raises(InputError, match="nothing to render"):
        prepare(vol, mask=np.zeros(vol.shape, bool))


def test_pyramid_pooling_keeps_geometry_on_anisotropic_grids():
    """A bright 4x4x2 block on a 0.5 x 0.5 x 2 mm grid: the level-2 render puts its centroid where the
    Projector predicts and keeps its total attenuation."""
    from drr_helpers import oblique_affine

    from carmnav.ct import Volume

    shape = (40, 36, 12)
    hu = np.full(shape, -1000.0, np.float32)
    hu[21:25, 9:13, 6:8] = 3000.0
    vol = Volume(hu, oblique_affine(shape, (0.5, 0.5, 2.0)))
    centre = vol.ct_from_voxel @ np.array([22.5, 10.5, 6.5, 1.0])
    proj = look_at(centre[:3] + [3.0, -2.0, 1.0], [0.2, 0.3, 1.0], 400.0, sdd_mm=800.0, size=(96, 96), spacing=0.5)
    pv = prepare(vol)
    assert tuple(np.round(pv.at_level(2).spacing, 6)) == (2.0, 2.0, 2.0)  # x4, x4, x1: isotropic first
    for level in (0, 1, 2):
        img = render(pv, np.eye(4), proj, level=level, method="exact")
        p = proj.downsampled(2**level)
        (u0, v0), = p.project(centre[:3])
        v, u = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
        w = img / img.sum()
        np.testing.assert_allclose([(w * u).sum(), (w * v).sum()], [u0, v0], atol=0.25)
        # Total attenuation (sum over the detector area) is kept by pooling.
        area = p.pixel_spacing_mm[0] * p.pixel_spacing_mm[1]
        if level == 0:
            total0 = img.sum() * area
        else:
            assert abs(img.sum() * area / total0 - 1) < 0.02


def test_levels_compose(phantom):
    pv = prepare(phantom.volume)
    two = pv.at_level(2)
    assert pv.at_level(1).at_level(2).shape == two.shape
    np.testing.assert_allclose(pv.at_level(1).at_level(2).spacing, two.spacing)
    with pytest.raises(InputError, match="already at level"):
        two.at_level(1)
