"""``carmnav drr`` tells the truth: a source inside the CT is warned about (with its distance), ``--image-up``
puts the named direction at the top of the image, PNGs are windowed on the body, and one writer makes X-ray
files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.ct import Volume, save_volume
from carmnav.geometry import Projector, from_euler, make_transform
from carmnav.io import read_image, read_json, read_xray, write_xray

runner = CliRunner()


def _drr_subprocess(*args):
    return subprocess.run([sys.executable, "-m", "carmnav", "drr", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("rotated", [False, True])
def test_source_inside_the_ct_is_warned_with_its_distance(tmp_path, rotated):
    n, spacing = np.array([20, 30, 40]), 2.0
    rot = from_euler("zyx", [0.4, -0.3, 0.2])[:3, :3] if rotated else np.eye(3)
    ct_from_voxel = make_transform(rot * spacing, [-19.0, -29.0, -39.0])
    hu = np.zeros(tuple(n), np.float32)  # water: every ray through it is positive
    save_volume(Volume(hu, ct_from_voxel), tmp_path / "ct.nii.gz")
    source = np.array([3.0, -20.0, 5.0])
    # independent expectation: the point in the box's own axes, against the box's edges (voxel centres +- 0.5)
    local = rot.T @ (source - ct_from_voxel[:3, 3]) / spacing
    expected_mm = min(np.min(local + 0.5), np.min(n - 0.5 - local)) * spacing
    assert expected_mm > 0
    res = _drr_subprocess(tmp_path / "ct.nii.gz", "--source-pose", f"{source[0]},{source[1]},{source[2]},90,0,90",
                          "--size", "8", "--spacing-mm", "2", "--out", tmp_path / "in.npy")
    assert res.returncode == 0, res.stderr
    warn = [ln for ln in res.stderr.splitlines() if "inside the CT" in ln]
    assert len(warn) == 1 and warn[0].startswith("carmnav: warning:"), res.stderr
    assert f"{expected_mm:.1f} mm" in warn[0], (warn[0], expected_mm)
    res = _drr_subprocess(tmp_path / "ct.nii.gz", "--source-pose", "0,-400,0,90,0,90", "--size", "8",
                          "--spacing-mm", "2", "--out", tmp_path / "out.npy")
    assert res.returncode == 0 and "inside the CT" not in res.stderr, res.stderr


@pytest.mark.parametrize("pose, up, probe", [
    ("0,-400,0,90,0,90", "superior", (0, 0, 40)),        # PA beam
    ("0,-400,0,90,0,90", "right", (40, 0, 0)),
    ("-500,0,0,0,90,90", "superior", (0, 0, 40)),         # lateral beam
    ("-353.55,-353.55,0,45,45,90", "inferior", (0, 0, -40)),  # oblique beam
    ("0,0,-500,90,90,0", "anterior", (0, 40, 0)),          # vertical beam
], ids=["pa-superior", "pa-right", "lateral-superior", "oblique-inferior", "vertical-anterior"])
def test_image_up_puts_that_direction_at_the_top(ct_dir, tmp_path, pose, up, probe):
    res = runner.invoke(app, ["drr", str(ct_dir / "ct.nii.gz"), "--source-pose", pose, "--image-up", up,
                              "--size", "16", "--spacing-mm", "8", "--out", str(tmp_path / "u.npy")])
    assert res.exit_code == 0, res.output
    proj = read_xray(tmp_path / "u.json").projector
    (u_up, v_up), (u_down, v_down) = proj.project(np.array([probe, [-c for c in probe]], dtype=float))
    assert v_up < v_down - 1.0  # image rows grow downwards: "up" has the smaller row
    assert abs(u_up - u_down) < 1e-6 * (1 + abs(u_up))
    assert read_json(tmp_path / "u.json")["image_up"] == up


def test_image_up_along_the_beam_falls_back_and_says_so(ct_dir, tmp_path):
    res = _drr_subprocess(ct_dir / "ct.nii.gz", "--source-pose", "0,0,-500,90,90,0", "--image-up", "superior",
                          "--size", "8", "--spacing-mm", "8", "--out", tmp_path / "v.npy")
    assert res.returncode == 0, res.stderr
    assert "warning: --image-up superior is along the beam; anterior" in res.stderr
    proj = read_xray(tmp_path / "v.json").projector
    (_, v_ant), (_, v_post) = proj.project(np.array([[0, 40.0, 0], [0, -40.0, 0]]))
    assert v_ant < v_post


@pytest.mark.parametrize("args, message", [
    (["--image-up", "superior", "--roll-deg", "10"], "not both"),
    (["--image-up", "upwards"], "--image-up must be one of"),
    (["--sdd-mm", "900", "--sdd", "800"], "--sdd-mm only"),
])
def test_image_up_and_alias_errors(ct_dir, tmp_path, args, message):
    res = _drr_subprocess(ct_dir / "ct.nii.gz", "--source-pose", "0,-400,0,90,0,90", "--size", "8", *args,
                          "--out", tmp_path / "e.npy")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error:") and message in lines[0], res.stderr


def test_png_is_windowed_on_the_body_not_crushed_by_extreme_pixels(tmp_path):
    from carmnav.drr._output import write_rendered

    rng = np.random.default_rng(7)
    img = np.zeros((64, 64), np.float32)
    body = np.zeros((64, 64), bool)
    body[10:54, 10:54] = True
    img[body] = rng.uniform(1.0, 2.0, body.sum())
    img[20, 20] = img[30, 40] = img[40, 25] = 100.0  # three metal pixels
    proj = Projector(1000.0, (64, 64), (1.0, 1.0))
    _, side = write_rendered(tmp_path / "w.png", img, proj, body=body)
    lo, hi = read_json(side)["png_window"]
    assert 1.0 <= lo < 1.05 and 1.95 < hi <= 2.0
    levels = read_image(tmp_path / "w.png")
    ordinary = body & (img < 50)
    assert len(np.unique(levels[ordinary])) > 200  # the body uses the grey scale; min..max would give ~3 levels
    assert np.all(levels[img >= 50] == 255) and np.all(levels[~body] == 0)


@pytest.mark.parametrize("suffix", [".npy", ".png", ".tif", ".dcm"])
def test_one_xray_writer_cli_and_library_agree(tmp_path, suffix):
    """write_rendered (the drr CLI's writer) and io.write_xray give the same sidecar and image, every format."""
    from carmnav.drr._output import write_rendered

    img = np.random.default_rng(1).uniform(0, 3, (6, 8)).astype(np.float32)
    proj = Projector(900.0, (6, 8), (0.5, 0.4), tracker_from_source=make_transform(np.eye(3), [1, 2, -500]))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, side_a = write_rendered(tmp_path / "a" / f"x{suffix}", img, proj, method="fast")
    side_b = write_xray(tmp_path / "b" / "x.json", img, proj, image_name=f"x{suffix}", method="fast")
    assert json.loads(side_a.read_text()) == json.loads(side_b.read_text())
    xa, xb = read_xray(side_a), read_xray(side_b)
    np.testing.assert_array_equal(xa.image, xb.image)
    if suffix == ".png":  # 8-bit levels; the sidecar's png_window maps them back
        lo, hi = read_json(side_a)["png_window"]
        np.testing.assert_allclose(xa.image, np.clip(img, lo, hi), atol=(hi - lo) / 255)
    else:  # DICOM stores 16 bits with the rescale back to the values
        np.testing.assert_allclose(xa.image, img, atol=3.0 / 65535 * 1.01 if suffix == ".dcm" else 0)
    assert xa.projector.sdd_mm == 900.0 and xa.projector.pixel_spacing_mm == (0.5, 0.4)
