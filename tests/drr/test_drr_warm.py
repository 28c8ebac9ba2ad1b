"""``carmnav.drr._warm.load_kernels`` loads every kernel specialisation that a first DRR of a CT needs.

The check runs in a fresh process: after ``load_kernels()``, real renders of a CT loaded from a .nii.gz (the
Fortran-ordered, read-only float32 HU of ``load_volume``), "fast" with float64 sums and with the block format of
large CTs, "exact" and "joseph", batched and single, add no specialisation to any kernel of the path; and the
images equal those of a process that did not call it.
"""

import subprocess
import sys

import numpy as np

from carmnav.ct import Volume, save_volume

SCRIPT = r"""
import sys
import numpy as np
from carmnav.ct import load_volume
from carmnav.drr import render
from carmnav.geometry import Projector, beam_frame, make_transform
import carmnav.drr._kernels as K
import carmnav.drr._prepare_kernels as PK

KERNELS = {"cast_kernel": K.cast_kernel, "occupied_box": PK.occupied_box, "fill_layout": PK.fill_layout,
           "full_prefix_sums": PK.full_prefix_sums, "block_prefix_sums": PK.block_prefix_sums}

def counts():
    return {name: len(k.signatures) for name, k in KERNELS.items()}

if sys.argv[2] == "warm":
    from carmnav.drr._warm import load_kernels
    load_kernels()
    loaded = counts()
    assert all(loaded.values()), loaded
images = []
for blocked in (False, True):
    PK.FULL_PREFIX_MAX_VOXELS = 0 if blocked else 1 << 25
    vol = load_volume(sys.argv[1])  # a new Volume: its own preparation cache
    c = vol.centre_ct()
    src = c + np.array([0.0, 400.0, 0.0])
    proj = Projector(800.0, (24, 20), (4.0, 4.0), tracker_from_source=make_transform(beam_frame(c - src), src))
    for method in ("fast", "exact", "joseph"):
        images.append(render(vol, np.eye(4), proj, method=method, hu_threshold=-800.0))
        images.append(render(vol, np.stack([np.eye(4)] * 2), proj, method=method, hu_threshold=-800.0)[1])
if sys.argv[2] == "warm":
    assert counts() == loaded, (loaded, counts())
np.save(sys.argv[3], np.stack(images))
print(counts())
"""


def test_load_kernels_leaves_nothing_for_the_first_render_to_load(tmp_path):
    rng = np.random.default_rng(3)
    hu = np.full((30, 26, 18), -1000.0, np.float32)
    hu[5:25, 4:22, 2:16] = rng.integers(-100, 1500, (20, 18, 14))
    ct = save_volume(Volume(hu, np.diag([1.5, 1.5, 2.5, 1.0])), tmp_path / "ct.nii.gz")
    out = {}
    for mode in ("warm", "cold"):
        res = subprocess.run([sys.executable, "-c", SCRIPT, str(ct), mode, str(tmp_path / f"{mode}.npy")],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-3000:]
        out[mode] = np.load(tmp_path / f"{mode}.npy")
    assert out["warm"].shape == (12, 24, 20) and out["warm"].max() > 1.0
    np.testing.assert_array_equal(out["warm"], out["cold"])
