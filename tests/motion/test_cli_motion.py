"""``carmnav check-path``: the JSON it prints agrees with the library; bad input is one line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("fcl")

from typer.testing import CliRunner  # noqa: E402

from carmnav.cli import app  # noqa: E402

runner = CliRunner()
START = "0,0,0,43.27,0,100,0,45.84"  # mm, deg: lift 43.27 mm, orbital 45.84 deg
GOAL = "0,0,0,196.32,0,100,0,-7.45"


def test_check_path_reports_the_sweep_and_exits_1(tmp_path):
    out = tmp_path / "check.json"
    res = runner.invoke(app, ["check-path", "--start", START, "--goal", GOAL, "--out", str(out)])
    assert res.exit_code == 1
    data = json.loads(out.read_text())
    assert data["version"] == 1 and data["clear"] is False
    c = data["collision"]
    assert c["joint"] == "orbital" and c["part"] == "tube" and c["obstacle"] == "table" and c["distance_mm"] < 20
    assert c["joints"]["lift_mm"] == pytest.approx(196.32)  # the lift moved first, then the orbital swung
    assert 45.84 > c["joints"]["orbital_deg"] > -7.45
    # the numbers docs/motion.md quotes for this command
    assert round(c["distance_mm"]) == 16 and round(100 * c["fraction"]) == 12


def test_find_order_gives_a_clear_base_first_order():
    res = runner.invoke(app, ["check-path", "--start", START, "--goal", GOAL, "--find-order"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["found"] and data["order"][:3] == ["base_x", "base_y", "base_yaw"]
    assert data["order"].index("orbital") < data["order"].index("lift") and data["check"]["clear"]
    assert data["check"]["guaranteed_mm"] == pytest.approx(data["check"]["min_distance_mm"] - 5.0)
    assert np.isfinite(data["check"]["min_distance_mm"])


@pytest.mark.parametrize("args", [["--start", "0,0,0", "--goal", GOAL],
                                  ["--start", START, "--goal", GOAL, "--order", "lift,nope"],
                                  ["--start", START, "--goal", GOAL, "--step-mm", "0"],
                                  ["--start", START, "--goal", "0,0,0,9999,0,100,0,0"]])
def test_bad_input_is_one_line_exit_2(args):
    res = subprocess.run([sys.executable, "-m", "carmnav", "check-path", *args], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("carmnav: error:") and len(res.stderr.strip().splitlines()) == 1


def test_an_empty_session_has_nothing_to_hit(tmp_path):
    """A session folder without a plan has no table, skin or hands: every move is clear, with no distance."""
    res = runner.invoke(app, ["check-path", "--start", START, "--goal", GOAL, "--session", str(tmp_path)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["clear"] and data["min_distance_mm"] is None and "no obstacles" in data["message"]


def test_out_never_overwrites_an_input(tmp_path):
    from carmnav.kinematics import joints_from_user, load_device, write_joints

    start = tmp_path / "start.json"
    write_joints(start, joints_from_user([float(v) for v in START.split(",")]), load_device("arcadis-varic").name)
    before = start.read_text()
    res = subprocess.run([sys.executable, "-m", "carmnav", "check-path", "--start", str(start), "--goal", GOAL,
                          "--out", str(start)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "overwrite an input" in res.stderr and start.read_text() == before
