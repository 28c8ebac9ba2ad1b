"""Inverse kinematics of the mobile C-arm: closed form with the base fixed (5 joints), and with the base moving
(8 joints: a cost-minimising search by default, the paper's CLIK on request). Every returned ``q`` is inside the
joint limits; when the target cannot be reached there, ``q`` is the closest in-limit configuration and the
residuals say how far it is.

Every flag and residual of a result (``reachable``, ``within_limits``, ``residual_mm``, ``residual_rad``) is
computed from the ``q`` returned, after its last change, with the tolerances of
:mod:`carmnav.kinematics._tolerances` (REACH_TOL_MM, REACH_TOL_RAD, LIMIT_TOL, CURRENT_TOL).

Targets are in the base frame (frame 0). A 5-DoF beam target is the source position (mm) and the central-beam
direction (normalised here; zero or non-finite directions are refused). A 6-DoF pose target is
``base_from_source`` (4x4), i.e. the beam plus the image roll.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from carmnav.errors import GeometryError, InputError
from carmnav.kinematics import _kernels as K
from carmnav.kinematics._profile import JOINT_NAMES, Device, _check_q, load_device
from carmnav.kinematics._tolerances import CURRENT_TOL, LIMIT_TOL, REACH_TOL_MM, REACH_TOL_RAD

__all__ = ["IKResult", "Solution", "Move", "ik_beam", "ik_pose", "REACH_TOL_MM", "REACH_TOL_RAD", "LIMIT_TOL",
           "CURRENT_TOL"]

_ORIENT_LENGTH_MM = 1000.0  # weight of orientation residuals (rad -> mm) in least squares and CLIK
_MOVE_EPS = 1e-9  # a joint whose value changes by less than this (mm or rad) is not listed as a move


@dataclass(slots=True)
class Solution:
    """One IK branch: joint readings q (8,), whether inside the limits (slack LIMIT_TOL), and the target
    residuals of this q (mm, rad)."""

    q: np.ndarray
    within_limits: bool
    residual_mm: float
    residual_rad: float


@dataclass(slots=True)
class Move:
    """One joint to move: name, from and to (mm or rad), delta = to - from."""

    joint: str
    start: float
    end: float
    delta: float


@dataclass(slots=True)
class IKResult:
    """Result of an IK call.

    q : (8,) joint readings (mm, rad), clipped into the limits.
    within_limits : q is inside the limits (slack LIMIT_TOL), judged on the q returned.
    reachable : q is within the limits and meets the target: residual_mm <= REACH_TOL_MM and
        residual_rad <= REACH_TOL_RAD.
    residual_mm, residual_rad : position and direction (5-DoF) or orientation (6-DoF) error of q, from FK of q.
    solutions : every branch found (closed form: all of them), with ``within_limits`` flags, best first.
    moves : joints that change from ``current`` to q, base joints first (the paper's order).
    """

    q: np.ndarray
    within_limits: bool
    reachable: bool
    residual_mm: float
    residual_rad: float
    solutions: list[Solution] = field(default_factory=list)
    moves: list[Move] = field(default_factory=list)
    base: str = "fixed"
    method: str = "closed-form"
    current: np.ndarray | None = None
    iterations: int = 0


def _check_point(p, name="source_position_mm") -> np.ndarray:
    try:
        p = np.asarray(p, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be 3 numbers (mm)") from None
    if not np.all(np.isfinite(p)):
        raise GeometryError(f"{name} contains NaN or infinite values: {p.tolist()}")
    return p


def _check_direction(d) -> np.ndarray:
    try:
        d = np.asarray(d, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise GeometryError("beam_direction must be 3 numbers") from None
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-9:
        raise GeometryError(f"beam_direction {d.tolist()} is zero or not finite; give the unit central-beam vector")
    return d / n


def _current(device: Device, current) -> np.ndarray:
    if current is None:
        return device.home.copy()
    q = _check_q(current)
    out = (q < device.lower - CURRENT_TOL) | (q > device.upper + CURRENT_TOL)
    if np.any(out):
        bad = [JOINT_NAMES[i] for i in np.flatnonzero(out)]
        raise InputError(f"current configuration is outside the joint limits of {device.name} ({', '.join(bad)})")
    return np.clip(q, device.lower, device.upper)


def _moves(q, cur) -> list[Move]:
    ql, cl = q.tolist(), cur.tolist()
    return [Move(JOINT_NAMES[i], cl[i], ql[i], ql[i] - cl[i]) for i in range(8) if abs(ql[i] - cl[i]) > _MOVE_EPS]


_NO_ROTATION = np.eye(3)


def _errors(device, q, p, b, r_des):
    """(position error mm, angle error rad) of q: the beam angle (5-DoF) or the rotation angle (6-DoF)."""
    if r_des is None:
        return K.target_errors(q, device.params, p, b, _NO_ROTATION, False)
    return K.target_errors(q, device.params, p, b, r_des, True)


def _final(device, q, p, b, r_des):
    """The configuration to return and what is true of it: (q clipped into the limits, within_limits, residual_mm,
    residual_rad, reachable), every value computed from that clipped q."""
    full = r_des is not None
    q, within, ep, ea = K.finish(np.asarray(q, dtype=float), device.params, device.lower, device.upper, LIMIT_TOL, p,
                                 b, r_des if full else _NO_ROTATION, full)
    return q, within, ep, ea, bool(within and ep <= REACH_TOL_MM and ea <= REACH_TOL_RAD)


def _closest(device, p, b, r_des, seeds, free) -> np.ndarray:
    """In-limit configuration minimising |p - p_target|^2 + (L |b - b_target|)^2 (5-DoF; for a pose the chordal
    rotation distance |R - R_target|_F / sqrt 2), L = 1000 mm, by bounded least squares over the ``free`` joints
    from several seeds."""
    lo, hi = device.lower[free], device.upper[free]
    ok = hi > lo
    idx = np.flatnonzero(free)[ok]

    def resid(x, q0):
        q = q0.copy()
        q[idx] = x
        t = K.fk_single(q, device.params)
        e_o = (t[:3, 2] - b) if r_des is None else (t[:3, :3] - r_des).ravel() / np.sqrt(2.0)
        return np.concatenate([t[:3, 3] - p, _ORIENT_LENGTH_MM * e_o])

    best, best_cost = None, np.inf
    for s in seeds:
        if not np.all(np.isfinite(s)):
            continue
        q0 = np.clip(np.asarray(s, dtype=float), device.lower, device.upper)
        x0 = np.clip(q0[idx], device.lower[idx] + 1e-12, device.upper[idx] - 1e-12)
        r = least_squares(resid, x0, bounds=(device.lower[idx], device.upper[idx]), args=(q0,), xtol=1e-12,
                          ftol=1e-12, gtol=1e-12, max_nfev=400)
        if r.cost < best_cost:
            q = q0.copy()
            q[idx] = r.x
            best, best_cost = q, r.cost
    return np.clip(best, device.lower, device.upper)


def _roll_error(device, qs, r_des) -> np.ndarray:
    """Rotation error (rad) of each branch qs (M, 8) against r_des (the roll a fixed base cannot always meet)."""
    zero = np.zeros(3)
    return np.array([_errors(device, q, zero, zero, r_des)[1] for q in qs])


def _fixed(device, p, b, r_des, cur) -> IKResult:
    qs, pe, ae = K.beam_ik_fixed(p, b, cur[:3].copy(), device.params, device.lower, device.upper, float(cur[6]),
                                 REACH_TOL_MM, REACH_TOL_RAD)
    if r_des is not None and len(qs):
        ae = _roll_error(device, qs, r_des)
    within, order = K.rank_solutions(qs, ae, cur, device.lower, device.upper, REACH_TOL_RAD, LIMIT_TOL)
    sols = [Solution(qs[i], bool(within[i]), float(pe[i]), float(ae[i])) for i in order]
    good = [s for s in sols if s.within_limits]
    if good:
        best = good[0] if r_des is None else min(good, key=lambda s: (s.residual_rad > REACH_TOL_RAD,
                                                                       s.residual_rad))
        q = best.q
    else:
        free = np.array([False, False, False, True, True, True, True, True])
        seeds = [s.q for s in sols] + [cur, device.home]
        seeds = [np.concatenate([cur[:3], s[3:]]) for s in seeds]
        q = _closest(device, p, b, r_des, seeds, free)
    q, within, ep, ea, reachable = _final(device, q, p, b, r_des)
    return IKResult(q=q, within_limits=within, reachable=reachable, residual_mm=ep, residual_rad=ea,
                    solutions=sols, moves=_moves(q, cur), base="fixed", method="closed-form", current=cur)


def _decompose(r):
    """Branches (phi, sigma) of R = Rz(phi) Rx(th7) Ry(th8), phi = base yaw + swivel (model)."""
    s7 = float(np.clip(r[2, 1], -1.0, 1.0))
    c7a = np.sqrt(max(0.0, 1.0 - s7 * s7))
    out = []
    if c7a < 1e-9:
        return out
    for c7 in (c7a, -c7a):
        phi = np.arctan2(-r[0, 1] / c7, r[1, 1] / c7)
        c8 = r[2, 2] / c7
        out.append((phi, 1.0 if c8 >= 0 else -1.0))
    return out


def _mobile(device, p, b, r_des, cur, method, seed, keep_out, weights, n_phi=32, n_th3=4,
            clik_iterations=60, k_null=0.5) -> IKResult:
    w = np.array([1.0, 1.0, 1000.0, 1.0]) if weights is None else np.asarray(weights, dtype=float)
    ko = np.zeros((0, 4)) if keep_out is None else np.asarray(keep_out, dtype=float).reshape(-1, 4)
    phi_cur = cur[2] + cur[4] + device.params[10] + device.params[12]
    branches = _decompose(r_des) if r_des is not None else []
    if branches:
        phis = np.array([ph for ph, _ in branches])
        sig = np.array([sg for _, sg in branches])
        free = False
    else:
        grid = np.concatenate([np.linspace(-np.pi, np.pi, n_phi, endpoint=False), [phi_cur]])
        phis = np.repeat(grid, 2)
        sig = np.tile([1.0, -1.0], grid.size)
        free = True
    q, cost = K.mobile_search(p, b, phis, sig, free, device.params, device.lower, device.upper, cur, w, ko, n_th3)
    if not np.isfinite(cost):  # nothing on the coarse grid: a fine one before calling the target unreachable
        if free:
            grid = np.concatenate([np.linspace(-np.pi, np.pi, 12 * n_phi, endpoint=False), [phi_cur]])
            phis, sig = np.repeat(grid, 2), np.tile([1.0, -1.0], grid.size)
        q, cost = K.mobile_search(p, b, phis, sig, free, device.params, device.lower, device.upper, cur, w, ko,
                                  12 * n_th3)
    found = np.isfinite(cost)
    iterations = 0
    used = "search"
    if method == "clik" or (found and r_des is not None and _errors(device, q, p, b, r_des)[1] > REACH_TOL_RAD):
        q0 = q if (found and seed == "default") else cur
        r = np.eye(3) if r_des is None else np.ascontiguousarray(r_des)
        q, iterations, _, _ = K.clik(q0.copy(), p, b, r, r_des is not None, device.params, device.lower,
                                     device.upper, k_null, clik_iterations, 0.05, 0.02, _ORIENT_LENGTH_MM)
        used = "clik"
    q, within, ep, ea, reachable = _final(device, q, p, b, r_des)
    if not reachable and (not found or used == "clik"):
        # closest in-limit configuration over all 8 joints, seeded from what we have
        qc, wc, epc, eac, rc = _final(device, _closest(device, p, b, r_des, [q, cur, device.home], np.ones(8, bool)),
                                      p, b, r_des)
        if epc + _ORIENT_LENGTH_MM * eac < ep + _ORIENT_LENGTH_MM * ea:
            q, within, ep, ea, reachable = qc, wc, epc, eac, rc
    sol = Solution(q.copy(), within, ep, ea)
    return IKResult(q=q, within_limits=within, reachable=reachable, residual_mm=ep, residual_rad=ea,
                    solutions=[sol], moves=_moves(q, cur), base="mobile", method=used, current=cur,
                    iterations=int(iterations))


def _dispatch(device, p, b, r_des, base, current, method, seed, keep_out, weights):
    device = load_device(device)
    cur = _current(device, current)
    if base not in ("fixed", "mobile"):
        raise InputError(f"base must be 'fixed' or 'mobile', got {base!r}")
    if method not in ("default", "clik"):
        raise InputError(f"method must be 'default' or 'clik', got {method!r}")
    if seed not in ("default", "current"):
        raise InputError(f"seed must be 'default' or 'current', got {seed!r}")
    if base == "fixed":
        return _fixed(device, p, b, r_des, cur)
    return _mobile(device, p, b, r_des, cur, method, seed, keep_out, weights)


def ik_beam(device, source_position_base, beam_direction_base, *, base: str = "fixed", current=None,
            method: str = "default", seed: str = "default", keep_out=None, weights=None) -> IKResult:
    """IK for a 5-DoF beam target: the source at ``source_position_base`` (3,) mm and the central beam along
    ``beam_direction_base`` (3,), both in the base frame; the image roll is free.

    base : "fixed" (closed form over lift, swivel, horizontal, angular, orbital; base joints stay at ``current``)
        or "mobile" (all 8 joints).
    current : (8,) joint readings now (default: the home pose); moves are reported from it.
    method : "default" (closed form / cost-minimising search) or "clik" (the paper's CLIK, base mobile only),
        seeded from the default solution unless ``seed="current"``.
    keep_out : (K, 4) rectangles [x_min, x_max, y_min, y_max] (mm, base frame) the base origin must avoid.
    weights : [w_limits, w_base, base_length_mm, w_yaw] of the mobile cost (default [1, 1, 1000, 1]).
    """
    device = load_device(device)
    p = np.asarray(source_position_base, dtype=np.float64)
    b = np.asarray(beam_direction_base, dtype=np.float64)
    cur = device.home if current is None else np.asarray(current, dtype=np.float64)
    if p.shape == (3,) and b.shape == (3,) and cur.shape == (8,):
        code, bn, cur_in = K.check_inputs(p, b, cur, device.lower, device.upper, CURRENT_TOL)
        if code == 0:  # fast path: all inputs valid (current clipped onto the limits, as _current does)
            if base == "fixed" and method in ("default", "clik") and seed in ("default", "current"):
                return _fixed(device, p, bn, None, cur_in)
            return _dispatch(device, p, bn, None, base, cur, method, seed, keep_out, weights)
    p = _check_point(source_position_base)
    b = _check_direction(beam_direction_base)
    return _dispatch(device, p, b, None, base, current, method, seed, keep_out, weights)


def ik_pose(device, base_from_source, *, base: str = "fixed", current=None, method: str = "default",
            seed: str = "default", keep_out=None, weights=None) -> IKResult:
    """IK for a 6-DoF pose target ``base_from_source`` (4x4, rigid): the beam and the image roll. With the base
    fixed the five arm joints meet a pose only on a 5-dimensional subset; every beam branch is returned with its
    roll error as ``residual_rad``, and ``reachable`` is true when one inside the limits has (almost) none."""
    from carmnav.geometry import check_rigid

    try:
        t = check_rigid(np.asarray(base_from_source, dtype=float), "base_from_source")
    except (TypeError, ValueError) as e:
        raise GeometryError(str(e)) from None
    p = t[:3, 3].copy()
    b = t[:3, 2] / np.linalg.norm(t[:3, 2])
    r = np.ascontiguousarray(t[:3, :3])
    return _dispatch(device, p, b, r, base, current, method, seed, keep_out, weights)
