"""Reachability of candidate poses and the plan's joint targets, from the C-arm kinematics.

``tracker_from_base`` is where the C-arm's base frame 0 (the floor frame its base joints are measured in) lies
in the tracker frame. The fixed-base targets keep the base joints of ``current_q``; the mobile-base targets move
all eight joints (base first).
"""

from __future__ import annotations

import numpy as np

from carmnav.geometry import invert
from carmnav.planning._request import PlanningError

__all__ = ["attach_joints", "reachable", "check_device_request"]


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


def reachable(request, tracker_from_source) -> bool:
    """Whether the device reaches the pose inside its limits (``request.reach``: "fixed" or "mobile" base)."""
    if request.device is None or request.reach == "none":
        return True
    res = _ik(request, tracker_from_source, request.reach)
    return bool(res.reachable and res.within_limits)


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
