"""Reachability of candidate poses and the plan's joint targets, from the C-arm kinematics.

``tracker_from_base`` is where the C-arm's base frame 0 (the floor frame its base joints are measured in) lies
in the tracker frame. The fixed-base targets keep the base joints of ``current_q``; the mobile-base targets move
all eight joints (base first). With a motion environment in the request, a pose is reachable only along a
collision-free base-first path from ``current_q`` (:func:`carmnav.motion.plan_order`).
"""

from __future__ import annotations

import numpy as np

from carmnav.geometry import invert
from carmnav.planning._request import PlanningError

__all__ = ["attach_joints", "reachable", "reach_check", "path_to", "check_device_request"]


def check_device_request(request) -> None:
    if request.device is None:
        return
    if request.tracker_from_base is None:
        raise PlanningError("a device was given without tracker_from_base: say where the C-arm's base frame 0 "
                            "stands in the tracker frame (a transform file, base -> tracker)")


def _target(request, tracker_from_source):
    base_from_source = invert(request.tracker_from_base) @ tracker_from_source
    return base_from_source[:3, 3], base_from_source[:3, 2]


def _ik(request, tracker_from_source, base: str):
    from carmnav.kinematics import ik_beam

    p, b = _target(request, tracker_from_source)
    current = None if request.current_q is None else np.asarray(request.current_q, dtype=float)
    return ik_beam(request.device, p, b, base=base, current=current)


def _current(request) -> np.ndarray:
    return request.device.home if request.current_q is None else np.asarray(request.current_q, dtype=float)


def path_to(request, q_goal):
    """The base-first, collision-free joint order from the request's current joints to ``q_goal`` (8,) (mm,
    rad) among ``request.environment``'s obstacles: a :class:`carmnav.motion.OrderPlan` (``order`` None with
    the reason when no order is clear)."""
    from carmnav.motion import plan_order

    return plan_order(request.device, _current(request), q_goal, request.environment,
                      margin_mm=request.path_margin_mm, step=request.path_step_mm)


def reach_check(request, tracker_from_source) -> str | None:
    """None when the device reaches the pose inside its limits (``request.reach``: "fixed" or "mobile" base)
    and, with a motion environment, along a clear path; otherwise why not ("ik: ..." or "path: ...")."""
    if request.device is None or request.reach == "none":
        return None
    res = _ik(request, tracker_from_source, request.reach)
    if not (res.reachable and res.within_limits):
        return f"ik: {res.residual_mm:.1f} mm / {np.degrees(res.residual_rad):.1f} deg from the nearest pose"
    if request.environment is not None:
        path = path_to(request, res.q)
        if path.order is None:
            return f"path: {path.reason}"
    return None


def reachable(request, tracker_from_source) -> bool:
    """Whether :func:`reach_check` finds the pose reachable."""
    return reach_check(request, tracker_from_source) is None


def attach_joints(plan, request) -> None:
    """Fill ``plan.joints_fixed_base`` / ``plan.joints_mobile_base`` (IK output dicts) when a device is given."""
    if request.device is None:
        return
    from carmnav.kinematics import ik_result_to_dict

    plan.tracker_from_base = np.asarray(request.tracker_from_base, dtype=float)
    for base in ("fixed", "mobile"):
        res = _ik(request, plan.tracker_from_source, base)
        d = ik_result_to_dict(res, request.device.name)
        d["q"] = res.q
        setattr(plan, f"joints_{base}_base", d)
        if request.environment is not None and base == request.reach:
            plan.motion = motion_summary(path_to(request, res.q), base, request)


def motion_summary(path, base: str, request) -> dict:
    """The plan file's record of the path to the joint targets of ``base`` (JSON-able): the joint order by name
    (None when no clear order), whether the sampled path keeps the margin, its smallest clearance and the lower
    bound between samples (mm), and the reason."""
    from carmnav.kinematics import JOINT_NAMES

    check = path.check
    return {
        "base": base,
        "order": None if path.order is None else [JOINT_NAMES[j] for j in path.order],
        "clear": bool(path.order is not None and check is not None and check.clear),
        "margin_mm": float(request.path_margin_mm),
        "step_mm": float(request.path_step_mm),
        "min_distance_mm": None if check is None else float(check.min_distance_mm),
        "guaranteed_mm": None if check is None else float(check.guaranteed_mm),
        "closest": None if check is None or check.min_contact is None else
        f"{check.min_contact.part} to {check.min_contact.obstacle}",
        "reason": path.reason,
    }
