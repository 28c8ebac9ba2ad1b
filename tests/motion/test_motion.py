"""Collision bodies, distances and joint-order paths against independent expectations: analytic box and capsule
distances, the scene's own clearance model (an analytic sphere and a sampled box, no fcl), and a fine uniform
sweep that shares nothing with the checker's adaptive sampling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("fcl")

from carmnav.demo._room import demo_base_pose  # noqa: E402
from carmnav.errors import InputError  # noqa: E402
from carmnav.kinematics import load_device  # noqa: E402
from carmnav.motion import (  # noqa: E402
    BASE_FIRST_ORDER,
    Environment,
    box_obstacle,
    capsule_obstacle,
    check_path,
    environment_from_scene,
    mesh_obstacle,
    obstacle_distance,
    plan_order,
    pose_clearance,
    table_obstacle,
)
from carmnav.planning import Hand, Table  # noqa: E402
from carmnav.scene import SceneModel  # noqa: E402
from carmnav.scene import _shapes as S  # noqa: E402

TABLE = Table([-1000.0, -250.0, 870.0], [1000.0, 250.0, 900.0])  # the demo room's table (carmnav.demo._room)


@pytest.fixture(scope="module")
def device():
    return load_device("arcadis-varic")


@pytest.fixture(scope="module")
def env():
    return Environment(demo_base_pose(), [table_obstacle(TABLE)])


def _q(device, **joints):
    from carmnav.kinematics import JOINT_NAMES

    q = device.home.copy()
    for k, v in joints.items():
        q[JOINT_NAMES.index(k)] = v
    return q


def _scene_clearance(device, q):
    """The scene's independent clearance model (analytic sphere for the tube, sampled box for the detector)."""
    return SceneModel(device, demo_base_pose(), q, table=TABLE).collision_clearances_mm()


# --- distances ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("offset", [(300.0, 0.0, 0.0), (0.0, -250.0, 0.0), (240.0, 130.0, -170.0)])
def test_two_boxes_at_a_known_distance(offset):
    """A 100 x 80 x 60 mm mesh box and a solid box moved by ``offset``: the gap is the norm of the per-axis gaps."""
    size = np.array([100.0, 80.0, 60.0])
    a = mesh_obstacle("a", *S.box([0, 0, 0], size))
    lo = np.asarray(offset)
    b = box_obstacle("b", lo, lo + size)
    gaps = np.maximum(np.abs(lo) - size, 0.0)
    assert obstacle_distance(a, b) == pytest.approx(float(np.linalg.norm(gaps)), abs=1e-6)


def test_overlap_and_containment_are_zero():
    big = mesh_obstacle("big", *S.box([0, 0, 0], [500, 500, 500]))
    assert obstacle_distance(big, box_obstacle("cross", [400, 400, 400], [600, 600, 600])) == 0.0
    # wholly inside the closed mesh: no surface contact, yet colliding
    inner = mesh_obstacle("inner", *S.box([200, 200, 200], [260, 260, 260]), closed=False)
    assert obstacle_distance(big, inner) == 0.0
    # the same small box outside is at its analytic distance
    outer = box_obstacle("outer", [200, 200, 560], [260, 260, 620])
    assert obstacle_distance(big, outer) == pytest.approx(60.0, abs=1e-6)


def test_capsule_to_box_is_analytic():
    """A hand capsule above the table: distance = gap of its lowest axis point minus the radius."""
    cap = capsule_obstacle("hand", [0.0, 0.0, 1000.0], [100.0, 50.0, 960.0], 25.0)
    assert obstacle_distance(cap, table_obstacle(TABLE)) == pytest.approx(960.0 - 900.0 - 25.0, abs=1e-6)


# --- poses -------------------------------------------------------------------------------------------------------
def test_detector_into_the_table_vs_well_clear(device, env):
    """Lateral (angular 90 deg) with the lift low puts the detector housing into the table; at the home pose the
    detector is far above it. The scene's sampled-box model agrees on both."""
    into = _q(device, angular=np.pi / 2, lift=0.0)
    c = pose_clearance(device, into, env, all_pairs=True)
    assert c.pairs[("detector", "table")] == 0.0
    assert _scene_clearance(device, into)["detector_to_table"] == 0.0  # a detector sample lies inside the table
    # the drawn housing is 20 mm wider than the scene's clearance box: just above, fcl sees the rim, the scene not
    q40 = _q(device, angular=np.pi / 2, lift=40.0)
    rim = pose_clearance(device, q40, env, all_pairs=True).pairs[("detector", "table")]
    assert rim == pytest.approx(_scene_clearance(device, q40)["detector_to_table"] - 20.0, abs=0.5)
    home = pose_clearance(device, device.home, env, all_pairs=True)
    scene = _scene_clearance(device, device.home)
    assert home.pairs[("detector", "table")] > 500.0
    assert home.pairs[("detector", "table")] == pytest.approx(scene["detector_to_table"], abs=2.0)
    # the tube mesh lies inside the scene's analytic sphere: fcl's distance is the sphere's plus a small sag
    tube = home.pairs[("tube", "table")]
    assert scene["tube_to_table"] <= tube <= scene["tube_to_table"] + 120.0 * (1 - np.cos(np.pi / 8)) + 1e-6


def test_lift_moves_the_tube_by_the_lift(device, env):
    """Below the table the tube's clearance falls one-for-one with the lift (a vertical prismatic joint)."""
    d = [pose_clearance(device, _q(device, lift=lift), env, all_pairs=True).pairs[("tube", "table")]
         for lift in (150.0, 200.0)]
    assert d[0] - d[1] == pytest.approx(50.0, abs=1e-6)


# --- paths ---------------------------------------------------------------------------------------------------------
START = dict(lift=43.27, orbital=0.8)
GOAL = dict(lift=196.32, orbital=-0.13)


def _corners(start, goal, order):
    q, out = start.copy(), [start.copy()]
    for j in order:
        q = q.copy()
        q[j] = goal[j]
        out.append(q)
    return out


def test_sweep_through_the_table_is_found_only_by_sampling(device, env):
    """Lift first, then orbital: start, goal and the corner between are clear, but the orbital swing passes the
    tube within the margin of the table. The scene's analytic sphere confirms the reported pose."""
    s, g = _q(device, **START), _q(device, **GOAL)
    for q in _corners(s, g, BASE_FIRST_ORDER):
        assert pose_clearance(device, q, env).distance_mm > 40.0
    r = check_path(device, s, g, BASE_FIRST_ORDER, env, margin_mm=20.0, step=10.0)
    assert not r.clear and r.joint == 7 and 0.0 < r.fraction < 1.0
    assert (r.contact.part, r.contact.obstacle) == ("tube", "table") and r.contact.distance_mm < 20.0
    assert r.q[3] == pytest.approx(g[3]) and r.q[7] == pytest.approx(s[7] + r.fraction * (g[7] - s[7]))
    assert _scene_clearance(device, r.q)["tube_to_table"] < 20.0
    assert "orbital" in r.message() and "tube to table" in r.message()


SAG_MM = 120.0 * (1 - np.cos(np.pi / 8))  # the faceted tube mesh lies inside its 120 mm sphere by at most this


def _tube_to_table(device, q):
    """The scene's tube model, analytic: the focal spot's distance to the table box minus the 120 mm radius."""
    return float(TABLE.distance((demo_base_pose() @ device.fk(q))[:3, 3])[0]) - 120.0


def _fine_first_hit(device, start, goal, order, margin, n=2000):
    """An independent sweep: n uniform samples per joint move, the analytic tube sphere; (joint, fraction)."""
    q = start.copy()
    for j in order:
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            qk = q.copy()
            qk[j] = q[j] + t * (goal[j] - q[j])
            if _tube_to_table(device, qk) < margin:
                return j, t
        q = q.copy()
        q[j] = goal[j]
    return None, None


def test_coarse_check_agrees_with_a_fine_independent_sweep(device, env):
    """The fcl distance of the tube mesh lies between the sphere's and the sphere's + SAG_MM, so the coarse first
    hit (fcl < 20 mm) lies after the sphere's first dip under 20 mm and at most one coarse step (10 mm of tube
    motion) after its first dip under 20 - SAG_MM."""
    s, g = _q(device, **START), _q(device, **GOAL)
    r = check_path(device, s, g, BASE_FIRST_ORDER, env, margin_mm=20.0, step=10.0)
    j_lo, t_lo = _fine_first_hit(device, s, g, BASE_FIRST_ORDER, 20.0)
    j_hi, t_hi = _fine_first_hit(device, s, g, BASE_FIRST_ORDER, 20.0 - SAG_MM)
    assert j_lo == j_hi == r.joint == 7
    q = s.copy()
    q[3] = g[3]
    eps = 1e-6
    q2 = q.copy()
    q2[7] += eps
    tube_mm_per_rad = np.linalg.norm(device.fk(q2)[:3, 3] - device.fk(q)[:3, 3]) / eps
    step_frac = 10.0 / (tube_mm_per_rad * abs(g[7] - s[7]))
    assert t_lo - 1e-3 <= r.fraction <= t_hi + step_frac + 1e-3
    assert _tube_to_table(device, r.q) < 20.0


def test_fine_fcl_sweep_respects_the_coarse_guarantee(device, env):
    """On a clear path the clearance between the coarse samples is never below min - step / 2 (a 1 mm sweep)."""
    s, g = _q(device, **START), _q(device, **GOAL)
    order = (0, 1, 2, 4, 5, 6, 7, 3)
    coarse = check_path(device, s, g, order, env, margin_mm=20.0, step=40.0)
    fine = check_path(device, s, g, order, env, margin_mm=20.0, step=1.0)
    assert coarse.clear and fine.clear and fine.n_samples > 10 * coarse.n_samples
    assert fine.min_distance_mm >= coarse.guaranteed_mm
    assert coarse.min_distance_mm >= fine.min_distance_mm - 0.5


def test_plan_order_rotates_before_lifting(device, env):
    s, g = _q(device, **START), _q(device, **GOAL)
    p = plan_order(device, s, g, env, margin_mm=20.0, step=10.0)
    assert p.order is not None and p.order[:3] == (0, 1, 2) and p.check.clear
    assert p.order.index(7) < p.order.index(3)  # orbital while low, then lift
    # it is the first clear one in the documented order of trial: every earlier arm order collides
    for perm in itertools.permutations((3, 4, 5, 6, 7)):
        if (0, 1, 2) + perm == p.order:
            break
        moving = tuple(j for j in perm if j in (3, 7))
        if moving == (7, 3):
            continue
        assert not check_path(device, s, g, (0, 1, 2) + perm, env, 20.0, 10.0).clear


def test_plan_order_explains_a_blocked_goal(device, env):
    blocked = _q(device, angular=np.pi / 2, lift=0.0)  # the detector in the table
    p = plan_order(device, device.home, blocked, env, margin_mm=20.0)
    assert p.order is None and "goal pose itself" in p.reason and "table" in p.reason
    # angular 1.83 -> 2.88 rad: both ends clear, but the C sweeps through the table whatever the order
    s, g = _q(device, angular=1.83), _q(device, angular=2.88)
    assert pose_clearance(device, s, env).distance_mm > 20 and pose_clearance(device, g, env).distance_mm > 20
    p = plan_order(device, s, g, env, margin_mm=20.0)
    assert p.order is None and "angular sweeps" in p.reason and "into table" in p.reason


def test_hands_and_skin_from_the_scene(device):
    """environment_from_scene keeps the scene's hands and a closed skin mesh; a hand at the tube is a contact."""
    t_base = demo_base_pose()
    tube_at = (t_base @ device.fk(device.home))[:3, 3]
    model = SceneModel(device, t_base, device.home, table=TABLE, hands=[Hand(tube_at + [0, 0, 200.0], None, 30.0)])
    body_v, body_f = S.box([-300, -150, 900], [300, 150, 1100])  # a box patient lying on the table
    from carmnav.scene import Part

    model.add_part(Part("skin", "tracker", body_v, body_f, (0, 0, 0), 1.0, "skin"))
    env = environment_from_scene(model)
    assert [o.name for o in env.obstacles] == ["table", "skin", "hand/0"]
    c = pose_clearance(device, device.home, env, all_pairs=True)
    assert c.pairs[("tube", "hand/0")] == pytest.approx(200.0 - 120.0 - 30.0, abs=120.0 * (1 - np.cos(np.pi / 8)))
    assert c.pairs[("detector", "skin")] == pytest.approx(
        (t_base @ device.fk(device.home))[2, 3] + device.sdd_mm - 1100.0, abs=1e-6)


def test_bad_input_is_an_input_error(device, env):
    with pytest.raises(InputError, match="permutation"):
        check_path(device, device.home, device.home, (0, 1, 2), env)
    with pytest.raises(InputError, match="limits"):
        check_path(device, device.home, _q(device, lift=1e4), BASE_FIRST_ORDER, env)
    with pytest.raises(InputError, match="step"):
        check_path(device, device.home, device.home, BASE_FIRST_ORDER, env, step=0.0)
    with pytest.raises(InputError, match="unique"):
        Environment(np.eye(4), [table_obstacle(TABLE), table_obstacle(TABLE)])


def test_pruned_query_finds_the_same_closest_pair(device, env):
    """Skipping pairs by bounding-box gap never changes the closest pair (checked against querying all, seeded)."""
    from carmnav.kinematics import random_configuration

    rng = np.random.default_rng(3)
    for _ in range(20):
        q = random_configuration(device, rng)
        q[:3] = 0.0
        fast, full = pose_clearance(device, q, env), pose_clearance(device, q, env, all_pairs=True)
        assert fast.distance_mm == pytest.approx(min(full.pairs.values()), abs=1e-9)
        assert all(fast.pairs[k] <= full.pairs[k] + 1e-9 for k in full.pairs)  # skipped pairs: lower bounds
