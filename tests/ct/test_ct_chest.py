"""The real chest CT (../shared/data/chest-ct): load, orientation, and anatomically plausible vertebra ROIs."""

from pathlib import Path

import numpy as np
import pytest

from carmnav.ct import load_labels, load_volume, roi

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "chest-ct"
pytestmark = pytest.mark.skipif(not (DATA / "ct.nii.gz").exists(),
                                reason=f"chest CT not present at {DATA} (shared data is not part of a clone)")

SPINE = ["vertebrae_L3", "vertebrae_L2", "vertebrae_L1", "vertebrae_T12", "vertebrae_T11", "vertebrae_T10"]


@pytest.fixture(scope="module")
def chest():
    return load_volume(DATA / "ct.nii.gz"), load_labels(DATA / "labels.nii.gz")


def test_load_chest_ct(chest):
    vol, labels = chest
    assert vol.shape == (512, 512, 133)
    assert vol.orientation_code() == "LAS"
    np.testing.assert_allclose(vol.spacing, [0.703125, 0.703125, 2.5])
    np.testing.assert_allclose(labels.ct_from_voxel, vol.ct_from_voxel)
    assert labels.labels.shape == vol.shape
    assert -3100 <= vol.hu.min() < -900 and 1000 < vol.hu.max() <= 4100  # air and bone present, HU range
    assert labels.names[31] == "vertebrae_L1" and labels.names[32] == "vertebrae_T12"  # labels.csv beside it


def test_l1_roi_inside_and_plausible(chest):
    vol, labels = chest
    r = roi(labels, "vertebrae_L1")
    ijk = vol.voxel_from_ct[:3, :3] @ np.c_[r.centre_ct, r.bbox_min_ct, r.bbox_max_ct] + vol.voxel_from_ct[:3, 3:]
    assert np.all(ijk > -0.5) and np.all(ijk < np.array(vol.shape)[:, None] - 0.5)
    assert 20e3 < r.volume_mm3 < 120e3  # an adult L1 with its arch: tens of cm^3
    assert np.all(r.bbox_max_ct - r.bbox_min_ct < 100)
    # Wider than tall: the longest principal axis lies close to the axial plane.
    assert abs(r.axes_ct[2, 0]) < 0.5
    mask = labels.mask("vertebrae_L1")
    assert vol.hu[mask].mean() > 150  # bone
    # The spine lies behind (posterior, -y in RAS) the body's centre and near the midline, at L1's height.
    k = int(round(float((vol.voxel_from_ct[:3, :3] @ r.centre_ct + vol.voxel_from_ct[:3, 3])[2])))
    body = np.argwhere(vol.hu[:, :, k] > -300)
    body_ct = body @ vol.ct_from_voxel[:2, :2].T + vol.ct_from_voxel[:2, 3]
    assert r.centre_ct[1] < body_ct[:, 1].mean() - 20
    assert abs(r.centre_ct[0] - body_ct[:, 0].mean()) < 40


def test_vertebrae_in_anatomical_order(chest):
    _, labels = chest
    rois = [roi(labels, name) for name in SPINE]
    z = np.array([r.centre_ct[2] for r in rois])
    assert np.all(np.diff(z) > 0), f"vertebrae not ordered inferior to superior along +z (S): {z}"
    gaps = np.linalg.norm(np.diff([r.centre_ct for r in rois], axis=0), axis=1)
    assert np.all((gaps > 15) & (gaps < 45)), f"implausible distance between adjacent vertebrae: {gaps}"


def test_l1_position_agrees_with_itk_reading(chest):
    # Independent reader: ITK (LPS) on the same label file; the L1 centroid must be the same CT point.
    import SimpleITK as sitk

    _, labels = chest
    img = sitk.ReadImage(str(DATA / "labels.nii.gz"))
    arr = sitk.GetArrayViewFromImage(img)  # (k, j, i)
    kji = np.argwhere(arr == labels.id_of("vertebrae_L1")).mean(axis=0)
    p_lps = np.array(img.TransformContinuousIndexToPhysicalPoint(kji[::-1].tolist()))
    np.testing.assert_allclose(p_lps * [-1, -1, 1], roi(labels, "vertebrae_L1").centre_ct, atol=1e-3)
