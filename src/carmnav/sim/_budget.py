"""The error budget of a guided run: where the true source pose at the exposure went wrong, term by term.

The chain of poses, each a (4, 4) source pose in the tracker frame, from what the floating image shows to where the
C-arm truly was:

- ``ideal``: the pose from which the TRUE CT looks as the floating image shows the REGISTERED one
  (``tracker_from_ct_true @ inv(tracker_from_ct_registered) @ reference``);
- ``reference``: the pose the floating image is rendered from (the plan; for setting 2 the plan re-planned at the
  tracked base, whose roll is what the five arm joints give);
- ``goal``: what guidance drives to: forward kinematics of the base as READ and the arm targets in force (fixed-base
  IK from the measured base);
- ``read``: forward kinematics of the joint READING guidance stopped on (the last state shown before the exposure);
- ``true_at_read``: the TRUE pose when that reading's (newest) frame was captured;
- ``true``: the TRUE pose at the exposure.

So the terms are: registration (ideal -> reference), IK / kinematic model (reference -> goal), accepted residual
(goal -> read: the operator's last miss, let through by the tolerance), tracker noise (read -> true_at_read), and
motion after the reading (true_at_read -> true). Each is a 6-vector in the REFERENCE's source axes: the focal
spot's displacement (x along the detector columns, y rows, z the beam; mm) and the rotation vector (x, y: tilt of
the beam, z: roll about it; rad); the shifts add up exactly to the total, the rotations to first order.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TERMS", "pose_delta", "error_chain", "summarise_budget"]

TERMS = ("registration", "ik_model", "accepted_residual", "tracker_noise", "after_reading")
"""The budget's terms, in the chain's order."""


def pose_delta(tracker_from_a, tracker_from_b, tracker_from_ref) -> np.ndarray:
    """(6,) pose b relative to pose a in the axes of ref: [dx, dy, dz (mm), wx, wy, wz (rad)]."""
    from scipy.spatial.transform import Rotation

    a, b, r = (np.asarray(m, dtype=float) for m in (tracker_from_a, tracker_from_b, tracker_from_ref))
    dp = r[:3, :3].T @ (b[:3, 3] - a[:3, 3])
    w = r[:3, :3].T @ Rotation.from_matrix(b[:3, :3] @ a[:3, :3].T).as_rotvec()
    return np.concatenate([dp, w])


def error_chain(room, tracker_from_source_ref, tracker_from_ct_registered, state, q_true_at_read,
                q_true_final) -> dict:
    """The budget of one run: {term: [6 numbers]} (:data:`TERMS`) and "total" (ideal -> true), JSON-able.

    state : the last :class:`carmnav.guidance.GuidanceState` that showed a pose before the exposure;
    q_true_at_read, q_true_final : (8,) true joints at that state's frame capture and at the exposure (mm, rad).
    tracker_from_ct_registered : (4, 4), or None (the truth: no registration error)."""
    ref = np.asarray(tracker_from_source_ref, dtype=float)
    t_reg = room.tracker_from_ct if tracker_from_ct_registered is None else np.asarray(tracker_from_ct_registered)
    ideal = room.tracker_from_ct @ np.linalg.inv(t_reg) @ ref
    q_read = np.asarray(state.q, dtype=float)
    goal = room.tracker_from_source(np.concatenate([q_read[:3], np.asarray(state.target_q, float)[3:]]))
    chain = [ideal, ref, goal, room.tracker_from_source(q_read), room.tracker_from_source(q_true_at_read),
             room.tracker_from_source(q_true_final)]
    out = {k: pose_delta(a, b, ref).tolist() for k, a, b in zip(TERMS, chain[:-1], chain[1:], strict=True)}
    out["total"] = pose_delta(ideal, chain[-1], ref).tolist()
    return out


def _norms(v) -> dict:
    v = np.asarray(v, dtype=float)
    return {"lateral_mm": float(np.hypot(v[0], v[1])), "axial_mm": float(abs(v[2])),
            "tilt_deg": float(np.degrees(np.hypot(v[3], v[4]))), "roll_deg": float(np.degrees(abs(v[5])))}


def summarise_budget(budgets: list[dict]) -> dict:
    """RMS over runs of each term's focal-spot shift across (lateral) and along the beam (axial), mm, and beam tilt
    and roll, deg: {term: {"lateral_mm", "axial_mm", "tilt_deg", "roll_deg"}} for :data:`TERMS` and "total"."""
    out = {}
    for k in (*TERMS, "total"):
        rows = [_norms(b[k]) for b in budgets if b and k in b]
        if rows:
            out[k] = {c: float(np.sqrt(np.mean([r[c] ** 2 for r in rows]))) for c in rows[0]}
    return out
