"""Bad CT and label input: each case raises its documented InputError subclass with a clear one-line message."""

import gzip

import nibabel as nib
import numpy as np
import pytest
import SimpleITK as sitk

from carmnav.ct import LabelMap, Volume, load_labels, load_volume, roi, save_volume
from carmnav.errors import InputError, LabelError, VolumeFileError


def _nifti(path, data, affine=None):
    nib.save(nib.Nifti1Image(data, np.diag([0.8, 0.8, 2.0, 1.0]) if affine is None else affine), str(path))
    return path


def _raises(exc, call, *needles):
    with pytest.raises(exc) as err:
        call()
    msg = str(err.value)
    assert "\n" not in msg and len(msg) < 400, msg
    for needle in needles:
        assert needle in msg, msg
    assert isinstance(err.value, InputError)
    return msg


def test_missing_file(tmp_path):
    _raises(VolumeFileError, lambda: load_volume(tmp_path / "nope.nii.gz"), "nope.nii.gz", "no such file")


def test_truncated_nii_gz(tmp_path):
    noise = np.random.default_rng(0).integers(-1000, 1000, (20, 20, 20)).astype(np.int16)
    good = _nifti(tmp_path / "good.nii.gz", noise)
    data = good.read_bytes()
    assert len(data) > 2000
    for n in (10, 200, 1000, len(data) // 2, len(data) - 8, len(data) - 1):
        p = tmp_path / f"cut{n}.nii.gz"
        p.write_bytes(data[:n])
        _raises(VolumeFileError, lambda p=p: load_volume(p), str(p.name))


def test_truncated_uncompressed_nii(tmp_path):
    good = _nifti(tmp_path / "good.nii", np.zeros((20, 20, 20), np.int16))
    p = tmp_path / "cut.nii"
    p.write_bytes(good.read_bytes()[:5000])
    _raises(VolumeFileError, lambda: load_volume(p), "cut.nii")


def test_header_claiming_huge_data_is_rejected_without_reading(tmp_path):
    # A corrupt dim field must give an error, not an attempt to allocate terabytes.
    img = nib.Nifti1Image(np.zeros((4, 4, 4), np.float64), np.eye(4))
    img.header["dim"][1:4] = [30000, 30000, 30000]
    raw = img.header.binaryblock + b"\0" * 4 + np.zeros(64).tobytes()
    for name, payload in [("huge.nii", raw), ("huge.nii.gz", gzip.compress(raw))]:
        p = tmp_path / name
        p.write_bytes(payload)
        _raises(VolumeFileError, lambda p=p: load_volume(p), name)


def test_2d_nifti_is_not_a_volume(tmp_path):
    p = _nifti(tmp_path / "slice.nii.gz", np.zeros((32, 32), np.int16))
    _raises(VolumeFileError, lambda: load_volume(p), "3D")


def test_4d_series_is_not_a_volume(tmp_path):
    p = _nifti(tmp_path / "series.nii.gz", np.zeros((8, 8, 8, 3), np.int16))
    _raises(VolumeFileError, lambda: load_volume(p), "3D")
    # A trailing singleton dimension is fine.
    q = _nifti(tmp_path / "single.nii.gz", np.zeros((8, 8, 8, 1), np.int16))
    assert load_volume(q).shape == (8, 8, 8)


def test_nan_voxels(tmp_path):
    data = np.zeros((8, 8, 8), np.float32)
    data[1, 2, 3] = np.nan
    data[4, 4, 4] = np.inf
    p = _nifti(tmp_path / "nan.nii.gz", data)
    _raises(VolumeFileError, lambda: load_volume(p), "2 voxels", "NaN")


def test_singular_affine(tmp_path):
    a = np.diag([0.8, 0.8, 2.0, 1.0])
    a[:3, 2] = a[:3, 0]  # repeated axis
    img = nib.Nifti1Image(np.zeros((8, 8, 8), np.int16), None)
    img.set_sform(a, code=1)
    p = tmp_path / "singular.nii.gz"
    nib.save(img, str(p))
    _raises(VolumeFileError, lambda: load_volume(p), "singular")
    _raises(VolumeFileError, lambda: Volume(np.zeros((2, 2, 2)), np.diag([1.0, 0.0, 1.0, 1.0])), "singular")
    _raises(VolumeFileError, lambda: Volume(np.zeros((2, 2, 2)), np.full((4, 4), np.nan)), "NaN")


def test_save_refuses_values_that_would_wrap(tmp_path):
    vol = Volume(np.full((2, 2, 2), 40000.0, np.float32), np.eye(4))
    _raises(VolumeFileError, lambda: save_volume(vol, tmp_path / "big.nii.gz"), "int16", "float32")
    assert not list(tmp_path.iterdir())  # nothing written
    back = load_volume(save_volume(vol, tmp_path / "big.nii.gz", dtype=np.float32))
    np.testing.assert_array_equal(back.hu, 40000.0)


def test_non_numeric_or_complex_voxels():
    _raises(VolumeFileError, lambda: Volume(np.full((2, 2, 2), "a"), np.eye(4)), "voxel type")
    _raises(VolumeFileError, lambda: Volume(np.zeros((2, 2, 2), complex), np.eye(4)), "voxel type")


def test_unknown_format_and_empty_folder(tmp_path):
    p = tmp_path / "ct.txt"
    p.write_text("hello")
    _raises(VolumeFileError, lambda: load_volume(p), "unknown volume format")
    (tmp_path / "empty").mkdir()
    _raises(VolumeFileError, lambda: load_volume(tmp_path / "empty"), "no DICOM series")
    _raises(VolumeFileError, lambda: save_volume(Volume(np.zeros((2, 2, 2)), np.eye(4)), tmp_path / "x.png"),
            "cannot write")


def test_itk_files_not_scalar_3d(tmp_path):
    two_d = tmp_path / "slice.mha"
    sitk.WriteImage(sitk.Image(16, 16, sitk.sitkInt16), str(two_d))
    _raises(VolumeFileError, lambda: load_volume(two_d), "3D")
    vec = tmp_path / "vector.nrrd"
    sitk.WriteImage(sitk.Image([4, 4, 4], sitk.sitkVectorFloat32, 3), str(vec))
    _raises(VolumeFileError, lambda: load_volume(vec), "components")
    bad = tmp_path / "garbage.mha"
    bad.write_bytes(b"ObjectType = Image\nNDims = 3\n")
    _raises(VolumeFileError, lambda: load_volume(bad), "garbage.mha")


def test_single_dicom_slice(tmp_path):
    img = sitk.Image(8, 8, sitk.sitkInt16)
    folder = tmp_path / "one"
    folder.mkdir()
    img.SetMetaData("0008|0060", "CT")
    img.SetMetaData("0020|000e", "1.2.3.4.5")
    sitk.WriteImage(img, str(folder / "a.dcm"))
    _raises(VolumeFileError, lambda: load_volume(folder), "single slice")


def test_dicom_slice_of_another_size(tmp_path):
    import shutil

    from ct_helpers import write_dicom_series

    a = np.diag([0.8, 0.9, 2.0, 1.0])
    write_dicom_series(tmp_path / "good", np.zeros((6, 5, 4), np.int16), a)
    write_dicom_series(tmp_path / "wide", np.zeros((9, 5, 4), np.int16), a)
    shutil.copy(tmp_path / "wide" / "slice_002.dcm", tmp_path / "good" / "slice_002.dcm")
    _raises(VolumeFileError, lambda: load_volume(tmp_path / "good"), "DICOM series could not be read", "size")


def test_labels_bad_values_and_unknown_name(tmp_path):
    p = _nifti(tmp_path / "lab.nii.gz", np.full((4, 4, 4), 1.5, np.float32))
    _raises(VolumeFileError, lambda: load_labels(p, names={}), "integers")
    lm = LabelMap(np.ones((4, 4, 4), np.int32), np.eye(4), {1: "vertebrae_L1"})
    _raises(LabelError, lambda: roi(lm, "vertebrae_L9"), "vertebrae_L9", "vertebrae_L1")
    _raises(LabelError, lambda: lm.mask("liver"), "liver")


def test_gzip_through_isal_and_the_standard_library_agree_and_fail_alike(tmp_path, monkeypatch):
    """The .nii.gz reader decompresses with ISA-L when it is installed; the standard library's gzip must give the
    same bytes, and a damaged stream is the same one-line VolumeFileError either way."""
    import carmnav.ct._io as io

    payload = np.random.default_rng(1).integers(0, 255, 200_000, dtype=np.uint8).tobytes() * 3
    packed = gzip.compress(payload)
    assert io._gunzip(packed) == payload == gzip.decompress(packed)
    vol = Volume(np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6), np.eye(4))
    good = save_volume(vol, tmp_path / "v.nii.gz")
    data = good.read_bytes()
    bad = tmp_path / "bad.nii.gz"
    bad.write_bytes(data[:40] + bytes(b ^ 0xFF for b in data[40:80]) + data[80:])
    for isal_there in (True, False):
        if not isal_there:
            monkeypatch.setattr(io, "_isal_decompress", None)
        np.testing.assert_array_equal(load_volume(good).hu, vol.hu)
        with pytest.raises(VolumeFileError, match="damaged or truncated"):
            load_volume(bad)
