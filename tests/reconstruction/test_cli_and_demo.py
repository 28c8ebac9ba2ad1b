"""`carmnav capture-sim` and `carmnav reconstruct` end to end on a tiny sweep, their bad-input exits, and the
demo stage."""

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app

pytest.importorskip("open3d")
pytest.importorskip("pycolmap")
pytest.importorskip("cv2")

runner = CliRunner()


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "capture"
    res = runner.invoke(app, ["capture-sim", str(out), "--images", "6", "--width", "400", "--height", "300"])
    assert res.exit_code == 0, res.output
    return out


def test_capture_files(capture_dir):
    poses = json.loads((capture_dir / "poses.json").read_text())
    assert poses["frame"] == "tracker" and len(poses["images"]) == 6
    assert all((capture_dir / "images" / e["file"]).is_file() for e in poses["images"])
    k = json.loads((capture_dir / "intrinsics.json").read_text())
    assert (k["width"], k["height"], k["model"]) == (400, 300, "OPENCV")


def test_reconstruct_cli_writes_a_model_whose_markers_are_named(capture_dir, tmp_path):
    out = tmp_path / "model"
    res = runner.invoke(app, ["reconstruct", str(capture_dir / "images"), "--poses", str(capture_dir / "poses.json"),
                              "--intrinsics", str(capture_dir / "intrinsics.json"), "--markers",
                              str(capture_dir / "tracker_markers.json"), "--no-dense", "--out", str(out)])
    assert res.exit_code == 0, res.output
    markers = json.loads((out / "markers.json").read_text())
    truth = {m["id"]: np.array(m["position_mm"]) for m in
             json.loads((capture_dir / "tracker_markers.json").read_text())["markers"]}
    named = [m for m in markers["markers"] if m["id"] in truth]
    assert len(named) >= 4
    assert max(np.linalg.norm(np.array(m["position_mm"]) - truth[m["id"]]) for m in named) < 3.0


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "carmnav", *args], capture_output=True, text=True, timeout=120)


def test_too_few_images_is_one_line_exit_2_and_no_folder(capture_dir, tmp_path):
    poses = json.loads((capture_dir / "poses.json").read_text())
    poses["images"] = poses["images"][:4]
    bad = tmp_path / "poses4.json"
    bad.write_text(json.dumps(poses))
    res = _cli("reconstruct", str(capture_dir / "images"), "--poses", str(bad), "--intrinsics",
               str(capture_dir / "intrinsics.json"), "--out", str(tmp_path / "m"))
    assert res.returncode == 2 and res.stderr.startswith("carmnav: error:") and "at least 5" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists()


def test_missing_image_is_exit_2(capture_dir, tmp_path):
    poses = json.loads((capture_dir / "poses.json").read_text())
    poses["images"][0]["file"] = "nope.png"
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps(poses))
    res = _cli("reconstruct", str(capture_dir / "images"), "--poses", str(bad), "--intrinsics",
               str(capture_dir / "intrinsics.json"), "--out", str(tmp_path / "m"))
    assert res.returncode == 2 and "nope.png" in res.stderr and not (tmp_path / "m").exists()


def test_demo_stage_quick(tmp_path):
    from carmnav.demo import _stage_appearance as stage
    from carmnav.demo._context import DemoContext

    ctx = DemoContext(tmp_path, quick=True)
    res = stage.run(ctx)
    s = res.results["scores"]
    assert s["markers"]["distance_error_mm_mean"] < 0.8
    assert s["surface_to_ct"]["translation_error_mm"] < 5 and s["surface_to_ct"]["rotation_error_deg"] < 3
    assert ctx.state["tracker_from_ct_surface"].shape == (4, 4)
    assert res.section.figures and json.dumps(res.results)  # JSON-serialisable
