"""Setting 1 of the paper's positioning experiment (section 5.3): manual positioning, fluoro-hunting.

The operator error model (seeded, documented in docs/experiment.md):

1. **First shot.** The operator sets each joint to the plan's value by eye: they read the angle scales of the
   swivel, angular and orbital joints to :data:`SCALE_SIGMA_DEG` (2 deg, one standard deviation), eyeball the
   lift and the horizontal arm to :data:`ARM_SIGMA_MM` (20 mm), and wheel the cart to the planned spot to
   :data:`BASE_SIGMA_MM` (30 mm per axis) and :data:`BASE_YAW_SIGMA_DEG` (2 deg). Errors are independent Gaussians
   (:func:`manual_first_shot`), clipped to the joint limits. The joints are moved one at a time, base first.
2. **Fluoro-hunting.** They take an X-ray and compare it with the planned image. While it is not acceptable (CC
   below the threshold) and fewer than :data:`MANUAL_MAX_EXPOSURES` were taken, they correct part of the error
   the image shows: each joint moves by ``g * (plan - now)``, ``g ~ N(CORRECTION_GAIN, CORRECTION_GAIN_SD)`` per
   joint and shot (clipped to [0, 1.5]), plus an execution error ``N(0, CORRECTION_SIGMA)`` (0.5 deg, 5 mm; the
   base 10 mm and 0.5 deg), then expose again.

The image stands in for what the surgeon reads from it: the model gives them the true joint error, scaled down.
Simulated time: each joint move at the speeds of :data:`carmnav.sim._errors.JOINT_SPEEDS`, plus
:data:`SET_JOINT_S` per joint set by hand and :data:`carmnav.sim._errors.EXPOSURE_TIME_S` per exposure.
"""

from __future__ import annotations

import numpy as np

__all__ = ["manual_first_shot", "manual_positioning", "manual_sigmas", "MANUAL_MAX_EXPOSURES", "SCALE_SIGMA_DEG",
           "ARM_SIGMA_MM", "BASE_SIGMA_MM", "BASE_YAW_SIGMA_DEG", "CORRECTION_GAIN", "CORRECTION_GAIN_SD"]

SCALE_SIGMA_DEG = 2.0
"""Reading error (1 sd) of the swivel, angular and orbital angle scales."""
ARM_SIGMA_MM = 20.0
"""Eyeballing error (1 sd) of the lift and horizontal arm."""
BASE_SIGMA_MM = 30.0
"""Error (1 sd per axis) of wheeling the cart to the planned spot."""
BASE_YAW_SIGMA_DEG = 2.0
"""Error (1 sd) of the cart's heading."""
CORRECTION_GAIN = 0.7
"""Mean fraction of the visible error corrected after each shot."""
CORRECTION_GAIN_SD = 0.15
"""Spread of that fraction (1 sd), per joint and shot."""
CORRECTION_SIGMA_DEG = 0.5
"""Execution error (1 sd) of a correction of an arm angle (the base heading too)."""
CORRECTION_SIGMA_MM = 5.0
"""Execution error (1 sd) of a correction of the lift or the horizontal arm (the base: twice this)."""
MANUAL_MAX_EXPOSURES = 10
"""After this many exposures the operator stops hunting (the run counts as failed when still not acceptable)."""
SET_JOINT_S = 2.0
"""Simulated time (s) to release a brake, set one joint by hand and lock it, on top of the motion itself."""


def manual_sigmas() -> np.ndarray:
    """(8,) the first-shot error sd per joint in code units (mm, rad), joint order of q."""
    d, a, b, y = np.radians(SCALE_SIGMA_DEG), ARM_SIGMA_MM, BASE_SIGMA_MM, np.radians(BASE_YAW_SIGMA_DEG)
    return np.array([b, b, y, a, d, a, d, d])


def _correction_sigmas() -> np.ndarray:
    d, m = np.radians(CORRECTION_SIGMA_DEG), CORRECTION_SIGMA_MM
    return np.array([2 * m, 2 * m, d, m, d, m, d, d])


def manual_first_shot(device, q_plan, rng) -> np.ndarray:
    """The joints (8,) (mm, rad) the operator sets for the first shot at the plan q_plan (8,): q_plan plus the
    Gaussian errors of :func:`manual_sigmas`, clipped to the limits. ``rng`` a numpy Generator."""
    q = np.asarray(q_plan, dtype=float) + rng.normal(0.0, manual_sigmas())
    return np.clip(q, device.lower, device.upper)


def _move_time(q_from, q_to) -> float:
    from carmnav.sim._errors import JOINT_SPEEDS

    d = np.abs(np.asarray(q_to) - np.asarray(q_from))
    return float(np.sum(d / JOINT_SPEEDS) + SET_JOINT_S * np.count_nonzero(d > 1e-9))


def _corner_path(q_from, q_to) -> list[np.ndarray]:
    """The poses after each one-joint move from q_from to q_to, base first (joint index order)."""
    out, q = [], np.asarray(q_from, dtype=float).copy()
    for j in range(8):
        if q_to[j] != q[j]:
            q = q.copy()
            q[j] = q_to[j]
            out.append(q)
    return out


def manual_positioning(room, plan: dict, q_start, floating, accept_cc: float, *, seed: int = 0,
                       max_exposures: int = MANUAL_MAX_EXPOSURES) -> dict:
    """One manual run from the true start joints q_start (8,) (mm, rad) to the plan's 8-DoF joint targets, by the
    error model of the module docstring. Returns a JSON-able dict: cc (last image), ccs, exposures, accepted,
    true source errors, the independent path verdict, simulated time (s), moves (one-joint moves made)."""
    from carmnav.guidance import target_from_plan
    from carmnav.sim._errors import EXPOSURE_TIME_S, roll_error_deg, source_errors
    from carmnav.sim._imaging import image_cc, take_xray
    from carmnav.sim._path_check import check_executed_path

    dev = room.device
    rng = np.random.default_rng(seed)
    q_plan = target_from_plan(plan, "mobile", dev).q
    q = np.asarray(q_start, dtype=float)
    path, t, moves, ccs, accepted = [q], 0.0, 0, [], False
    q_next = manual_first_shot(dev, q_plan, rng)
    first_error = (q_next - q_plan).tolist()
    while len(ccs) < max_exposures:
        corners = _corner_path(q, q_next)
        moves += len(corners)
        path += corners
        t += _move_time(q, q_next)
        q = q_next
        cc = image_cc(take_xray(room, q, seed=seed + 100 + len(ccs)), floating)
        ccs.append(cc)
        t += EXPOSURE_TIME_S
        if cc >= accept_cc:
            accepted = True
            break
        gain = np.clip(rng.normal(CORRECTION_GAIN, CORRECTION_GAIN_SD, 8), 0.0, 1.5)
        q_next = np.clip(q + gain * (q_plan - q) + rng.normal(0.0, _correction_sigmas()), dev.lower, dev.upper)
    t_true = room.tracker_from_source(q)
    e_mm, e_deg = source_errors(t_true, plan["tracker_from_source"])
    return {"base": "manual", "status": "ok", "reached": True, "accepted": accepted, "exposures": len(ccs),
            "cc": ccs[-1], "ccs": ccs, "source_error_mm": e_mm, "beam_error_deg": e_deg,
            "roll_error_deg": roll_error_deg(t_true, plan["tracker_from_source"]),
            "path": check_executed_path(room, np.array(path)).to_dict(), "simulated_s": t, "moves": moves,
            "order": list(range(8)), "reason": "", "first_shot_error": first_error, "q_final": q.tolist()}
