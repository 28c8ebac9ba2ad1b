"""Joint targets for a plan from the C-arm kinematics (fixed base and mobile base)."""

from __future__ import annotations

__all__ = ["attach_joints"]


def attach_joints(plan, request) -> None:
    """Fill ``plan.joints_fixed_base`` / ``plan.joints_mobile_base`` when the request names a device."""
    if request.device is None:
        return
    raise NotImplementedError("joint targets need carmnav.kinematics")
