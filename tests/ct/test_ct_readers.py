"""Every CT reader (NIfTI, MHA, NRRD, DICOM series) puts the same voxel content at the same CT-frame position.

The files are written here with the format's own library (nibabel, SimpleITK, a hand-written NRRD header), with
the LPS conversion for ITK formats done by hand, so the readers are checked against independent writers.
"""

import numpy as np
import pytest
import SimpleITK as sitk
from ct_helpers import itk_image, write_dicom_series

from carmnav.ct import RAS_FROM_LPS, LabelMap, Volume, load_labels, load_volume, save_labels, save_volume
from carmnav.geometry import from_rotvec

SHAPE = (12, 10, 8)
SPACING = np.array([0.8, 0.9, 2.0])
BRIGHT = (3, 7, 5)
SECOND = (9, 2, 1)


def _array():
    rng = np.random.default_rng(0)
    arr = rng.integers(-1000, 400, size=SHAPE).astype(np.int16)
    arr[BRIGHT] = 3000
    arr[SECOND] = 2000
    return arr


def _affine(handed):
    """Oblique ct_from_voxel (RAS, mm); 'left' flips the i axis (det < 0, as in LAS files)."""
    a = from_rotvec([0.2, -0.3, 0.4], [-50.0, 30.0, 100.0])
    a[:3, :3] = a[:3, :3] @ np.diag(SPACING)
    if handed == "left":
        a[:3, 0] *= -1
    return a


def _write_nifti(path, arr, a, form="both"):
    import nibabel as nib

    img = nib.Nifti1Image(arr, None)
    if form in ("both", "sform"):
        img.set_sform(a, code=1)
    if form in ("both", "qform"):
        img.set_qform(a, code=1)
    nib.save(img, str(path))


def _write_nrrd_ras(path, arr, a):
    """A NRRD in RAS space, header written by hand (ITK must convert it to LPS on read)."""
    vec = " ".join("(" + ",".join(f"{x:.17g}" for x in a[:3, c]) + ")" for c in range(3))
    header = (
        "NRRD0004\ntype: short\ndimension: 3\nspace: right-anterior-superior\n"
        f"sizes: {arr.shape[0]} {arr.shape[1]} {arr.shape[2]}\nspace directions: {vec}\n"
        "kinds: domain domain domain\nendian: little\nencoding: raw\n"
        "space origin: (" + ",".join(f"{x:.17g}" for x in a[:3, 3]) + ")\n\n"
    )
    path.write_bytes(header.encode() + np.asarray(arr, "<i2").tobytes(order="F"))


def _world_of(vol, ijk):
    return vol.ct_from_voxel[:3, :3] @ np.asarray(ijk, float) + vol.ct_from_voxel[:3, 3]


def _check_same_content(vol, arr, a):
    """Every voxel of the original sits at the same CT position, with the same value, in ``vol``."""
    ijk = np.argwhere(np.ones(SHAPE, bool)).astype(float)
    p_ct = ijk @ a[:3, :3].T + a[:3, 3]
    back = p_ct @ vol.voxel_from_ct[:3, :3].T + vol.voxel_from_ct[:3, 3]
    np.testing.assert_allclose(back, np.round(back), atol=1e-3)
    idx = np.round(back).astype(int)
    assert np.all(idx >= 0) and np.all(idx < np.array(vol.shape))
    np.testing.assert_array_equal(vol.hu[tuple(idx.T)], arr[tuple(ijk.astype(int).T)])
    # The bright voxel, found by content.
    found = np.unravel_index(np.argmax(vol.hu), vol.shape)
    np.testing.assert_allclose(_world_of(vol, found), a[:3, :3] @ BRIGHT + a[:3, 3], atol=1e-3)
    np.testing.assert_allclose(np.sort(vol.spacing), np.sort(SPACING), rtol=1e-5)


@pytest.mark.parametrize("handed", ["right", "left"])
@pytest.mark.parametrize("fmt", ["nii", "nii.gz", "nii-qform", "nii-sform", "mha", "nrrd", "nrrd-ras", "dicom"])
def test_every_reader_same_ct_position(tmp_path, fmt, handed):
    arr, a = _array(), _affine(handed)
    if fmt.startswith("nii"):
        path = tmp_path / ("ct.nii.gz" if fmt == "nii.gz" else "ct.nii")
        _write_nifti(path, arr, a, form=fmt.split("-")[1] if "-" in fmt else "both")
    elif fmt in ("mha", "nrrd"):
        path = tmp_path / f"ct.{fmt}"
        sitk.WriteImage(itk_image(arr, a), str(path))
    elif fmt == "nrrd-ras":
        path = tmp_path / "ct.nrrd"
        _write_nrrd_ras(path, arr, a)
    else:
        path = tmp_path / "series"
        write_dicom_series(path, arr, a)
    vol = load_volume(path)
    assert vol.hu.dtype == np.float32
    if fmt == "dicom" and handed == "left":
        # DICOM cannot store a left-handed grid: the slices come back in the other order, the content stays put.
        assert np.linalg.det(vol.ct_from_voxel[:3, :3]) > 0
    else:
        np.testing.assert_allclose(vol.ct_from_voxel, a, atol=1e-5)
        np.testing.assert_array_equal(vol.hu, arr)
    _check_same_content(vol, arr, a)


def test_dicom_file_path_reads_its_series(tmp_path):
    arr, a = _array(), _affine("right")
    write_dicom_series(tmp_path / "series", arr, a)
    vol = load_volume(tmp_path / "series" / "slice_003.dcm")
    _check_same_content(vol, arr, a)


def test_nifti_scaling_is_applied(tmp_path):
    import nibabel as nib

    raw = np.arange(24, dtype=np.int16).reshape(2, 3, 4)
    img = nib.Nifti1Image(raw, np.eye(4))
    img.header.set_slope_inter(2.0, -1024.0)
    nib.save(img, str(tmp_path / "scaled.nii.gz"))
    np.testing.assert_array_equal(load_volume(tmp_path / "scaled.nii.gz").hu, 2.0 * raw - 1024.0)


def test_nifti_agrees_with_itk_reading_it(tmp_path):
    # Second, independent NIfTI reader: ITK's (LPS), converted by hand.
    arr, a = _array(), _affine("left")
    path = tmp_path / "ct.nii.gz"
    _write_nifti(path, arr, a)
    img = sitk.ReadImage(str(path))
    lps = np.eye(4)
    lps[:3, :3] = np.array(img.GetDirection()).reshape(3, 3) * np.array(img.GetSpacing())
    lps[:3, 3] = img.GetOrigin()
    np.testing.assert_allclose(load_volume(path).ct_from_voxel, RAS_FROM_LPS @ lps, atol=1e-4)


@pytest.mark.parametrize("suffix", [".nii.gz", ".nii", ".mha", ".nrrd"])
def test_save_load_round_trip(tmp_path, suffix):
    arr, a = _array(), _affine("left")
    vol = Volume(arr.astype(np.float32), a, name="synthetic")
    path = save_volume(vol, tmp_path / f"out{suffix}")
    back = load_volume(path)
    np.testing.assert_allclose(back.ct_from_voxel, a, atol=1e-5)
    np.testing.assert_array_equal(back.hu, vol.hu)
    assert back.name == path.name
    labels = LabelMap((arr > 0).astype(np.int32) * 7, a, {7: "bone"})
    lpath = save_labels(labels, tmp_path / f"lab{suffix}")
    lback = load_labels(lpath, names={7: "bone"})
    np.testing.assert_array_equal(lback.labels, labels.labels)
    np.testing.assert_allclose(lback.ct_from_voxel, a, atol=1e-5)
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_volume_geometry_helpers():
    a = _affine("left")
    vol = Volume(_array().astype(np.float32), a)
    np.testing.assert_allclose(vol.spacing, SPACING)
    np.testing.assert_allclose(vol.voxel_from_ct @ a, np.eye(4), atol=1e-12)
    # Centre: the mean of the eight box corners, and the image of the central voxel index.
    np.testing.assert_allclose(vol.centre_ct(), vol.corners_ct().mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(vol.centre_ct(), _world_of(vol, (np.array(SHAPE) - 1) / 2), atol=1e-9)
    # Corners lie half a voxel outside the outer voxel centres.
    c = vol.corners_ct()
    np.testing.assert_allclose(c[0], _world_of(vol, [-0.5, -0.5, -0.5]))
    np.testing.assert_allclose(c[7], _world_of(vol, np.array(SHAPE) - 0.5))
    assert Volume(vol.hu, np.diag([-0.7, -0.7, 2.5, 1])).orientation_code() == "LPS"
    assert Volume(vol.hu, np.diag([-0.7, 0.7, 2.5, 1])).orientation_code() == "LAS"
    assert Volume(vol.hu, np.diag([0.7, 0.7, 2.5, 1])).orientation_code() == "RAS"
    assert not vol.hu.flags.writeable
