"""The independent collision check of the path a C-arm actually took.

Guidance plans its joint order with :func:`carmnav.motion.plan_order` (20 mm margin, samples 10 mm apart). This
check does not look at that plan: it takes the TRUE joint trajectory the simulated operator executed (every
tracker frame's true joints, overshoots and corrections included), splits it into its one-joint moves, and sweeps
each with :func:`carmnav.motion.check_path` at a finer step (default 2.5 mm: no point of the C-arm moves further
between two samples) against a contact margin (default 1 mm), so a touch between samples is bounded by the step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PathVerdict", "check_executed_path", "one_joint_moves", "CHECK_STEP_MM", "CONTACT_MARGIN_MM"]

CHECK_STEP_MM = 2.5
"""Largest motion of any C-arm point between two samples of the independent check (guidance plans at 10 mm)."""
CONTACT_MARGIN_MM = 1.0
"""Closer than this to the table or the skin counts as a collision."""


@dataclass(frozen=True)
class PathVerdict:
    """collision_free : every sampled pose of every executed move keeps ``margin_mm``; min_clearance_mm : the
    smallest distance sampled (mm); guaranteed_mm : ``min_clearance_mm - step_mm / 2``, a bound between samples;
    moves : one-joint moves checked; samples : poses checked; first_hit : the first collision's message or None."""

    collision_free: bool
    min_clearance_mm: float
    guaranteed_mm: float
    moves: int
    samples: int
    step_mm: float
    margin_mm: float
    first_hit: str | None

    def to_dict(self) -> dict:
        d = dict(vars(self))
        d["min_clearance_mm"] = float(d["min_clearance_mm"]) if np.isfinite(d["min_clearance_mm"]) else None
        d["guaranteed_mm"] = float(d["guaranteed_mm"]) if np.isfinite(d["guaranteed_mm"]) else None
        return d


def one_joint_moves(q_path) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """The moves (start (8,), end (8,), joint) of a joint trajectory (N, 8): consecutive changes of the same single
    joint in one direction are merged; a step that changes several joints is split, joint by joint in index order
    (a path the check then covers conservatively: it passes through the corner poses)."""
    q = np.asarray(q_path, dtype=float)
    moves: list[list] = []
    for a, b in zip(q[:-1], q[1:], strict=True):
        cur = a.copy()
        for j in np.flatnonzero(b != a):
            nxt = cur.copy()
            nxt[j] = b[j]
            sign = np.sign(b[j] - a[j])
            if moves and moves[-1][2] == j and moves[-1][3] == sign and np.array_equal(moves[-1][1], cur):
                moves[-1][1] = nxt
            else:
                moves.append([cur, nxt, int(j), sign])
            cur = nxt
    return [(m[0], m[1], m[2]) for m in moves]


def check_executed_path(room, q_path, *, step_mm: float = CHECK_STEP_MM, margin_mm: float = CONTACT_MARGIN_MM,
                        environment=None) -> PathVerdict:
    """Sweep the executed trajectory q_path (N, 8) (mm, rad; base frame 0 at the room's ``tracker_from_base``)
    move by move (:func:`one_joint_moves`) through ``environment`` (default ``room.environment()``: table, skin).
    """
    from carmnav.motion import check_path, pose_clearance

    env = room.environment() if environment is None else environment
    dev = room.device
    q = np.asarray(q_path, dtype=float)
    c0 = pose_clearance(dev, q[0], env)
    best, n, hit = c0.distance_mm, 1, None
    if c0.distance_mm < margin_mm:
        hit = f"start pose: {c0.closest.part} to {c0.closest.obstacle} {c0.distance_mm:.1f} mm"
    moves = one_joint_moves(q)
    for a, b, j in moves:
        order = (j,) + tuple(i for i in range(8) if i != j)
        chk = check_path(dev, a, b, order, env, margin_mm=margin_mm, step=step_mm)
        n += chk.n_samples
        best = min(best, chk.min_distance_mm)
        if not chk.clear and hit is None:
            hit = chk.message()
    return PathVerdict(hit is None, float(best), float(best - step_mm / 2), len(moves), n, float(step_mm),
                       float(margin_mm), hit)
