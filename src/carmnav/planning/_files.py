"""Plan files (docs/conventions.md, version 1)."""

from __future__ import annotations

import numpy as np

from carmnav.io import write_json

__all__ = ["plan_to_dict", "write_plan"]


def plan_to_dict(plan, uncertainty: dict | None = None) -> dict:
    """The plan-file dictionary: source pose (degrees at the edge), transforms, joints, clearances, mode, cost."""
    out = {
        "source_pose": plan.source_pose.to_dict_deg(),
        "tracker_from_source": plan.tracker_from_source,
        "tracker_from_base": plan.tracker_from_base,
        "joints_fixed_base": _joints(plan.joints_fixed_base),
        "joints_mobile_base": _joints(plan.joints_mobile_base),
        "clearances_mm": plan.clearances_mm,
        "mode": plan.mode,
        "method": plan.method,
        "cost": plan.cost,
        "distance_mm": plan.distance_mm,
        "tilt_deg": float(np.degrees(plan.tilt_rad)),
        "rejected": plan.rejected,
        "detector": {
            "sdd_mm": plan.projector.sdd_mm,
            "size_px": list(plan.projector.size_px),
            "pixel_spacing_mm": list(plan.projector.pixel_spacing_mm),
            "principal_point_px": list(plan.projector.principal_point_px),
        },
        "time_s": plan.time_s,
    }
    if uncertainty is not None:
        out["uncertainty"] = uncertainty
    return out


def _joints(j):
    if j is None:
        return None
    if isinstance(j, dict):
        return {k: v for k, v in j.items() if k != "q"}
    to_dict = getattr(j, "to_dict", None)
    return to_dict() if to_dict else j


def write_plan(path, plan, uncertainty: dict | None = None):
    return write_json(path, plan_to_dict(plan, uncertainty))
