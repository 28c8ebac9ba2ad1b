"""The preparation's tables against the old NumPy preparation (bit for bit), and its memory against a bound
derived from the data layout (a fresh subprocess, NumPy's allocations traced: no timing)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from carmnav.ct import LabelMap, Volume, hu_to_mu
from carmnav.drr import prepare, render
from carmnav.drr._kernels import PAD, PREFIX_BLOCK
from carmnav.drr._prepare_kernels import block_prefix_reference, layout_reference, prefix_tables
from carmnav.geometry import Projector, beam_frame, make_transform


def _random_ct(shape=(23, 31, 19), order="C", seed=3):
    rng = np.random.default_rng(seed)
    hu = rng.uniform(-1200.0, 1500.0, shape).astype(np.float32)
    hu[:3] = -1000.0  # an air margin to crop
    hu[..., -4:] = -1024.0
    hu.flat[rng.integers(0, hu.size, 50)] = np.float32(-800.29998)  # at the float32 rounding of the threshold
    aff = np.diag([0.8, 0.7, 2.5, 1.0])
    aff[:3, 3] = (-10.0, 5.0, 3.0)
    return Volume(np.asfortranarray(hu) if order == "F" else hu, aff)


def _old_prepare(volume, hu_threshold=None, hu_range=None, mask=None):
    """The NumPy preparation this package used before (hu_to_mu, window, mask, crop): (mu, crop start)."""
    mu = hu_to_mu(volume.hu, 0.02, threshold_hu=hu_threshold)
    if hu_range is not None:
        mu[(volume.hu < hu_range[0]) | (volume.hu > hu_range[1])] = 0.0
    if mask is not None:
        mu[~mask] = 0.0
    nz = [np.nonzero(mu.any(axis=ax))[0] for ax in ((1, 2), (0, 2), (0, 1))]
    lo = np.array([max(a[0] - 1, 0) for a in nz])
    hi = np.array([min(a[-1] + 2, n) for a, n in zip(nz, mu.shape, strict=True)])
    return mu, lo, hi


@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("opts", [{}, {"hu_threshold": -800.29998}, {"hu_range": (-200.5, 900.25)}, {"mask": True}])
def test_layouts_equal_the_numpy_preparation_bit_for_bit(order, opts):
    vol = _random_ct(order=order)
    opts = dict(opts)
    mask = None
    if opts.pop("mask", False):
        mask = np.zeros(vol.shape, dtype=bool)
        mask[5:18, 4:25, 2:15] = True
        opts["mask"] = mask
    mu, lo, hi = _old_prepare(vol, opts.get("hu_threshold"), opts.get("hu_range"), mask)
    pv = prepare(vol, **opts)
    if mask is not None:
        mask[:] = False  # the caller changes its mask after prepare(): the preparation must not see it
    np.testing.assert_array_equal(pv.ct_from_voxel[:3, 3], vol.ct_from_voxel[:3, :3] @ lo + vol.ct_from_voxel[:3, 3])
    assert pv.shape == tuple(hi - lo)
    for axis in (1, 0, 2, None):  # the first from the HU, the later ones copied from it
        lay = pv.layout(axis)
        ref = layout_reference(mu, lo, hi, lay.perm)
        assert lay.mu.flags.c_contiguous and lay.mu.dtype == np.float32
        np.testing.assert_array_equal(lay.mu, ref)
    np.testing.assert_array_equal(pv.mu, mu[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])


def test_label_map_mask_and_lazy_mu_view():
    vol = _random_ct()
    lab = np.zeros(vol.shape, dtype=np.int32)
    lab[6:12, 3:20, 4:9] = 7
    lm = LabelMap(lab, vol.ct_from_voxel, {7: "thing"})
    pv = prepare(vol, mask=lm, labels=["thing"])
    mu, lo, hi = _old_prepare(vol, mask=lab == 7)
    np.testing.assert_array_equal(pv.mu, mu[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    assert not pv.mu.flags.writeable


def test_block_prefix_sums_match_float64_cumulative_sums():
    rng = np.random.default_rng(5)
    vol = rng.uniform(0.0, 0.06, (7, 9, 3 * PREFIX_BLOCK + 5)).astype(np.float32)
    local, blocks = prefix_tables(vol, blocked=True)
    ref = block_prefix_reference(vol)
    full, none = prefix_tables(vol, blocked=False)
    assert full.dtype == np.float64 and none.size == 0
    np.testing.assert_allclose(full, ref, rtol=1e-12, atol=1e-12)
    j = np.arange(vol.shape[2])
    got = blocks[:, :, j // PREFIX_BLOCK] + local
    # float32 rounding of the in-block part only: at most PREFIX_BLOCK voxels of at most 0.06
    np.testing.assert_allclose(got, ref, rtol=0, atol=PREFIX_BLOCK * 0.06 * 2.0**-24)
    np.testing.assert_array_equal(blocks[:, :, 1:], ref[:, :, PREFIX_BLOCK::PREFIX_BLOCK][:, :, :blocks.shape[2] - 1])


@pytest.mark.parametrize("blocked", [False, True])
def test_fast_render_of_the_new_tables_matches_exact(monkeypatch, blocked):
    import carmnav.drr._prepare_kernels as pk

    monkeypatch.setattr(pk, "FULL_PREFIX_MAX_VOXELS", 0 if blocked else 1 << 25)
    vol = _random_ct((40, 44, 36), order="F")
    pv = prepare(vol, hu_threshold=-800)
    assert (pv.layout(1).prefix[1].size > 0) == blocked
    c = vol.centre_ct()
    for d in ([0.0, 1.0, 0.1], [1.0, 0.1, 0.2], [0.2, 0.3, 1.0]):
        src = c + 400.0 * np.asarray(d) / np.linalg.norm(d)
        proj = Projector(800.0, (24, 28), (3.0, 3.0), tracker_from_source=make_transform(beam_frame(c - src), src))
        fast = render(pv, np.eye(4), proj, method="fast")
        np.testing.assert_allclose(fast, render(pv, np.eye(4), proj, method="exact"), rtol=1e-5, atol=1e-6)


MEMORY_SCRIPT = r"""
import json, sys, tracemalloc
import numpy as np
import carmnav.drr._prepare_kernels as pk
pk.FULL_PREFIX_MAX_VOXELS = 0  # the block format, as for a CT above 2^25 voxels (too big for a test)
from carmnav.ct import Volume
from carmnav.drr import prepare, render
from carmnav.geometry import Projector, beam_frame, make_transform
n0, n1, n2 = 128, 112, 96
rng = np.random.default_rng(0)
hu = rng.uniform(-500.0, 1500.0, (n0, n1, n2)).astype(np.float32)
hu[:4] = -1000.0
vol = Volume(np.asfortranarray(hu), np.diag([0.7, 0.7, 1.5, 1.0]))
c = vol.centre_ct()
src = c + np.array([0.0, 500.0, 0.0])
proj = Projector(1000.0, (4, 4), (1.0, 1.0), tracker_from_source=make_transform(beam_frame(c - src), src))
small = Volume(np.zeros((8, 8, 8), np.float32), np.eye(4))
render(small, np.eye(4), proj)  # compile or load every kernel outside the measurement
tracemalloc.start()
tracemalloc.reset_peak()
pv = prepare(vol)
img = render(pv, np.eye(4), proj)
_, peak = tracemalloc.get_traced_memory()
print(json.dumps({"peak": peak, "shape": list(pv.shape)}))
"""


def test_preparation_memory_is_bounded_by_the_layout_it_builds():
    """prepare + the first "fast" render of a large CT (the block format) allocate the padded layout (4 bytes per
    voxel), its in-block sums (4) and the per-block sums (8 per 32 voxels), plus small tables: no full-size
    temporary (the old preparation
    allocated about 20 bytes per voxel more: float32 temporaries of hu_to_mu, the crop copy, the padded copy
    and a float64 prefix table)."""
    res = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT], capture_output=True, text=True, check=True)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    n = np.array(out["shape"]) + 2 * PAD
    voxels = int(np.prod(n))
    columns = voxels // int(n.min())  # at most: one block sum more per column for a partial last block
    bound = voxels * (4 + 4 + 8 / PREFIX_BLOCK) + columns * 8 + 1_000_000
    assert out["peak"] <= bound, (out, bound)
    assert out["peak"] >= voxels * 8  # the tables themselves are traced (the measurement sees NumPy's memory)
