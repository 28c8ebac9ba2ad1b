"""Plan files (docs/conventions.md, version 1): written by :func:`write_plan`, read back by :func:`read_plan`."""

from __future__ import annotations

import numpy as np

from carmnav.io import parse_matrix, read_json, write_json

__all__ = ["plan_inputs", "plan_to_dict", "read_plan", "write_plan"]


def plan_inputs(request, method: str, cone: str) -> dict:
    """What a plan was asked for, in the plan file's units (mm, degrees; tracker frame): method, cone, ROI centre
    and wanted beam, [near, far], margins and clearances, the largest tilt, the wanted roll, the hands (each
    ``name``, ``p0_mm``, ``p1_mm``, ``radius_mm``), the obstacles given, the device and reach."""
    return {
        "method": method,
        "cone": cone,
        "roi_centre_mm": request.roi_centre_mm,
        "beam_direction": request.beam_direction,
        "near_mm": float(request.near_mm),
        "far_mm": float(request.far_mm),
        "margin_mm": float(request.margin_mm),
        "max_shift_deg": float(np.degrees(request.max_shift_rad)),
        "roll_deg": float(np.degrees(request.roll_rad)),
        "optimise_roll": bool(request.optimise_roll),
        "hands": [{"name": h.name, "p0_mm": h.p0_mm, "p1_mm": h.p1_mm, "radius_mm": float(h.radius_mm)}
                  for h in request.hands],
        "source_clearance_mm": float(request.source_clearance_mm),
        "detector_clearance_mm": float(request.detector_clearance_mm),
        "tube_radius_mm": float(request.tube_radius_mm),
        "detector_depth_mm": float(request.detector_depth_mm),
        "surface_points": 0 if request.surface_points_mm is None else len(request.surface_points_mm),
        "table": None if request.table is None else {"min_mm": request.table.min_mm, "max_mm": request.table.max_mm},
        "weights": dict(request.weights),
        "device": None if request.device is None else request.device.name,
        "reach": request.reach if request.device is not None else "none",
        "path_checked": request.environment is not None,
        "path_margin_mm": float(request.path_margin_mm),
    }


def plan_to_dict(plan, uncertainty: dict | None = None, inputs: dict | None = None) -> dict:
    """The plan-file dictionary: source pose (degrees at the edge), transforms, joints, clearances, mode, cost,
    and ``inputs`` (what was asked: the plan's own record, :func:`plan_inputs`, updated with ``inputs``, e.g.
    the ROI name and view kind a command line was given)."""
    recorded = {**getattr(plan, "inputs", {}), **(inputs or {})}
    out = {
        "source_pose": plan.source_pose.to_dict_deg(),
        "tracker_from_source": plan.tracker_from_source,
        "tracker_from_base": plan.tracker_from_base,
        "joints_fixed_base": _joints(plan.joints_fixed_base),
        "joints_mobile_base": _joints(plan.joints_mobile_base),
        "clearances_mm": plan.clearances_mm,
        "mode": plan.mode,
        "method": plan.method,
        "cone": getattr(plan, "cone", "rectangular"),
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
        "inputs": recorded,
    }
    if getattr(plan, "motion", None) is not None:
        out["motion"] = plan.motion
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


def write_plan(path, plan, uncertainty: dict | None = None, inputs: dict | None = None):
    """Write ``plan`` as a plan file (:func:`plan_to_dict`), atomically."""
    return write_json(path, plan_to_dict(plan, uncertainty, inputs))


def read_plan(path) -> dict:
    """A plan file as a dict: the file's keys, with ``tracker_from_source`` (and ``tracker_from_base`` when
    given) as checked 4x4 arrays, ``inputs`` ({} for files written before plans recorded their inputs) and
    ``cone`` (``inputs["cone"]``, else "rectangular", the only cone older files could have used silently).
    Raises :class:`carmnav.errors.FormatError` on a file that is not a version-1 plan."""
    from carmnav.errors import FormatError

    data = read_json(path, "plan")
    for key in ("source_pose", "tracker_from_source", "mode"):
        if key not in data:
            raise FormatError(f"{path}: not a plan file (no {key!r})")
    data["tracker_from_source"] = parse_matrix(data["tracker_from_source"], f"{path}: tracker_from_source")
    if data.get("tracker_from_base") is not None:
        data["tracker_from_base"] = parse_matrix(data["tracker_from_base"], f"{path}: tracker_from_base")
    inputs = data.get("inputs")
    if inputs is None:
        inputs = {}
    elif not isinstance(inputs, dict):
        raise FormatError(f"{path}: \"inputs\" must be an object, got {type(inputs).__name__}")
    data["inputs"] = inputs
    data.setdefault("cone", inputs.get("cone", "rectangular"))
    return data
