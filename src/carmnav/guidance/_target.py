"""The guidance target from a plan file: the joint targets (fixed or mobile base), where the base frame 0 stands,
and the planned source pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError

__all__ = ["GuidanceError", "GuidanceTarget", "target_from_plan"]


class GuidanceError(InputError):
    """A plan or a tracker that guidance cannot work with (no joint targets, another device, no C-arm bodies)."""


@dataclass(frozen=True, eq=False)
class GuidanceTarget:
    """What guidance drives the C-arm to.

    q : (8,) joint targets (mm, rad); base : "fixed" or "mobile" (which of the plan's targets).
    tracker_from_base : (4, 4) the base frame 0 the joints are measured in; tracker_from_source : (4, 4) the
    planned source pose; device : the device profile's name; reachable : the plan's IK reached the pose.
    """

    q: np.ndarray
    base: str
    tracker_from_base: np.ndarray
    tracker_from_source: np.ndarray
    device: str
    reachable: bool


def target_from_plan(plan: dict, base: str = "mobile", device=None) -> GuidanceTarget:
    """The :class:`GuidanceTarget` of a plan (as :func:`carmnav.planning.read_plan` returns it).

    base : "mobile" (``joints_mobile_base``, all 8 joints) or "fixed" (``joints_fixed_base``: the base stays).
    device : a :class:`carmnav.kinematics.Device` the plan must be for (None: no check).
    Raises :class:`GuidanceError` when the plan has no such joint targets, no ``tracker_from_base``, or was made
    for another device.
    """
    from carmnav.kinematics import joints_from_dict

    if base not in ("fixed", "mobile"):
        raise GuidanceError(f"base must be 'fixed' or 'mobile', got {base!r}")
    key = f"joints_{base}_base"
    joints = plan.get(key)
    if not joints:
        raise GuidanceError(f"the plan has no {key}: plan with --device (and --tracker-from-base) to get joint "
                            "targets")
    if plan.get("tracker_from_base") is None:
        raise GuidanceError("the plan has no tracker_from_base (where the C-arm's base stands); plan with --device")
    name = joints.get("device")
    if device is not None and name is not None and name != device.name:
        raise GuidanceError(f"the plan is for device {name!r}, not {device.name!r}; plan again for this C-arm")
    q = joints_from_dict(joints.get("joints"), f"plan {key}")
    if device is not None and not np.all(device.within_limits(q, 1e-6)):
        raise GuidanceError(f"the plan's {key} lie outside the joint limits of {device.name}")
    return GuidanceTarget(q, base, np.asarray(plan["tracker_from_base"], dtype=float),
                          np.asarray(plan["tracker_from_source"], dtype=float), name or "",
                          bool(joints.get("reachable", False)))
