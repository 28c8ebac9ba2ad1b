"""``carmnav drr``: outputs and sidecars, frames, labels, errors; the JIT cache makes a second process skip
compilation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.ct import load_labels, load_volume
from carmnav.drr import render
from carmnav.geometry import SourcePose, from_euler, transform_from_source_pose
from carmnav.io import read_xray, write_transform

runner = CliRunner()
POSE = "0,-400,0,90,0,90"  # source posterior, beam along +y (PA), in the CT frame


def _invoke(*args):
    res = runner.invoke(app, ["drr", *map(str, args)])
    return res


def _pose_projector(sdd=800.0, size=(40, 48), spacing=4.0, pose=POSE):
    from carmnav.geometry import Projector

    x, y, z, a, b, g = (float(v) for v in pose.split(","))
    t = transform_from_source_pose(SourcePose(x, y, z, *np.radians([a, b, g])))
    return Projector(sdd, size, (spacing, spacing), tracker_from_source=t)


def test_npy_output_and_sidecar_match_the_api(ct_dir, tmp_path):
    out = tmp_path / "a.npy"
    res = _invoke(ct_dir / "ct.nii.gz", "--source-pose", POSE, "--sdd-mm", 800, "--size", "40x48", "--spacing-mm", 4,
                  "--out", out)
    assert res.exit_code == 0, res.output
    xr = read_xray(tmp_path / "a.json")
    proj = _pose_projector()
    np.testing.assert_allclose(xr.projector.tracker_from_source, proj.tracker_from_source, atol=1e-12)
    assert xr.values == "line_integral" and xr.image.shape == (40, 48)
    vol = load_volume(ct_dir / "ct.nii.gz")  # as written (int16 HU)
    np.testing.assert_allclose(xr.image, render(vol, np.eye(4), proj), rtol=1e-6)
    assert xr.image.max() > 1.0


def test_tracker_from_ct_moves_the_ct(ct_dir, tmp_path):
    t = from_euler("z", [0.3], [20.0, -10.0, 5.0])
    write_transform(tmp_path / "t.json", t, "ct", "tracker")
    res = _invoke(ct_dir / "ct.nii.gz", "--source-pose", POSE, "--sdd-mm", 800, "--size", "40x48", "--spacing-mm", 4,
                  "--tracker-from-ct", tmp_path / "t.json", "--out", tmp_path / "b.npy")
    assert res.exit_code == 0, res.output
    img = np.load(tmp_path / "b.npy")
    vol = load_volume(ct_dir / "ct.nii.gz")
    np.testing.assert_allclose(img, render(vol, t, _pose_projector()), rtol=1e-6)
    assert not np.allclose(img, render(vol, np.eye(4), _pose_projector()), rtol=0.05)


@pytest.mark.parametrize("suffix", [".png", ".tif", ".dcm"])
def test_other_formats(ct_dir, tmp_path, suffix):
    out = tmp_path / f"c{suffix}"
    res = _invoke(ct_dir / "ct.nii.gz", "--source-pose", POSE, "--sdd-mm", 800, "--size", 32, "--spacing-mm", 5,
                  "--out", out, "--label", "vertebrae_L2", "--label", "vertebrae_L3")
    assert res.exit_code == 0, res.output
    assert out.exists() and (tmp_path / "c.json").exists()
    vol = load_volume(ct_dir / "ct.nii.gz")
    ref = render(vol, np.eye(4), _pose_projector(size=(32, 32), spacing=5.0),
                 mask=load_labels(ct_dir / "labels.nii.gz"), labels=["vertebrae_L2", "vertebrae_L3"])
    if suffix == ".dcm":
        import pydicom

        ds = pydicom.dcmread(out)
        img = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
        np.testing.assert_allclose(img, ref, atol=2 * float(ds.RescaleSlope))
        assert [float(s) for s in ds.ImagerPixelSpacing] == [5.0, 5.0]
    else:
        xr = read_xray(tmp_path / "c.json")
        if suffix == ".png":
            lo, hi = __import__("json").loads((tmp_path / "c.json").read_text())["png_window"]
            # windowed on the body (the rays with a positive line integral): values outside saturate
            np.testing.assert_allclose([lo, hi], np.percentile(ref[ref > 0], [0.5, 99.5]), rtol=1e-4)
            # read_xray maps the levels back to values
            np.testing.assert_allclose(xr.image, np.clip(ref, lo, hi), atol=(hi - lo) / 255)
        else:
            np.testing.assert_allclose(xr.image, ref, rtol=1e-6)


def test_simulated_xray_output(ct_dir, tmp_path):
    res = _invoke(ct_dir / "ct.nii.gz", "--source-pose", POSE, "--sdd-mm", 800, "--size", 24, "--spacing-mm", 6,
                  "--xray", "--i0", 5000, "--seed", 3, "--out", tmp_path / "x.npy")
    assert res.exit_code == 0, res.output
    xr = read_xray(tmp_path / "x.json")
    assert xr.values == "intensity"
    assert np.all(xr.image == np.round(xr.image)) and xr.image.max() <= 5000 * 1.2


@pytest.mark.parametrize("args, message", [
    (["--source-pose", "nan,0,0,90,0,90"], "NaN"),
    (["--source-pose", "0,0,0,90,90,90"], "direction angles"),
    (["--source-pose", "1,2,3"], "6 comma-separated"),
    (["--size", "100000"], "limit"),
    (["--spacing-mm", "0"], "spacing"),
    (["--spacing-mm", "-1"], "spacing"),
    (["--sdd-mm", "-100"], "source-to-detector"),
    (["--out", "x.bmp"], "format"),
    (["--method", "best"], "method"),
])
def test_bad_input_exits_2_with_a_message(ct_dir, tmp_path, args, message):
    base = {"--source-pose": POSE, "--out": str(tmp_path / "e.npy"), "--size": "16"}
    for k, v in zip(args[::2], args[1::2], strict=True):
        base[k] = v
    argv = [sys.executable, "-m", "carmnav", "drr", str(ct_dir / "ct.nii.gz")]
    for k, v in base.items():
        argv += [k, v]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("carmnav: error:") and message in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


def test_jit_cache_is_reused_by_a_second_process():
    code = (
        "import numpy as np\n"
        "from carmnav.ct import Volume\n"
        "from carmnav.drr import render\n"
        "from carmnav.drr._kernels import cast_kernel\n"
        "from carmnav.geometry import Projector, make_transform\n"
        "v = Volume(np.zeros((4, 5, 6), np.float32), np.eye(4))\n"
        "p = Projector(100.0, (3, 3), (1.0, 1.0), tracker_from_source=make_transform(np.eye(3), [2, 2, -50]))\n"
        "render(v, np.eye(4), p)\n"
        "st = cast_kernel.stats\n"
        "print(sum(st.cache_hits.values()), sum(st.cache_misses.values()))\n"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300) for _ in (0, 1)]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr
    hits, misses = (int(x) for x in runs[1].stdout.split())
    assert hits >= 1 and misses == 0


def test_level_halves_the_image_and_the_sidecar_says_so(ct_dir, tmp_path):
    res = _invoke(ct_dir / "ct.nii.gz", "--source-pose", POSE, "--sdd-mm", 800, "--size", "40x48", "--spacing-mm", 4,
                  "--level", 1, "--out", tmp_path / "l.npy")
    assert res.exit_code == 0, res.output
    xr = read_xray(tmp_path / "l.json")
    assert xr.image.shape == (20, 24) and xr.projector.pixel_spacing_mm == (8.0, 8.0)
    vol = load_volume(ct_dir / "ct.nii.gz")
    np.testing.assert_allclose(xr.image, render(vol, np.eye(4), _pose_projector(), level=1), rtol=1e-6)
