"""What a pose error costs in the image, and the fine-alignment tolerances derived from it.

:func:`cc_sensitivity` measures, in the room and at the plan, the CC of X-rays taken with a known pose error against
the planned image: the focal spot shifted along the detector columns (x) and rows (y), the beam tilted about the
focal spot about x and about y, the image rolled about the beam. Each exposure uses one noise seed (so the curves
differ by the pose only) from the calibration seeds (:data:`carmnav.sim.CALIBRATION_SEED`), never a judged run's.

:func:`fine_from_sensitivity` turns the curves into the tolerances of guidance's fine phase
(:class:`carmnav.guidance.FineAlignment`): the CC the goal may lose, ``cc_at_plan - goal`` (at least
:data:`MIN_LOSS`), is shared equally by the three kinds of error (shift, tilt, roll); each direction's tolerance
is the error at which its own curve loses that share (the image is anisotropic: a shift along the spine costs
more than one across it). Between samples the loss is interpolated as growing with the square of the error (the
CC is smooth at its maximum, so the loss is quadratic near it). The number of frames averaged follows from the
tilt tolerance and the tracker's noise (:func:`carmnav.guidance.frames_needed`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["cc_sensitivity", "fine_from_sensitivity", "SHIFTS_MM", "TILTS_DEG", "ROLLS_DEG", "MIN_LOSS"]

SHIFTS_MM = (0.25, 0.5, 1.0, 2.0, 4.0)
"""Focal-spot shifts sampled (mm)."""
TILTS_DEG = (0.01, 0.025, 0.05, 0.1, 0.25)
"""Beam tilts about the focal spot sampled (deg)."""
ROLLS_DEG = (0.25, 0.5, 1.0, 2.0, 5.0)
"""Image rolls about the beam sampled (deg)."""
MIN_LOSS = 0.01
"""The CC loss the fine tolerances allow when the ceiling (CC at the plan) is at or below the goal."""


def _moved(t_plan, what: str, axis: int, v: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    t = np.array(t_plan, dtype=float)
    if what == "shift":
        t[:3, 3] += v * t[:3, axis]
    else:
        t[:3, :3] = Rotation.from_rotvec(np.radians(v) * t[:3, axis]).as_matrix() @ t[:3, :3]
    return t


def cc_sensitivity(room, tracker_from_source_plan, floating, *, seed: int | None = None) -> dict:
    """The CC curves at the plan: {"cc0": CC at the plan, "shift_x"/"shift_y"/"shift_z" (z: along the beam):
    [[mm, CC], ...], "tilt_x"/"tilt_y":
    [[deg, CC], ...], "roll": [[deg, CC], ...], "seed"}; every X-ray with the noise seed ``seed`` (default the
    calibration seed + 500)."""
    from carmnav.sim._acceptance import CALIBRATION_SEED
    from carmnav.sim._imaging import image_cc, xray_at_source

    s = CALIBRATION_SEED + 500 if seed is None else int(seed)
    t_plan = np.asarray(tracker_from_source_plan, dtype=float)
    out = {"cc0": image_cc(xray_at_source(room, t_plan, seed=s), floating), "seed": s}
    for name, what, axis, values in (("shift_x", "shift", 0, SHIFTS_MM), ("shift_y", "shift", 1, SHIFTS_MM),
                                     ("shift_z", "shift", 2, SHIFTS_MM),
                                     ("tilt_x", "tilt", 0, TILTS_DEG), ("tilt_y", "tilt", 1, TILTS_DEG),
                                     ("roll", "roll", 2, ROLLS_DEG)):
        out[name] = [[float(v), image_cc(xray_at_source(room, _moved(t_plan, what, axis, v), seed=s), floating)]
                     for v in values]
    return out


def _error_at_loss(cc0: float, curve, loss: float) -> float:
    """The error where the curve [[e, CC], ...] (e increasing) first loses ``loss`` from cc0, the loss taken as
    growing with e^2 between samples (sqrt(loss) linear in e); the last sample's error when it never does."""
    e_prev, r_prev = 0.0, 0.0
    target = np.sqrt(loss)
    for e, cc in curve:
        r = np.sqrt(max(cc0 - cc, 0.0))
        if r >= target:
            return float(e_prev + (e - e_prev) * (target - r_prev) / max(r - r_prev, 1e-12))
        e_prev, r_prev = float(e), max(r_prev, r)
    return float(curve[-1][0])


def fine_from_sensitivity(sens: dict, goal_cc: float, *, noise_mm: float, roll: bool = True) -> dict:
    """FineAlignment keyword arguments (JSON-able) from :func:`cc_sensitivity`'s curves for a mean-CC goal.

    Returns {"shift_mm": [x, y, z], "tilt_deg": [about x, about y], "roll_deg" (None unless ``roll``), "frames",
    "marker_noise_mm", "loss_share"}: each tolerance is where its own curve loses the share.
    """
    from carmnav.guidance import frames_needed

    cc0 = float(sens["cc0"])
    share = max(cc0 - float(goal_cc), MIN_LOSS) / 3.0
    shift = [_error_at_loss(cc0, sens[k], share) for k in ("shift_x", "shift_y", "shift_z")]
    tilt = [_error_at_loss(cc0, sens[k], share) for k in ("tilt_x", "tilt_y")]
    rl = _error_at_loss(cc0, sens["roll"], share)
    return {"shift_mm": shift, "tilt_deg": tilt, "roll_deg": rl if roll else None,
            "frames": frames_needed(min(tilt), noise_mm), "marker_noise_mm": float(noise_mm), "loss_share": share}
