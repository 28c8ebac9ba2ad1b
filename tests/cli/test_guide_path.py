"""`carmnav guide` moves the joints in a collision-free order (carmnav.motion.plan_order) and refuses, before
anything moves, a plan no clear path reaches."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("fcl")

from carmnav.cli import app  # noqa: E402
from carmnav.demo._room import demo_base_pose  # noqa: E402
from carmnav.io import write_json  # noqa: E402
from carmnav.kinematics import JOINT_KEYS, JOINT_NAMES, joints_to_dict, load_device  # noqa: E402
from carmnav.motion import Environment, plan_order, table_obstacle  # noqa: E402
from carmnav.planning import Table  # noqa: E402

DEVICE = load_device("arcadis-varic")
T_BASE = demo_base_pose()
TABLE = {"min_mm": [-1000.0, -250.0, 870.0], "max_mm": [1000.0, 250.0, 900.0]}
# docs/motion.md's example: lift first then the orbital swing sweeps the tube under the table; orbital first is clear
START = np.radians([0, 0, 0, 0, 0, 0, 0, 45.84]) + np.array([0, 0, 0, 43.27, 0, 100.0, 0, 0])
GOAL = np.radians([0, 0, 0, 0, 0, 0, 0, -7.45]) + np.array([0, 0, 0, 196.32, 0, 100.0, 0, 0])


def _plan_file(tmp_path, table=TABLE):
    plan = {"version": 1, "source_pose": {}, "mode": "translation", "tracker_from_base": T_BASE,
            "tracker_from_source": T_BASE @ DEVICE.fk(GOAL),
            "joints_fixed_base": {"device": DEVICE.name, "joints": joints_to_dict(GOAL), "reachable": True},
            "joints_mobile_base": None, "inputs": {"table": table, "hands": []}}
    write_json(tmp_path / "plan.json", plan)
    write_json(tmp_path / "start.json", {"version": 1, "device": DEVICE.name, "joints": joints_to_dict(START)})
    return tmp_path / "plan.json", tmp_path / "start.json"


def _run(tmp_path, *extra, table=TABLE):
    plan, start = _plan_file(tmp_path, table)
    log = tmp_path / "log.json"
    res = CliRunner().invoke(app, ["guide", "--plan", str(plan), "--base", "fixed", "--start", str(start),
                                   "--steps", "1", "--log", str(log), *extra])
    return res, log


def test_the_shown_order_is_plan_orders_clear_one(tmp_path):
    found = plan_order(DEVICE, START, GOAL, Environment(T_BASE, [table_obstacle(Table(**TABLE))]))
    assert found.order is not None and found.order != tuple(range(8))  # the chain order collides here
    res, log = _run(tmp_path)
    assert res.exit_code == 1, res.output  # one frame: not done yet
    moves = json.loads(log.read_text())["states"][0]["moves"]
    shown = [JOINT_KEYS.index(m["joint"]) for m in moves]
    assert shown == [j for j in found.order if j in shown]
    assert shown.index(JOINT_NAMES.index("orbital")) < shown.index(JOINT_NAMES.index("lift"))


def test_without_the_path_check_the_order_is_base_first_chain_order(tmp_path):
    res, log = _run(tmp_path, "--no-path-check")
    shown = [JOINT_KEYS.index(m["joint"]) for m in json.loads(log.read_text())["states"][0]["moves"]]
    assert shown == sorted(shown)


def test_a_goal_no_clear_path_reaches_stops_before_anything_moves(tmp_path):
    # a table 200 mm thicker: the goal's tube housing is inside it
    res, log = _run(tmp_path, table={"min_mm": [-1000.0, -250.0, 670.0], "max_mm": [1000.0, 250.0, 900.0]})
    assert res.exit_code == 1
    assert "no collision-free path" in res.output and "nothing was moved" in res.output
    assert not log.exists()
