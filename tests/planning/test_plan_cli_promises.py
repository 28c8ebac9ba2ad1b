"""``carmnav plan`` keeps its promises: the README's example runs, bad choices are refused in one line with exit
code 2, ``--figure`` writes the format its suffix names, and plan.json records what was asked."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def phantom_dir(tmp_path_factory):
    """The README's phantom (``carmnav phantom phantom/ --seed 0``)."""
    folder = tmp_path_factory.mktemp("plan_cli")
    res = _cli(folder, "phantom", "phantom/", "--seed", "0")
    assert res.returncode == 0, res.stderr
    return folder


def _cli(cwd, *args):
    return subprocess.run([sys.executable, "-m", "carmnav", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def _plan(cwd, *extra):
    return _cli(cwd, "plan", "phantom/ct.nii.gz", "--roi", "vertebrae_L3", "--out", "plan.json", *extra)


def _one_line_error(res) -> str:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error: "), res.stderr
    return lines[0]


def test_the_readme_plan_example_runs(phantom_dir):
    lines = [ln for ln in (ROOT / "README.md").read_text().splitlines() if ln.startswith("carmnav plan ")]
    assert len(lines) == 1
    args = shlex.split(lines[0].split("#")[0])[1:]
    res = _cli(phantom_dir, *args)
    assert res.returncode == 0, res.stderr
    assert (phantom_dir / "plan.json").exists() and (phantom_dir / "plan.png").read_bytes()[:4] == b"\x89PNG"


def test_the_old_readme_hand_really_cannot_be_cleared(phantom_dir):
    """The hand the README used to show (90,-120,0, r 30) sits too close to the beam for every pose allowed:
    brute force over distance, tilt, azimuth and roll with the independent scalar cone never clears it by the 20
    mm margin, so the planner's refusal is right and the example had to change."""
    from carmnav.ct import load_labels
    from carmnav.geometry import Projector, XRayCone, beam_frame, make_transform
    from carmnav.planning import Hand, request_for_roi
    from carmnav.planning._candidates import _perp_basis

    labels = load_labels(phantom_dir / "phantom" / "labels.nii.gz")
    proj = Projector(1000.0, (256, 256), (1.0, 1.0))
    req = request_for_roi(labels, "vertebrae_L3", np.eye(4), proj, view="ap", near_mm=300, far_mm=450,
                          hands=[Hand([90, -120, 0], radius_mm=30)])
    b0, c = req.beam_direction, req.roi_centre_mm
    e1, e2 = _perp_basis(b0)
    best = -np.inf
    for s in np.linspace(300, 450, 7):
        for t in np.linspace(0, np.deg2rad(10), 11):
            for a in np.linspace(0, 2 * np.pi, 36, endpoint=False):
                b = np.cos(t) * b0 + np.sin(t) * (np.cos(a) * e1 + np.sin(a) * e2)
                for roll in np.linspace(0, np.pi / 2, 4, endpoint=False):
                    cone = XRayCone.from_projector(proj.with_pose(make_transform(beam_frame(b, roll), c - s * b)))
                    best = max(best, cone.signed_distance([[90, -120, 0]])[0] - 30)
    assert best < 20 - 1.0
    res = _plan(phantom_dir, "--hand", "90,-120,0,30")
    assert "hand_0 (short by" in _one_line_error(res)


@pytest.mark.parametrize("args, message", [
    (["--cone", "triangle"], "--cone must be one of rectangular, circular, got 'triangle'"),
    (["--reach", "foo"], "--reach must be one of mobile, fixed, none, got 'foo'"),
    (["--method", "magic"], "--method must be one of optimal, paper, got 'magic'"),
    (["--figure", "plan.gif"], "--figure must end in one of .png, .jpg, .jpeg, .pdf, .svg"),
    (["--size", "12x"], "--size must be N or ROWSxCOLS"),
])
def test_bad_choices_are_refused_before_planning(phantom_dir, args, message):
    (phantom_dir / "plan.json").unlink(missing_ok=True)
    assert message in _one_line_error(_plan(phantom_dir, *args))
    assert not (phantom_dir / "plan.json").exists()


@pytest.mark.parametrize("suffix, magic", [(".jpg", b"\xff\xd8\xff"), (".jpeg", b"\xff\xd8\xff"),
                                           (".png", b"\x89PNG"), (".pdf", b"%PDF"), (".svg", b"<?xml")])
def test_figure_is_written_in_the_format_its_suffix_names(phantom_dir, suffix, magic):
    res = _plan(phantom_dir, "--hand", "120,-120,0,30", "--figure", f"fig{suffix}")
    assert res.returncode == 0, res.stderr
    assert (phantom_dir / f"fig{suffix}").read_bytes().startswith(magic)


def test_an_unnamed_hand_is_named_once(phantom_dir):
    msg = _one_line_error(_plan(phantom_dir, "--hand", "1,3,0"))
    assert "hand 0 is" in msg and "(hand 0)" not in msg


def test_plan_json_records_its_inputs_and_reads_back(phantom_dir):
    from carmnav.planning import read_plan

    res = _plan(phantom_dir, "--hand", "120,-120,0,30", "--hand", "-220,-150,20,-220,-150,150,15", "--cone",
                "circular", "--margin-mm", "15", "--method", "paper", "--near-mm", "280", "--far-mm", "440",
                "--view", "oblique", "--angle-deg", "5", "--image-up", "superior", "--size", "200x240")
    assert res.returncode == 0, res.stderr
    plan = read_plan(phantom_dir / "plan.json")
    inp = plan["inputs"]
    assert plan["cone"] == inp["cone"] == "circular"
    assert (inp["method"], inp["margin_mm"], inp["near_mm"], inp["far_mm"]) == ("paper", 15.0, 280.0, 440.0)
    assert (inp["roi"], inp["view"], inp["angle_deg"], inp["image_up"]) == ("vertebrae_L3", "oblique", 5.0, "superior")
    assert [h["radius_mm"] for h in inp["hands"]] == [30.0, 15.0]
    np.testing.assert_allclose(inp["hands"][0]["p0_mm"], [120, -120, 0])
    np.testing.assert_allclose(inp["hands"][1]["p1_mm"], [-220, -150, 150])
    assert inp["reach"] == "none" and inp["device"] is None
    assert plan["detector"]["size_px"] == [200, 240]
    assert plan["tracker_from_source"].shape == (4, 4)
    assert plan["clearances_mm"]["hand_0"] >= 15 - 1e-6 and plan["clearances_mm"]["hand_1"] >= 15 - 1e-6


def test_read_plan_reads_a_file_without_inputs(tmp_path):
    """Plan files written before plans recorded their inputs still read (no inputs; the rectangular cone)."""
    from carmnav.errors import FormatError
    from carmnav.io import write_json
    from carmnav.planning import read_plan

    write_json(tmp_path / "old.json", {
        "source_pose": {"x_mm": 0.0, "y_mm": 0.0, "z_mm": -400.0, "alpha_deg": 90.0, "beta_deg": 90.0,
                        "gamma_deg": 0.0, "roll_deg": 0.0},
        "tracker_from_source": np.eye(4), "tracker_from_base": None, "mode": "translation", "method": "optimal"})
    plan = read_plan(tmp_path / "old.json")
    assert plan["inputs"] == {} and plan["cone"] == "rectangular"
    write_json(tmp_path / "bad.json", {"mode": "translation"})
    with pytest.raises(FormatError, match="not a plan file"):
        read_plan(tmp_path / "bad.json")


def test_plan_options_are_spelled_as_drr_spells_them():
    """Options the plan and drr commands share have one spelling (--sdd-mm, --size, --spacing-mm, --image-up,
    --tracker-from-ct, --labels)."""
    from typer.testing import CliRunner

    from carmnav.cli import app

    def options(cmd):
        out = CliRunner().invoke(app, [cmd, "--help"], env={"COLUMNS": "200", "TERM": "dumb"}).output
        return set(re.findall(r"(--[a-z][a-z0-9-]+)", out))

    plan, drr = options("plan"), options("drr")
    for opt in ("--sdd-mm", "--size", "--spacing-mm", "--image-up", "--tracker-from-ct", "--labels"):
        assert opt in plan and opt in drr, opt
