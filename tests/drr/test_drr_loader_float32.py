"""The loader's float32 path (slabs converted by two threads, no full-size temporary) gives nibabel's own values:
plain and gzipped NIfTI, unscaled and scaled (integer scaling done in float32, fractional by nibabel)."""

import nibabel as nib
import numpy as np
import pytest

from carmnav.ct import load_volume


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@pytest.mark.parametrize("dtype,slope,inter", [(np.int16, None, None), (np.int16, 1.0, -1024.0),
                                               (np.uint16, 2.0, -1000.0), (np.int16, 0.37, -12.5),
                                               (np.float32, None, None), (np.uint8, 1.0, 0.0)])
def test_load_volume_matches_nibabel(tmp_path, suffix, dtype, slope, inter):
    rng = np.random.default_rng(1)
    shape = (17, 13, 35)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        raw = rng.integers(max(info.min, -3000), min(info.max, 3000), shape).astype(dtype)
    else:
        raw = rng.normal(0, 500, shape).astype(dtype)
    aff = np.diag([0.7, -0.8, 2.5, 1.0])
    img = nib.Nifti1Image(raw, aff)
    if slope is not None:
        img.header.set_slope_inter(slope, inter)
    path = tmp_path / f"ct{suffix}"
    nib.save(img, str(path))
    expected = np.asanyarray(nib.load(str(path)).dataobj).astype(np.float32)
    vol = load_volume(path)
    assert vol.hu.dtype == np.float32 and vol.hu.shape == shape
    np.testing.assert_array_equal(vol.hu, expected)
    np.testing.assert_allclose(vol.ct_from_voxel, aff)


def test_non_finite_voxels_are_refused(tmp_path):
    raw = np.zeros((5, 6, 7), dtype=np.float32)
    raw[2, 3, 4] = np.inf
    path = tmp_path / "bad.nii"
    nib.save(nib.Nifti1Image(raw, np.eye(4)), str(path))
    with pytest.raises(Exception, match="NaN or infinite"):
        load_volume(path)
