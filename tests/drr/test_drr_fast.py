"""The fast kernels (column runs, Joseph) against their references and the exact oracle, and their invariances."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at, ncc, oblique_affine

from carmnav.ct import Volume
from carmnav.drr import prepare, render
from carmnav.drr._kernels import joseph_reference, siddon_reference
from carmnav.drr._render import _voxel_from_source, ray_parameters
from carmnav.geometry import from_euler


def _random_volume(shape=(13, 9, 11), seed=2, sparse=False) -> Volume:
    rng = np.random.default_rng(seed)
    hu = rng.uniform(-1000, 1500, shape).astype(np.float32)
    if sparse:  # mostly air, so the occupied-span skipping has work to do
        hu[rng.uniform(size=shape) < 0.85] = -1000.0
    return Volume(hu, oblique_affine(shape, (1.2, 1.7, 0.9)))


POSES = ((200.0, [0.4, 0.9, -0.2]), (3.0, [1.0, 0.1, 0.0]), (150.0, [0.1, 0.2, -1.0]), (90.0, [0.0, 1.0, 0.0]))


def _reference_inputs(pv, proj):
    vfs = _voxel_from_source(pv, np.eye(4)[None], proj)
    s, a0, a1, a2, g = ray_parameters(vfs, proj)
    return pv.mu, s[0], a0[0], a1[0], a2[0], g, *proj.size_px


@pytest.mark.parametrize("sparse", [False, True])
def test_fast_runs_kernel_equals_siddon_formulations(sparse):
    vol = _random_volume(sparse=sparse)
    pv = prepare(vol, crop=False)
    for distance, direction in POSES:
        proj = look_at(vol.centre_ct(), direction, distance, sdd_mm=400.0, size=(9, 11), spacing=4.0)
        ref = siddon_reference(*_reference_inputs(pv, proj))
        assert np.count_nonzero(ref) > 20
        np.testing.assert_allclose(render(pv, np.eye(4), proj, method="exact"), ref, rtol=1e-5, atol=1e-6)
        for contiguous in (True, False):
            img = render(pv, np.eye(4), proj, method="fast", contiguous_ray_axis=contiguous)
            np.testing.assert_allclose(img, ref, rtol=1e-5, atol=1e-6)


def test_fast_on_axis_aligned_rays_through_voxel_faces():
    """Rays along grid lines and through voxel faces and edges: the degenerate cases of a column walk."""
    shape = (6, 7, 8)
    hu = np.random.default_rng(5).uniform(-1000, 1000, shape).astype(np.float32)
    aff = np.diag([1.0, 1.0, 1.0, 1.0])
    vol = Volume(hu, aff)
    pv = prepare(vol, crop=False)
    # Parallel-ish beam along +k from far away; pixel pitch 0.5 voxel at the volume puts rays on voxel faces.
    proj = look_at([2.5, 3.0, 3.5], [0, 0, 1.0], 1e5, sdd_mm=1e5 + 3.5, size=(16, 14), spacing=0.5)
    ref = siddon_reference(*_reference_inputs(pv, proj))
    np.testing.assert_allclose(render(pv, np.eye(4), proj, method="fast"), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(render(pv, np.eye(4), proj, method="exact"), ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("sparse", [False, True])
def test_joseph_kernel_equals_numpy_reference(sparse):
    vol = _random_volume(sparse=sparse)
    pv = prepare(vol, crop=False)
    for distance, direction in POSES:
        proj = look_at(vol.centre_ct(), direction, distance, sdd_mm=400.0, size=(9, 11), spacing=4.0)
        ref = joseph_reference(*_reference_inputs(pv, proj))
        assert np.count_nonzero(ref) > 20
        for contiguous in (True, False):
            img = render(pv, np.eye(4), proj, method="joseph", contiguous_ray_axis=contiguous)
            np.testing.assert_allclose(img, ref, rtol=2e-5, atol=1e-6)


def test_fast_and_joseph_against_exact_on_phantom(phantom):
    vol = phantom.volume
    for direction in ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.7, 0.3]):
        proj = look_at(vol.centre_ct(), direction, 600.0, size=(64, 64), spacing=6.0)
        fast = render(vol, np.eye(4), proj, method="fast")
        exact = render(vol, np.eye(4), proj, method="exact")
        joseph = render(vol, np.eye(4), proj, method="joseph")
        assert exact.max() > 1.0
        assert ncc(fast, exact) >= 0.9999
        assert np.abs(fast - exact).max() <= 1e-4 * exact.max()
        # Joseph integrates the interpolated volume: close, but not the same function at sharp edges.
        assert ncc(joseph, exact) >= 0.999


def test_crop_and_layout_do_not_change_the_image(phantom):
    vol = phantom.volume
    proj = look_at(vol.centre_ct() + [5, -3, 8], [0.2, 1.0, 0.4], 500.0, size=(40, 48), spacing=6.0)
    for method in ("fast", "joseph", "exact"):
        full = render(prepare(vol, crop=False), np.eye(4), proj, method=method, contiguous_ray_axis=False)
        cropped = render(prepare(vol, crop=True), np.eye(4), proj, method=method, contiguous_ray_axis=True)
        np.testing.assert_allclose(cropped, full, rtol=1e-4, atol=1e-5)


def test_batch_equals_one_pose_at_a_time(phantom):
    pv = prepare(phantom.volume)
    proj = look_at(phantom.volume.centre_ct(), [0, 1.0, 0], 600.0, size=(24, 32), spacing=8.0)
    c = phantom.volume.centre_ct()
    poses = []
    for k, ang in enumerate(([0, 0, 0], [0.1, -0.05, 0.2], [0.0, 0.3, -0.1])):
        t = from_euler("xyz", ang)
        t[:3, 3] = c - t[:3, :3] @ c + [k * 3.0, -2.0 * k, k]
        poses.append(t)
    batch = render(pv, np.stack(poses), proj)
    assert batch.shape == (3, 24, 32)
    for t, img in zip(poses, batch, strict=True):
        np.testing.assert_array_equal(img, render(pv, t, proj))
    assert ncc(batch[0], batch[1]) < 0.999  # the poses differ


def test_moving_the_ct_equals_moving_the_source_the_other_way(phantom):
    """render(T, P) == render(I, P posed by inverse(T)): tracker_from_ct is applied, not ignored or inverted."""
    vol = phantom.volume
    proj = look_at(vol.centre_ct(), [0.3, 1.0, 0.0], 600.0, size=(32, 32), spacing=8.0)
    t = from_euler("zyx", [0.2, -0.1, 0.05], [10.0, -20.0, 5.0])
    moved = render(vol, t, proj, method="exact")
    ct_from_tracker = np.linalg.inv(t)
    same = render(vol, np.eye(4), proj.with_pose(ct_from_tracker @ proj.tracker_from_source), method="exact")
    np.testing.assert_allclose(moved, same, rtol=1e-4, atol=1e-5)
    assert ncc(moved, render(vol, np.eye(4), proj, method="exact")) < 0.99
