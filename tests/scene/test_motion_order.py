"""The Guidance panel's joint order: the collision-free order of carmnav.motion.plan_order (checked here against
plan_order and carmnav.guidance.Guide called directly), the base-first path's collision as a warning, and a clear
message when no order is clear."""

import re

import numpy as np

from _igtl_peer import free_port as _free_port
from carmnav.kinematics import JOINT_KEYS, joints_from_user, joints_to_user

START = joints_from_user(np.array([0, 0, 0, 43.27, 0, 100, 0, 45.84]))  # docs/motion.md's example move
GOAL = joints_from_user(np.array([0, 0, 0, 196.32, 0, 100, 0, -7.45]))


def _target_goal(model, goal) -> None:
    """Make ``goal`` the plan's fixed-base joint target, as a plan file with those joints would (plan_dict)."""
    model.plan_dict["joints_fixed_base"]["joints"] = dict(zip(JOINT_KEYS, joints_to_user(goal).tolist(),
                                                              strict=True))
    model.plan_dict["tracker_from_source"] = (model.tracker_from_base @ model.device.fk(goal)).tolist()
    model.ghost_q, model.ghost_base = goal.copy(), "fixed"


def _panel_moves(text: str) -> list[str]:
    return re.findall(r"^- (\w+): ", text, flags=re.M)


def test_guidance_panel_follows_plan_order_and_warns_of_the_base_first_collision(demo_model):
    from carmnav.guidance import BASE_FIRST_ORDER, Guide, target_from_plan
    from carmnav.motion import check_path, environment_from_scene, plan_order
    from carmnav.scene import serve
    from carmnav.tracking import SimulatedTracker

    srv = serve(demo_model, port=_free_port())
    try:
        srv.plan()  # the AP plan; then its target replaced by the example's goal
        assert srv.motion_updates == 1 and demo_model.order_plan is not None
        _target_goal(demo_model, GOAL)
        srv.set_joints(START)  # the path check runs again from here
        dev, env = demo_model.device, environment_from_scene(demo_model)
        direct = plan_order(dev, START, GOAL, env)
        assert direct.order is not None and direct.order != tuple(BASE_FIRST_ORDER)
        assert demo_model.order_plan.order == direct.order
        assert direct.order.index(7) < direct.order.index(3)  # the orbital swings before the lift, as documented
        # the panel lists the moves in that order, as Guide with that order gives them
        target = target_from_plan(demo_model.plan_dict, "fixed", dev)
        frame = SimulatedTracker(dev, target.tracker_from_base, START, noise_mm=0.0, latency_s=0.0,
                                 occluded_orbital_deg=()).frame(0)
        st = Guide(target, dev, order=direct.order).update(frame, frame.timestamp_s)
        text = srv.guidance_text.content
        assert _panel_moves(text) == [m.joint for m in st.moves if not m.within] == ["orbital_deg", "lift_mm"]
        assert f"**{st.message}**" in text and "collision-free with a 20 mm margin" in text
        assert direct.check.message() in text
        # the base-first order's collision is the warning, in PathCheck.message()'s words
        base = check_path(dev, START, GOAL, BASE_FIRST_ORDER, env)
        assert not base.clear and base.message() in srv.warnings_text.content
        assert "moving orbital" in base.message()

        # a start pose in the table: no order is clear; the panel says so with plan_order's reason
        q_bad = START.copy()
        q_bad[3], q_bad[6] = 0.0, np.radians(90.0)
        srv.set_joints(q_bad)
        none = plan_order(dev, q_bad, GOAL, environment_from_scene(demo_model))
        assert none.order is None and "start pose itself is too close" in none.reason
        assert demo_model.order_plan.order is None
        text = srv.guidance_text.content
        assert f"No collision-free joint order: {none.reason}" in text and "NOT collision-free" in text
        assert f"no collision-free joint order to the plan: {none.reason}" in srv.warnings_text.content
        srv.clear_plan()
        assert demo_model.order_plan is None and "No target" in srv.guidance_text.content
    finally:
        srv.stop()
