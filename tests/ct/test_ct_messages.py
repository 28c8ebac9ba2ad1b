"""Messages a user reads: a missing label names file is named as such, and SimpleITK's own warnings do not leak
before the one error line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from carmnav.ct import LabelMap, load_labels, roi, save_labels
from carmnav.errors import LabelError


def _label_map():
    lab = np.zeros((6, 6, 6), np.uint8)
    lab[2:4, 2:4, 2:4] = 3
    return LabelMap(lab, np.eye(4), {3: "vertebrae_L3"})


def test_missing_label_names_file_is_named(tmp_path):
    save_labels(_label_map(), tmp_path / "labels.nii.gz")  # no labels.csv beside it
    lm = load_labels(tmp_path / "labels.nii.gz")
    assert lm.names == {}
    with pytest.raises(LabelError) as err:
        roi(lm, "vertebrae_L3")
    msg = str(err.value)
    assert "0 names known" not in msg
    assert "missing" in msg and str(tmp_path / "labels.csv") in msg
    assert roi(lm, 3).n_voxels == 8  # ids still work


def test_unknown_name_with_a_names_file_keeps_the_suggestion(tmp_path):
    from carmnav.ct import write_label_table

    save_labels(_label_map(), tmp_path / "labels.nii.gz")
    write_label_table({3: "vertebrae_L3"}, tmp_path / "labels.csv")
    with pytest.raises(LabelError, match="Did you mean vertebrae_L3"):
        roi(load_labels(tmp_path / "labels.nii.gz"), "vertebrae_L4")


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "carmnav", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("make", ["empty_folder", "bad_nrrd"])
def test_itk_warnings_do_not_leak_before_the_error(tmp_path, make):
    if make == "empty_folder":
        target = tmp_path / "empty"
        target.mkdir()
    else:
        target = tmp_path / "ct.nrrd"
        target.write_bytes(b"NRRD0004\ntype: short\ndimension: 3\nsizes: 4 4\nencoding: raw\n\n")
    res = _run_cli("info", target)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error:"), res.stderr


def test_itk_warning_display_is_restored_after_a_read(tmp_path):
    import SimpleITK as sitk

    from carmnav.ct import load_volume
    from carmnav.errors import VolumeFileError

    (tmp_path / "empty").mkdir()
    before = sitk.ProcessObject.GetGlobalWarningDisplay()
    with pytest.raises(VolumeFileError):
        load_volume(tmp_path / "empty")
    assert sitk.ProcessObject.GetGlobalWarningDisplay() == before


def test_label_names_missing_message_in_the_cli(tmp_path, phantom_coarse):
    save_labels(phantom_coarse.labels, tmp_path / "labels.nii.gz")
    from carmnav.ct import save_volume

    save_volume(phantom_coarse.volume, tmp_path / "ct.nii.gz")
    res = _run_cli("drr", tmp_path / "ct.nii.gz", "--source-pose", "0,-600,0,90,0,90", "--size", "8",
                   "--label", "vertebrae_L3", "--out", tmp_path / "x.npy")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "label names file is missing" in lines[0] and "labels.csv" in lines[0], res.stderr


def test_info_says_the_label_names_file_is_missing(tmp_path):
    from typer.testing import CliRunner

    from carmnav.cli import app
    from carmnav.ct import Volume, save_volume

    save_volume(Volume(np.zeros((6, 6, 6), np.float32), np.eye(4)), tmp_path / "ct.nii.gz")
    save_labels(_label_map(), tmp_path / "labels.nii.gz")
    res = CliRunner().invoke(app, ["info", str(tmp_path / "ct.nii.gz")], terminal_width=400)
    assert res.exit_code == 0, res.output
    assert "label names file" in res.output and "missing" in res.output
