"""The overlay PNG of ``carmnav register`` drawn from a coarser volume level (``write_overlay(..., level=L)``):
the DRR is the full-resolution one, to within the pyramid's pooling, and the picture is the same picture."""

import numpy as np
import pytest
from PIL import Image

from carmnav.drr import ncc, prepare, render
from carmnav.geometry import from_rotvec
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.registration import carm_view, simulate_views, write_overlay


@pytest.fixture(scope="module")
def case():
    """The 1 mm phantom, an AP and a lateral 512^2 view at 0.8 mm of its centre, a simulated exposure each."""
    ph = make_phantom(0, PhantomConfig(spacing_mm=1.0))
    dv = prepare(ph.volume, hu_threshold=-800.0)
    pose = from_rotvec([0.02, -0.01, 0.03], [2.0, -3.0, 5.0])
    centre = pose[:3, :3] @ (dv.ct_from_voxel[:3, :3] @ (np.array(dv.shape) / 2) + dv.ct_from_voxel[:3, 3]) \
        + pose[:3, 3]
    views = [carm_view(centre, lao_deg=a, size_px=(512, 512), pixel_spacing_mm=(0.8, 0.8)) for a in (0.0, 90.0)]
    xr = simulate_views(dv, pose, views, seed=3)
    return dv, pose, xr


def _png(path) -> np.ndarray:
    return np.asarray(Image.open(path), dtype=float)


def test_an_overlay_from_level_1_shows_the_same_picture(case, tmp_path):
    dv, pose, xr = case
    for k, (img, p) in enumerate(xr):
        full = _png(write_overlay(tmp_path / f"l0_{k}.png", dv, pose, img, p))
        coarse = _png(write_overlay(tmp_path / f"l1_{k}.png", dv, pose, img, p, level=1))
        assert full.shape == coarse.shape == (512, 512, 3)
        # the grey X-ray is the same pixels; only the green edges of the DRR may move (measured NCC of the two
        # pictures: 0.957 AP, 0.976 lateral here, where level 1 is 2 mm voxels; on the chest CT 0.995 and 0.992,
        # docs/registration.md): the outlines stay, low-contrast inner edges may drop out
        grey = (full[..., 0] == full[..., 1]) & (coarse[..., 0] == coarse[..., 1])
        assert grey.mean() > 0.9 and np.array_equal(full[grey], coarse[grey])
        assert ncc(full.ravel(), coarse.ravel()) > 0.95
        # the DRR behind the edges: level 1 at half the pixels against the full-resolution DRR, block-averaged
        # to the same pixels (an independent path: the level-0 volume and detector, pooled afterwards)
        d0 = render(dv, pose, p)
        d1 = render(dv, pose, p, level=1)
        pooled = d0.reshape(256, 2, 256, 2).mean(axis=(1, 3))
        assert ncc(d1, pooled) > 0.995
        assert abs(float(d1.sum()) * 4 / float(d0.sum()) - 1) < 0.01  # the total attenuation is kept


def test_small_detectors_fall_back_to_the_full_volume(case, tmp_path):
    dv, pose, xr = case
    img, p = xr[0]
    from dataclasses import replace

    small = replace(p, size_px=(24, 24), principal_point_px=(11.5, 11.5))
    a = _png(write_overlay(tmp_path / "a.png", dv, pose, img[:24, :24], small))
    b = _png(write_overlay(tmp_path / "b.png", dv, pose, img[:24, :24], small, level=2))
    assert np.array_equal(a, b)  # too few pixels for level 2 or 1: the level-0 DRR, the same file
