"""Planning with a motion environment: a pose counts only when a base-first path reaches it clear (issue 12)."""

import numpy as np
import pytest

pytest.importorskip("fcl")

from carmnav.demo._room import demo_base_pose  # noqa: E402
from carmnav.kinematics import JOINT_NAMES, load_device  # noqa: E402
from carmnav.motion import Environment, box_obstacle, check_path, table_obstacle  # noqa: E402
from carmnav.planning import PlanningError, PlanRequest, Table, plan_view, read_plan, write_plan  # noqa: E402

# The demo room's table (tracker frame, mm) and a point under its centre the beam goes up through.
TABLE = Table([-1000.0, -250.0, 870.0], [1000.0, 250.0, 900.0])
ROI = np.array([0.0, 0.0, 1000.0])
MARGIN_MM = 20.0
START_BASE_Y_MM = 2500.0  # the demo base is turned +90 deg: this stands the cart 2500 mm down the table (-x)


@pytest.fixture(scope="module")
def device():
    return load_device("arcadis-varic")


def _start(device, reach="mobile"):
    q = device.home.copy()
    if reach == "mobile":
        q[1] = START_BASE_Y_MM
    return q


def _extent_x(device, q):
    """(min, max) tracker x (mm) of the posed C-arm's solids."""
    from carmnav.geometry import apply
    from carmnav.scene import carm_parts

    frames = device.frames(q)
    xs = np.concatenate([apply(demo_base_pose() @ frames[f], np.asarray(v))[:, 0]
                         for _, f, v, _ in carm_parts(device, device.projector(np.eye(4)), 120.0, 100.0)])
    return xs.min(), xs.max()


@pytest.fixture(scope="module")
def wall(device):
    """A wall across the floor between where the C-arm starts (down the table) and where the mobile plan puts it,
    clear of both by more than the margin."""
    q_goal = plan_view(_request(device, None)).joints_mobile_base["q"]
    start_max, goal_min = _extent_x(device, _start(device))[1], _extent_x(device, q_goal)[0]
    assert goal_min - start_max > 2 * MARGIN_MM + 50.0, "the scene leaves no room for the wall"
    mid = 0.5 * (start_max + goal_min)
    return box_obstacle("wall", [mid - 25.0, -3000.0, 0.0], [mid + 25.0, 3000.0, 2500.0])


def _request(device, obstacles, reach="mobile", margin=MARGIN_MM):
    t_base = demo_base_pose()
    env = None if obstacles is None else Environment(t_base, obstacles)
    return PlanRequest(ROI, [0.0, 0.0, 1.0], device.projector(np.eye(4)), near_mm=250.0, far_mm=450.0, table=TABLE,
                       device=device, tracker_from_base=t_base, current_q=_start(device, reach), reach=reach,
                       environment=env, path_margin_mm=margin)


def test_the_start_and_goal_are_clear_of_the_wall_but_the_path_is_not(device, wall):
    plan = plan_view(_request(device, None))
    q_goal = plan.joints_mobile_base["q"]
    env = Environment(demo_base_pose(), [wall])
    check = check_path(device, _start(device), q_goal, tuple(range(8)), env, margin_mm=MARGIN_MM)
    assert not check.clear and check.contact.obstacle == "wall" and check.joint in (0, 1, 2)
    from carmnav.motion import pose_clearance
    assert pose_clearance(device, _start(device), env).distance_mm > MARGIN_MM
    assert pose_clearance(device, q_goal, env).distance_mm > MARGIN_MM


def test_a_goal_no_clear_path_reaches_is_rejected_with_the_blocking_body(device, wall):
    with pytest.raises(PlanningError, match="no collision-free path") as err:
        plan_view(_request(device, [wall]))
    assert "wall" in str(err.value)


def test_the_recorded_order_is_clear_at_finer_steps_within_the_stated_bound(device, tmp_path):
    req = _request(device, [table_obstacle(TABLE)], reach="fixed")
    plan = plan_view(req)
    m = plan.motion
    assert m["clear"] and m["base"] == "fixed" and m["order"][:3] == ["base_x", "base_y", "base_yaw"]
    assert m["closest"] in ("tube to table", "c to table", "detector to table")
    order = tuple(JOINT_NAMES.index(n) for n in m["order"])
    # an independent, 10x finer sampling of the same path: no sample below the lower bound the plan states
    fine = check_path(device, _start(device, "fixed"), plan.joints_fixed_base["q"], order, req.environment,
                      margin_mm=0.0, step=1.0)
    assert fine.clear
    assert fine.min_distance_mm >= m["guaranteed_mm"] - 1e-6
    assert fine.min_distance_mm <= m["min_distance_mm"] + 1e-6  # finer samples can only find closer poses
    write_plan(tmp_path / "plan.json", plan)
    assert read_plan(tmp_path / "plan.json")["motion"]["order"] == m["order"]


def test_an_environment_needs_the_same_base_pose(device):
    t_base = demo_base_pose()
    moved = t_base.copy()
    moved[0, 3] += 100.0
    with pytest.raises(PlanningError, match="base elsewhere"):
        PlanRequest(ROI, [0.0, 0.0, 1.0], device.projector(np.eye(4)), device=device, tracker_from_base=t_base,
                    environment=Environment(moved, [table_obstacle(TABLE)]))
    with pytest.raises(PlanningError, match="without a device"):
        PlanRequest(ROI, [0.0, 0.0, 1.0], device.projector(np.eye(4)),
                    environment=Environment(t_base, [table_obstacle(TABLE)]))
