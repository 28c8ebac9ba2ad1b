"""Settings 2 and 3 in the simulated room: an out-of-reach base is reported unreachable; a guided run's executed
path passes the independent swept check, and a deliberately colliding path is caught."""

import numpy as np
import pytest

from carmnav.sim import (
    check_executed_path,
    fixed_base_reachable,
    floating_image,
    guided_positioning,
    one_joint_moves,
)


def test_fixed_base_out_of_reach_is_unreachable(sim_setup):
    room, plan = sim_setup["room"], sim_setup["plan"]
    dev = room.device
    q0 = dev.home.copy()
    q0[:3] = [-900.0, 0.0, 0.0]  # the cart 900 mm further from the table than the plan's base
    # independent oracle: no arm configuration within the limits brings the focal spot near the planned one
    from carmnav.kinematics import random_configuration

    qs = random_configuration(dev, np.random.default_rng(0), 20000)
    qs[:, :3] = q0[:3]
    p = np.array([(room.tracker_from_base @ dev.fk(q))[:3, 3] for q in qs])
    assert np.min(np.linalg.norm(p - np.asarray(plan["tracker_from_source"])[:3, 3], axis=1)) > 100.0
    res = guided_positioning(room, plan, "fixed", q0, np.zeros((64, 64)), 0.5, seed=0)
    assert res["status"] == "unreachable" and res["exposures"] == 0 and res["cc"] is None
    assert not fixed_base_reachable(room, plan, q0)


@pytest.mark.parametrize("base", ["fixed", "mobile"])
def test_guided_run_reaches_and_its_path_is_clear(sim_setup, base):
    room, plan, truth = sim_setup["room"], sim_setup["plan"], sim_setup["truth"]
    q0 = room.device.home.copy()
    if base == "mobile":
        q0[:3] = [-400.0, 300.0, np.radians(8.0)]
    flo = floating_image(room, truth, plan["tracker_from_source"])
    res = guided_positioning(room, plan, base, q0, flo, 0.5, seed=2)
    assert res["status"] == "ok" and res["reached"] and res["exposures"] >= 1
    assert res["source_error_mm"] < 5.0 and res["beam_error_deg"] < 0.5  # the guidance tolerances, true pose
    assert res["path"]["collision_free"] and res["path"]["min_clearance_mm"] > 1.0
    # the path starts where the run started and ends where the X-ray was taken
    assert np.allclose(res["trajectory"]["q"][0], q0) and np.allclose(res["trajectory"]["q"][-1], res["q_final"])


def test_one_joint_moves_merge_and_split():
    a = np.zeros(8)
    path = [a, a + [0, 0, 0, 1, 0, 0, 0, 0], a + [0, 0, 0, 2, 0, 0, 0, 0], a + [0, 0, 0, 2, 0, 0, 0, 0.1],
            a + [0, 0, 0, 1, 0, 0, 0.2, 0.1]]
    m = one_joint_moves(path)
    assert [j for _, _, j in m] == [3, 7, 3, 6]
    assert np.allclose(m[0][1], path[2]) and np.allclose(m[-1][1], path[-1])


def test_colliding_path_is_caught(sim_setup):
    room = sim_setup["room"]
    dev = room.device
    q = dev.home.copy()
    q[3] = dev.lower[3]  # lift all the way down
    q_end = q.copy()
    q_end[6] = np.radians(90.0)  # lateral: the detector housing swings down at table height
    # independent oracle: the detector centre at the end lies inside the table box (or below its top, beside it)
    t = room.tracker_from_base @ dev.fk(q_end)
    det = t[:3, 3] + t[:3, 2] * dev.sdd_mm
    tab = room.table
    assert np.all(det[:2] > tab.min_mm[:2]) and np.all(det[:2] < tab.max_mm[:2]) and det[2] < tab.max_mm[2] + 150
    steps = np.linspace(q, q_end, 31)
    v = check_executed_path(room, steps)
    assert not v.collision_free and v.first_hit is not None and v.min_clearance_mm < 1.0
    # the same start, moved the other way round (orbital a little), is clear
    q_ok = q.copy()
    q_ok[7] += np.radians(5.0)
    assert check_executed_path(room, np.linspace(q, q_ok, 5)).collision_free
