"""``plan_view``: the paper's Algorithm 1 (``method="paper"``) and the default constrained optimisation."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from carmnav.geometry import SourcePose, make_transform, source_pose_from_transform
from carmnav.planning._candidates import (
    Candidates,
    _perp_basis,
    costs,
    evaluate_collisions,
    evaluate_hands,
    make_candidates,
)
from carmnav.planning._clearance import CONE_SHAPES, cone_shape
from carmnav.planning._files import plan_inputs
from carmnav.planning._joints import _ik, attach_joints, check_device_request
from carmnav.planning._request import PlanningError, PlanRequest
from carmnav.planning._workspace import PlanWorkspace, ReachSearch, Unreachable

__all__ = ["Plan", "plan_view", "METHODS"]

METHODS = ("optimal", "paper")
_DIST_STEP_MM = 5.0
_ANGLE_STEP_RAD = np.deg2rad(1.0)
_REFINE_SAFETY_MM = 0.05  # SLSQP ends on the constraint boundary; stay this far inside it


@dataclass
class Plan:
    """A planned source pose (tracker frame).

    source_pose : the paper's [x, y, z, alpha, beta, gamma] + roll.
    tracker_from_source : 4x4.
    distance_mm : source to ROI centre; tilt_rad : beam off the wanted direction; roll_rad.
    mode : "translation" (the source moved along the wanted beam only) or "rotation" (the beam tilted), or
        "optimal" for the default method's continuous optimum (``mode_detail`` tells which it amounts to).
    clearances_mm : each hand to the cone ("hand_<i>"), housings to surface and table.
    cost : the soft cost terms and "total".
    rejected : why candidates were rejected (constraint name -> count) and notes.
    cone : the X-ray cone shape used ("rectangular" or "circular").
    inputs : what was asked (:func:`carmnav.planning.plan_inputs`: method, cone, [near, far], margins, hands...),
        written to the plan file.
    joints_fixed_base, joints_mobile_base : IK results (carmnav.kinematics) or None without a device.
    motion : with a motion environment in the request, the collision-free path to the joint targets of the
        request's reach (:func:`carmnav.planning._joints.motion_summary`: order, clearance); else None.
    trace : evaluated candidates for figures: arrays "distance", "tilt", "feasible", "source".
    """

    source_pose: SourcePose
    tracker_from_source: np.ndarray
    distance_mm: float
    tilt_rad: float
    roll_rad: float
    mode: str
    method: str
    clearances_mm: dict
    cost: dict
    rejected: dict
    projector: object
    joints_fixed_base: object = None
    joints_mobile_base: object = None
    tracker_from_base: np.ndarray | None = None
    time_s: float = 0.0
    trace: dict = field(default_factory=dict)
    cone: str = "rectangular"
    inputs: dict = field(default_factory=dict)
    motion: dict | None = None


def _hard_constraints(ws: PlanWorkspace, cand: Candidates, need_collisions: bool = True, exact: bool = False):
    """Boolean feasibility (M,), per-constraint margins (name -> (M,) mm, >= 0 satisfied), and clearances."""
    request = ws.request
    hands = evaluate_hands(request, cand, ws.cone)
    margins = {f"hand_{h}": hands[:, h] - request.margin_mm for h in range(hands.shape[1])}
    clear = {f"hand_{h}": hands[:, h] for h in range(hands.shape[1])}
    if need_collisions:
        col = evaluate_collisions(request, cand, exact=exact, surface_tree=ws.surface_tree)
        for k, v in col.items():
            need = request.source_clearance_mm if k.startswith("source") else request.detector_clearance_mm
            margins[k] = v - need
            clear[k] = v
    ok = np.ones(len(cand), dtype=bool)
    for v in margins.values():
        ok &= v >= 0
    return ok, margins, clear


def _unreachable_error(ws: PlanWorkspace) -> PlanningError:
    request = ws.request
    far = make_candidates(request, request.far_mm, 0.0, 0.0, request.roll_rad)
    res = _ik(request, make_transform(far.rotation[0], far.source[0]), request.reach)
    fix = ("let the base move (reach=mobile), change [near, far] or the view" if request.reach == "fixed" else
           "stand the base elsewhere (tracker_from_base), change [near, far] or the view")
    if ws.blocked_paths:
        why = next(iter(ws.blocked_paths.values()))
        return PlanningError(
            f"no collision-free path takes the {request.device.name} ({request.reach} base) from its current "
            f"joints to the poses that satisfy the other constraints ({len(ws.blocked_paths)} of "
            f"{len(ws.unreachable)} rejected candidates reachable but blocked; e.g. {why}): move the obstacles "
            f"(hands) or the C-arm's start, lower path_margin_mm, or {fix}")
    return PlanningError(
        f"the {request.device.name} cannot reach the poses that satisfy the other constraints with a "
        f"{request.reach} base ({len(ws.unreachable)} candidates rejected as unreachable; at the far point on the "
        f"wanted beam the closest reachable pose is {res.residual_mm:.1f} mm and "
        f"{np.degrees(res.residual_rad):.1f} deg away): {fix}")


def _distances(request, step_mm: float = _DIST_STEP_MM):
    n = max(2, int(np.ceil((request.far_mm - request.near_mm) / step_mm)) + 1)
    return np.linspace(request.far_mm, request.near_mm, n)  # far first: ALARA order


def _count_rejections(margins, feasible) -> dict:
    out = {}
    for k, v in margins.items():
        n = int(np.sum((v < 0) & ~feasible))
        if n:
            out[k] = n
    return out


def _worst_violation(margins) -> tuple[str, float]:
    best = None
    for k, v in margins.items():
        m = float(np.max(v))
        if best is None or m < best[1]:
            best = (k, m)
    return best or ("none", 0.0)


def _paper(ws: PlanWorkspace) -> tuple[Candidates, str, dict]:
    """Algorithm 1: translation mode along the wanted beam; then rotation mode about the ROI centre in the plane
    of the (most violating) hand and the beam axis, away from it, 1 deg at a time up to the maximum shift, each
    rotation followed by a translation search. Returns the chosen candidate, the mode, and rejection counts."""
    request, cone = ws.request, ws.cone
    search = ReachSearch()
    dists = _distances(request)
    rejected: dict[str, int] = {}
    trace = []

    def translation(tilt, azimuth):
        cand = make_candidates(request, dists, tilt, azimuth, request.roll_rad)
        ok, margins, _ = _hard_constraints(ws, cand)
        trace.append((cand, ok))
        for k, v in _count_rejections(margins, ok).items():
            rejected[k] = rejected.get(k, 0) + v
        for i in np.flatnonzero(ok):
            one = cand.take([i])
            if ws.reachable(one, search):
                return one, margins
            rejected["unreachable"] = rejected.get("unreachable", 0) + 1
        return None, margins

    found, margins = translation(0.0, 0.0)
    if found is not None:
        return found, "translation", {"rejected": rejected, "trace": trace}
    if rejected.get("unreachable") and (request.max_shift_rad <= 0 or not request.hands):
        raise Unreachable  # the paper's rotation mode turns away from a hand; without one it cannot help
    if request.max_shift_rad <= 0 or not request.hands:
        name, m = _worst_violation(margins)
        raise PlanningError(f"no source distance in [{request.near_mm:g}, {request.far_mm:g}] mm satisfies "
                            f"{name} (short by {-m:.1f} mm) and rotation is not allowed")
    # The plane of the most violating hand and the axis; "away" is the azimuth (of the two in that plane) along
    # which a small tilt increases that hand's clearance.
    far = make_candidates(request, request.far_mm, 0.0, 0.0, request.roll_rad)
    worst = int(np.argmin(evaluate_hands(request, far, cone)[0]))
    h = request.hands[worst].samples().mean(axis=0) - request.roi_centre_mm
    b0 = request.beam_direction
    e1, e2 = _perp_basis(b0)
    h_perp = h - (h @ b0) * b0
    if np.linalg.norm(h_perp) < 1e-9:  # hand on the axis: any plane through it; take e1's
        h_perp = e1
    az_towards = np.arctan2(h_perp @ e2, h_perp @ e1)
    probe = make_candidates(request, request.far_mm, _ANGLE_STEP_RAD, np.array([az_towards, az_towards + np.pi]),
                            request.roll_rad)
    c_probe = evaluate_hands(request, probe, cone)[:, worst]
    azimuth = az_towards if c_probe[0] > c_probe[1] else az_towards + np.pi
    n_steps = int(np.floor(request.max_shift_rad / _ANGLE_STEP_RAD + 1e-9))
    for k in range(1, n_steps + 1):
        found, margins = translation(k * _ANGLE_STEP_RAD, azimuth)
        if found is not None:
            return found, "rotation", {"rejected": rejected, "trace": trace}
    if rejected.get("unreachable"):
        raise Unreachable
    name, m = _worst_violation(margins)
    raise PlanningError(f"no pose within {np.degrees(request.max_shift_rad):.0f} deg of the wanted beam and "
                        f"[{request.near_mm:g}, {request.far_mm:g}] mm satisfies {name} (short by {-m:.1f} mm at "
                        "the best distance)")


def _optimal(ws: PlanWorkspace) -> tuple[Candidates, str, dict]:
    """Grid search over distance, tilt (rings and azimuths within the maximum shift) and roll, hands first (cheap),
    then collisions in cost order; the paper's answer is always among the candidates, so the result is never
    worse on the cost (the paper's search runs with its own reachability budget, as when it runs alone)."""
    request, cone = ws.request, ws.cone
    search = ReachSearch()
    ideal = make_candidates(request, request.far_mm, 0.0, 0.0, request.roll_rad)
    # the unconstrained optimum (cost 0): far point on the wanted beam
    if _hard_constraints(ws, ideal)[0][0] and ws.reachable(ideal, search):
        return ideal, "optimal", {"rejected": {}, "trace": [(ideal, np.ones(1, bool))]}
    dists = _distances(request, 4 * _DIST_STEP_MM)
    n_rings = max(1, int(np.ceil(request.max_shift_rad / np.deg2rad(1.5))))
    tilts = [0.0] + list(np.linspace(request.max_shift_rad / n_rings, request.max_shift_rad, n_rings)) \
        if request.max_shift_rad > 0 else [0.0]
    tilt_az = [(0.0, 0.0)]
    for t in tilts[1:]:
        n_az = max(8, int(np.ceil(2 * np.pi * np.sin(t) / np.deg2rad(2.5))))
        tilt_az += [(t, a) for a in np.linspace(0, 2 * np.pi, n_az, endpoint=False)]
    rows, cols = request.projector.size_px
    sr, sc = request.projector.pixel_spacing_mm
    period = np.pi / 2 if abs(rows * sr - cols * sc) < 1e-6 else np.pi
    rolls = request.roll_rad + (np.linspace(0, period, 4, endpoint=False) if request.optimise_roll and
                                cone.kind == "rectangular" else np.zeros(1))
    ta = np.array(tilt_az)
    d_g, ta_g, r_g = np.meshgrid(dists, np.arange(len(ta)), rolls, indexing="ij")
    cand = make_candidates(request, d_g.ravel(), ta[ta_g.ravel(), 0], ta[ta_g.ravel(), 1], r_g.ravel())
    hands = evaluate_hands(request, cand, cone)
    ok_hands = np.all(hands - request.margin_mm >= 0, axis=1) if hands.shape[1] else np.ones(len(cand), bool)
    rejected = {f"hand_{h}": int(np.sum(hands[:, h] < request.margin_mm)) for h in range(hands.shape[1])}
    c = costs(request, cand)["total"]
    order = np.flatnonzero(ok_hands)[np.argsort(c[ok_hands], kind="stable")]
    chosen = None
    try:
        for start in range(0, len(order), 512):
            idx = order[start:start + 512]
            sub = cand.take(idx)
            ok, margins, _ = _hard_constraints(ws, sub)
            for k, v in _count_rejections(margins, ok).items():
                if not k.startswith("hand"):
                    rejected[k] = rejected.get(k, 0) + v
            for i in np.flatnonzero(ok):
                one = sub.take([i])
                if ws.reachable(one, search):
                    chosen = one
                    break
                rejected["unreachable"] = rejected.get("unreachable", 0) + 1
            if chosen is not None:
                break
    except Unreachable:  # the grid's budget is spent; the paper's search below may still find a pose
        chosen = None
    trace_ok = ok_hands.copy()
    try:
        paper, _, _ = _paper(ws)
    except (PlanningError, Unreachable):
        paper = None
    if chosen is None and paper is None:
        if rejected.get("unreachable"):
            raise Unreachable
        _, margins, _ = _hard_constraints(ws, cand.take(np.argsort(-hands.min(axis=1))[:64]
                                                        if hands.shape[1] else np.arange(min(64, len(cand)))))
        name, m = _worst_violation(margins)
        raise PlanningError(f"no pose within {np.degrees(request.max_shift_rad):.0f} deg and "
                            f"[{request.near_mm:g}, {request.far_mm:g}] mm satisfies {name} (short by {-m:.1f} mm "
                            "at best)")
    if chosen is None or (paper is not None and costs(request, paper)["total"][0] < costs(request, chosen)["total"][0]):
        chosen = paper
    chosen = _refine(ws, chosen, search)
    return chosen, "optimal", {"rejected": {k: v for k, v in rejected.items() if v}, "trace": [(cand, trace_ok)]}


def _refine(ws: PlanWorkspace, best: Candidates, search: ReachSearch) -> Candidates:
    """Continuous polish of (distance, tilt vector, roll) from the best grid point: SLSQP with the hand
    constraints, gradients by forward differences evaluated as one batch of 5 poses. The result is kept only if
    it stays feasible on every hard constraint and lowers the cost."""
    from scipy.optimize import minimize

    request = ws.request
    t0, a0 = float(best.tilt[0]), float(best.azimuth[0])
    x0 = np.array([best.distance[0], t0 * np.cos(a0), t0 * np.sin(a0), best.roll[0]])
    steps = np.array([1e-3, 1e-6, 1e-6, 1e-6])
    cache: dict = {}

    def build(xs):
        xs = np.atleast_2d(xs)
        tilt = np.minimum(np.hypot(xs[:, 1], xs[:, 2]), request.max_shift_rad)
        return make_candidates(request, np.clip(xs[:, 0], request.near_mm, request.far_mm), tilt,
                               np.arctan2(xs[:, 2], xs[:, 1]), xs[:, 3])

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            xs = np.vstack([x, x + np.diag(steps)])
            cand = build(xs)
            c = costs(request, cand)["total"]
            h = evaluate_hands(request, cand, ws.cone) - (request.margin_mm + _REFINE_SAFETY_MM) if request.hands \
                else np.zeros((5, 0))
            cache.clear()
            cache[key] = (c[0], (c[1:] - c[0]) / steps, h[0], ((h[1:] - h[0]) / steps[:, None]).T)
        return cache[key]

    cons = [{"type": "ineq", "fun": lambda x: request.max_shift_rad ** 2 - x[1] ** 2 - x[2] ** 2,
             "jac": lambda x: np.array([0.0, -2 * x[1], -2 * x[2], 0.0])}]
    if request.hands:
        cons.append({"type": "ineq", "fun": lambda x: evaluate(x)[2], "jac": lambda x: evaluate(x)[3]})
    bounds = [(request.near_mm, request.far_mm), (-request.max_shift_rad, request.max_shift_rad),
              (-request.max_shift_rad, request.max_shift_rad),
              (x0[3] - np.pi, x0[3] + np.pi) if request.optimise_roll else (x0[3], x0[3])]
    try:
        res = minimize(lambda x: evaluate(x)[:2], x0, jac=True, method="SLSQP", bounds=bounds, constraints=cons,
                       options={"maxiter": 30, "ftol": 1e-7})
    except (ValueError, np.linalg.LinAlgError):
        return best
    cand = build(res.x)
    ok, _, _ = _hard_constraints(ws, cand)
    better = costs(request, cand)["total"][0] < costs(request, best)["total"][0] - 1e-9
    try:
        if ok[0] and better and ws.reachable(cand, search):
            return cand
    except Unreachable:
        pass
    return best


def plan_view(request: PlanRequest, method: str = "optimal", cone: str = "rectangular") -> Plan:
    """Plan the source pose for ``request``.

    method : "optimal" (default: constrained optimisation, never worse than "paper") or "paper" (Algorithm 1).
    cone : "rectangular" (flat-panel detector edges) or "circular" (image intensifier).
    Raises :class:`PlanningError` naming the failed constraint and by how much when no pose satisfies them.

    The request is only read: what the call computes on the way lives in a :class:`PlanWorkspace` made here
    and dropped on return, so planning the same request again, or with another method first, gives the same plan.
    """
    if method not in METHODS:
        raise PlanningError(f"unknown planning method {method!r}; use one of {', '.join(METHODS)}")
    if cone not in CONE_SHAPES:
        raise PlanningError(f"unknown cone {cone!r}; use one of {', '.join(CONE_SHAPES)}")
    t0 = time.perf_counter()
    check_device_request(request)
    ws = PlanWorkspace(request, cone_shape(request.projector, cone))
    _check_hands_outside_patient(ws)
    try:
        chosen, mode, info = (_paper if method == "paper" else _optimal)(ws)
    except Unreachable:
        raise _unreachable_error(ws) from None
    ok, margins, clear = _hard_constraints(ws, chosen, exact=True)
    if not ok[0]:  # pragma: no cover - both methods only return feasible candidates
        raise AssertionError("planner returned an infeasible pose")
    c = {k: float(v[0]) for k, v in costs(request, chosen).items()}
    rot = chosen.rotation[0]
    tracker_from_source = make_transform(rot, chosen.source[0])
    if method == "optimal":  # name the optimum after the paper's mode it amounts to
        mode = "translation" if chosen.tilt[0] < 1e-6 else "rotation"
    trace = _trace_arrays(info["trace"])
    plan = Plan(
        source_pose=source_pose_from_transform(tracker_from_source),
        tracker_from_source=tracker_from_source,
        distance_mm=float(chosen.distance[0]),
        tilt_rad=float(chosen.tilt[0]),
        roll_rad=float(chosen.roll[0]),
        mode=mode,
        method=method,
        clearances_mm={k: float(v[0]) for k, v in clear.items() if np.isfinite(v[0])},
        cost=c,
        rejected=info["rejected"],
        projector=request.projector.with_pose(tracker_from_source),
        trace=trace,
        cone=cone,
        inputs=plan_inputs(request, method, cone),
    )
    attach_joints(plan, request)
    plan.time_s = time.perf_counter() - t0
    return plan


def _trace_arrays(trace) -> dict:
    if not trace:
        return {}
    cands = [c for c, _ in trace]
    return {
        "distance": np.concatenate([c.distance for c in cands]),
        "tilt": np.concatenate([c.tilt for c in cands]),
        "azimuth": np.concatenate([c.azimuth for c in cands]),
        "source": np.concatenate([c.source for c in cands]),
        "feasible": np.concatenate([ok for _, ok in trace]),
    }


def _hand_label(i: int, hand) -> str:
    """"hand 0" or "hand 0 (right hand)": the index, and the name only when it says more."""
    return f"hand {i}" if hand.name in ("hand", f"hand {i}") else f"hand {i} ({hand.name})"


def _check_hands_outside_patient(ws: PlanWorkspace) -> None:
    """A hand inside the patient or at the ROI centre is an error in the request, not a planning failure."""
    request = ws.request
    for i, hand in enumerate(request.hands):
        d_roi = np.linalg.norm(hand.samples() - request.roi_centre_mm, axis=1).min() - hand.radius_mm
        if d_roi < request.margin_mm:
            raise PlanningError(f"{_hand_label(i, hand)} is {max(d_roi, 0):.1f} mm from the ROI centre, inside "
                                f"the {request.margin_mm:g} mm margin: every beam through the ROI hits it; move the "
                                "hand away")
        if request.surface_points_mm is not None and request.surface_normals is not None:
            pts = hand.samples()
            d, j = ws.surface_tree.query(pts)
            outward = np.einsum("ij,ij->i", pts - request.surface_points_mm[j], request.surface_normals[j])
            if np.any(outward < -1.0):
                k = int(np.argmin(outward))
                raise PlanningError(f"{_hand_label(i, hand)} is {-outward[k]:.1f} mm inside the patient surface; "
                                    "check the hand position and the tracker_from_ct transform")
