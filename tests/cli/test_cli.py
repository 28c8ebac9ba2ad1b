import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.ct import load_volume

runner = CliRunner()


def test_help_lists_subcommands():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    for cmd in ("demo", "phantom", "info"):
        assert cmd in res.output


def test_phantom_and_info(tmp_path):
    res = runner.invoke(app, ["phantom", str(tmp_path / "ph"), "--seed", "2", "--spacing-mm", "3"])
    assert res.exit_code == 0, res.output
    for f in ("ct.nii.gz", "labels.nii.gz", "labels.csv", "markers.json", "skin.ply"):
        assert (tmp_path / "ph" / f).exists()
    vol = load_volume(tmp_path / "ph" / "ct.nii.gz")
    assert np.allclose(vol.spacing, 3.0)
    res = runner.invoke(app, ["info", str(tmp_path / "ph" / "ct.nii.gz")])
    assert res.exit_code == 0, res.output
    assert "RAS" in res.output and "vertebrae_L3" in res.output and "3 x 3 x 3" in res.output


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "carmnav", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("content", [None, b"not a nifti at all", b"\x1f\x8b\x08\x00truncated"])
def test_bad_ct_file_is_one_line_exit_2(tmp_path, content):
    path = tmp_path / "ct.nii.gz"
    if content is not None:
        path.write_bytes(content)
    res = _run_cli("info", str(path))
    assert res.returncode == 2
    assert res.stderr.startswith("carmnav: error:") and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_demo_quick(tmp_path):
    res = runner.invoke(app, ["demo", "--out", str(tmp_path / "d"), "--quick"])
    assert res.exit_code == 0, res.output
    html = (tmp_path / "d" / "report.html").read_text()
    assert "<img" in html and "data:image/png;base64," in html
    results = json.loads((tmp_path / "d" / "results.json").read_text())
    assert results["version"] == 1
    assert results["stages"]["phantom"]["n_markers"] == 11
    drr = results["stages"]["drr"]
    # fast and exact are the same exact path up to float rounding
    assert all(drr[v]["fast_vs_exact_max_abs_diff_rel"] < 1e-3 for v in ("ap", "lateral"))
    # a lateral ray crosses more tissue than an AP one (the block is wider than deep)
    assert drr["lateral"]["max_line_integral"] > drr["ap"]["max_line_integral"]
    kin = results["stages"]["kinematics"]
    assert kin["workspace"]["mobile_base"] >= kin["workspace"]["fixed_base"]
    assert all(640 < a < 670 for a in kin["orbital_fit"]["semi_axes_mm"])
    plans = results["stages"]["planning"]
    assert plans["optimal"]["cost"] <= plans["paper"]["cost"] + 1e-9
    assert min(plans[m]["hand_clearance_mm"] for m in ("paper", "optimal")) >= 20 - 1e-6
    assert (tmp_path / "d" / "planning" / "plan.json").exists()


def test_plan_cli_end_to_end(tmp_path):
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.io import read_json, read_transform, write_transform
    from carmnav.phantom import PhantomConfig, make_phantom

    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    ph.save(tmp_path / "ph")
    room = default_room(ph)
    write_transform(tmp_path / "tct.json", room.tracker_from_ct, "ct", "tracker")
    write_transform(tmp_path / "tbase.json", demo_base_pose(), "base", "tracker")
    args = ["plan", str(tmp_path / "ph" / "ct.nii.gz"), "--roi", "vertebrae_L3", "--tracker-from-ct",
            str(tmp_path / "tct.json"), "--hand", "60,90,1100,30", "--device", "arcadis-varic",
            "--tracker-from-base", str(tmp_path / "tbase.json"), "--out", str(tmp_path / "plan.json"),
            "--figure", str(tmp_path / "plan.png"), "--preview", str(tmp_path / "drr.png"),
            "--surface", str(tmp_path / "ph" / "skin.ply"), "--surface-frame", "ct",
            "--table=-1000,-250,870,1000,250,900"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    plan = read_json(tmp_path / "plan.json")
    assert set(plan["source_pose"]) == {"x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg", "roll_deg"}
    d = np.cos(np.radians([plan["source_pose"][k] for k in ("alpha_deg", "beta_deg", "gamma_deg")]))
    assert np.allclose(d, np.array(plan["tracker_from_source"])[:3, 2], atol=1e-9)
    assert plan["joints_fixed_base"]["reachable"] and plan["joints_mobile_base"]["reachable"]
    assert plan["clearances_mm"]["hand_0"] >= 20 - 1e-6
    assert set(plan["clearances_mm"]) >= {"source_to_surface", "detector_to_surface", "source_to_table"}
    assert np.allclose(read_transform(tmp_path / "tct.json"), room.tracker_from_ct)
    for f in ("plan.png", "drr.png"):
        assert (tmp_path / f).stat().st_size > 1000
    # --current takes a joint file or 8 numbers (mm, deg), as ik --current does; both give the same plan
    from carmnav.kinematics import JOINT_KEYS, joints_to_user, load_device, write_joints

    dev = load_device("arcadis-varic")
    q_now = dev.home.copy()
    q_now[3] += 20.0  # lift, mm
    q_now[7] += np.radians(5.0)  # orbital
    write_joints(tmp_path / "now.json", q_now, dev.name)
    numbers = ",".join(repr(v) for v in joints_to_user(q_now).tolist())
    by_file = args + ["--current", str(tmp_path / "now.json")]
    by_numbers = args + ["--current", numbers]
    by_file[by_file.index("--out") + 1] = str(tmp_path / "p_file.json")
    by_numbers[by_numbers.index("--out") + 1] = str(tmp_path / "p_num.json")
    for a in (by_file, by_numbers):
        r = runner.invoke(app, a)
        assert r.exit_code == 0, r.output
    pf, pn = read_json(tmp_path / "p_file.json"), read_json(tmp_path / "p_num.json")
    assert pf["joints_mobile_base"] == pn["joints_mobile_base"]
    moves = pf["joints_mobile_base"]["moves"]
    assert "lift_mm" in {m["joint"] for m in moves}  # the planned pose needs another lift than the current one
    for m in moves:  # every move starts from the given configuration
        assert np.isclose(m["from"], joints_to_user(q_now)[JOINT_KEYS.index(m["joint"])])
    bad = runner.invoke(app, args[:3] + ["--roi", "vertebrae_L9", "--out", str(tmp_path / "p2.json")])
    assert bad.exit_code != 0 and not (tmp_path / "p2.json").exists()
