"""Collision-free joint motion: distance of the posed C-arm to the obstacles, a sampled check of a one-joint-at-a-
time path, and the search for a joint order that keeps the base first and reaches the goal clear.

Joints q (8,) in mm and rad (``carmnav.kinematics.JOINT_NAMES``); distances mm; everything in the tracker frame.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError

__all__ = ["Contact", "PoseClearance", "PathCheck", "OrderPlan", "pose_clearance", "check_path", "plan_order",
           "BASE_JOINTS", "ARM_JOINTS", "BASE_FIRST_ORDER"]

BASE_JOINTS = (0, 1, 2)
"""base x, y, yaw: moved first (the paper's order)."""
ARM_JOINTS = (3, 4, 5, 6, 7)
"""lift, swivel, horizontal, angular, orbital."""
BASE_FIRST_ORDER = BASE_JOINTS + ARM_JOINTS
"""The default order, as :data:`carmnav.guidance.BASE_FIRST_ORDER`."""


@dataclass(frozen=True)
class Contact:
    """The closest pair at one pose: C-arm part, obstacle, distance (mm; 0 when touching or overlapping)."""

    part: str
    obstacle: str
    distance_mm: float


@dataclass(frozen=True)
class PoseClearance:
    """The C-arm's clearance at joints q: the closest :class:`Contact` (None without obstacles) and every pair's
    distance, ``{(part, obstacle): mm}`` (a pair not queried holds its bounding-box gap, a lower bound:
    :func:`pose_clearance`)."""

    q: np.ndarray
    closest: Contact | None
    pairs: dict

    @property
    def distance_mm(self) -> float:
        """The smallest part-to-obstacle distance (mm), inf without obstacles."""
        return np.inf if self.closest is None else self.closest.distance_mm


@dataclass(frozen=True)
class PathCheck:
    """The sampled check of a path (:func:`check_path`).

    clear : True when every sampled pose keeps ``margin_mm``. order : the joint order moved.
    joint : index of the joint moving at the first pose closer than the margin (None when clear);
    q : (8,) that pose (mm, rad); fraction : how far along that joint's move (0..1); contact : its closest pair.
    n_samples : poses checked; min_distance_mm : the smallest distance over all of them, at ``min_contact``;
    step_mm : no point of the C-arm moves further than this between consecutive samples, so along the whole path
    the clearance is at least ``min_distance_mm - step_mm / 2`` (``guaranteed_mm``).
    """

    clear: bool
    order: tuple
    margin_mm: float
    joint: int | None
    q: np.ndarray | None
    fraction: float | None
    contact: Contact | None
    n_samples: int
    min_distance_mm: float
    min_contact: Contact | None
    step_mm: float

    @property
    def guaranteed_mm(self) -> float:
        """A lower bound (mm) on the clearance between samples too (:class:`PathCheck`)."""
        return self.min_distance_mm - self.step_mm / 2

    def message(self) -> str:
        """One plain line: clear, or which joint, where and which bodies."""
        from carmnav.kinematics import JOINT_NAMES

        if self.clear and not np.isfinite(self.min_distance_mm):
            return f"clear: {self.n_samples} poses, no obstacles"
        if self.clear:
            return (f"clear: {self.n_samples} poses, closest {self.min_distance_mm:.0f} mm"
                    + (f" ({self.min_contact.part} to {self.min_contact.obstacle})" if self.min_contact else ""))
        c = self.contact
        return (f"collision moving {JOINT_NAMES[self.joint]} ({100 * self.fraction:.0f} % of its move): "
                f"{c.part} to {c.obstacle} {c.distance_mm:.0f} mm < margin {self.margin_mm:g} mm")


@dataclass(frozen=True)
class OrderPlan:
    """The result of :func:`plan_order`: ``order`` (joint indices, base first) with its clear :class:`PathCheck`,
    or ``order = None`` and ``reason`` saying why no order reaches the goal; ``tried``: orders checked."""

    order: tuple | None
    check: PathCheck | None
    reason: str
    tried: int


def _posed(device, env, q):
    fr = device.frames(q)
    return [(name, env.tracker_from_base @ fr[frame], v, bvh) for name, frame, v, bvh in env.carm_links(device)]


def pose_clearance(device, q, environment, max_mm: float = np.inf, all_pairs: bool = False) -> PoseClearance:
    """Distances (mm) of the checked C-arm parts at joints ``q`` (8,) (mm, rad) to the obstacles of
    ``environment`` (:class:`carmnav.motion.Environment`), by python-fcl; 0 where they touch, overlap or a part
    lies inside a closed obstacle. Pairs are queried nearest bounding box first; a pair whose box gap exceeds the
    smallest distance found so far (or ``max_mm``) is not queried and keeps that gap, a lower bound, in ``pairs``.
    ``closest`` is exact unless every pair is further than ``max_mm`` (then it holds the smallest box gap).
    ``all_pairs``: query every pair (every value in ``pairs`` exact)."""
    from carmnav.geometry import apply
    from carmnav.motion._bodies import _fcl

    fcl = _fcl()
    q = np.asarray(q, dtype=float).reshape(8)
    cand = []
    for name, t, v, bvh in _posed(device, environment, q):
        p = apply(t, v)
        plo, phi = p.min(axis=0), p.max(axis=0)
        for ob in environment.obstacles:
            gap = float(np.linalg.norm(np.maximum(np.maximum(ob.lo_mm - phi, plo - ob.hi_mm), 0.0)))
            cand.append((gap, name, t, p, bvh, ob))
    cand.sort(key=lambda c: c[0])
    pairs, best, objs = {}, None, {}
    req = fcl.DistanceRequest()
    for gap, name, t, p, bvh, ob in cand:
        if not all_pairs and (gap > max_mm or (best is not None and gap > best.distance_mm)):
            pairs[(name, ob.name)] = gap
            continue
        if name not in objs:
            objs[name] = fcl.CollisionObject(bvh, fcl.Transform(t[:3, :3], t[:3, 3]))
        d = max(float(fcl.distance(objs[name], ob.collision_object(), req, fcl.DistanceResult())), 0.0)
        if d > 0 and ob.inside is not None and bool(ob.inside(p[:1])[0]):
            d = 0.0
        pairs[(name, ob.name)] = d
        if best is None or d < best.distance_mm:
            best = Contact(name, ob.name, d)
    if best is None and cand:
        gap, name, _, _, _, ob = cand[0]
        best = Contact(name, ob.name, gap)
    return PoseClearance(q, best, pairs)


def _check_q(device, q, what):
    q = np.array(q, dtype=float)
    if q.shape != (8,) or not np.all(np.isfinite(q)):
        raise InputError(f"{what} joints must be 8 finite numbers (mm, rad), got {np.ravel(q).tolist()}")
    if not device.within_limits(q):
        raise InputError(f"{what} joints are outside the {device.name} limits")
    return q


def _check_order(order):
    order = tuple(int(i) for i in order)
    if sorted(order) != list(range(8)):
        raise InputError(f"order must be a permutation of the 8 joint indices 0..7, got {list(order)}")
    return order


def _vertex_rate(device, env, q, joint) -> float:
    """The largest speed (mm per mm or per rad) of any C-arm vertex when ``joint`` alone moves from q; constant
    along a one-joint move (the moving links turn about or slide along a fixed axis)."""
    from carmnav.geometry import apply

    eps = 1e-4
    q2 = q.copy()
    q2[joint] += eps
    a, b = _posed(device, env, q), _posed(device, env, q2)
    return max(float(np.max(np.linalg.norm(apply(t2, v) - apply(t1, v), axis=1)))
               for (_, t1, v, _), (_, t2, _, _) in zip(a, b, strict=True)) / eps


def _segment(device, env, q, joint, goal, margin, step_mm, stop_at_first=True):
    """Samples of joint ``joint`` moving from q[joint] to goal (others fixed): (list of (fraction, q, clearance),
    first colliding index or None)."""
    delta = goal - q[joint]
    if delta == 0:
        return [], None
    n = max(1, int(np.ceil(_vertex_rate(device, env, q, joint) * abs(delta) / step_mm)))
    out, hit = [], None
    for k in range(1, n + 1):
        f = k / n
        qk = q.copy()
        qk[joint] = q[joint] + f * delta
        c = pose_clearance(device, qk, env)
        out.append((f, qk, c))
        if hit is None and c.distance_mm < margin:
            hit = len(out) - 1
            if stop_at_first:
                break
    return out, hit


def check_path(device, q_start, q_goal, order, environment, margin_mm: float = 20.0, step: float = 10.0
               ) -> PathCheck:
    """Check moving ``device`` from ``q_start`` to ``q_goal`` (8,) (mm, rad) one joint at a time in ``order``
    (joint indices, e.g. :data:`BASE_FIRST_ORDER`) among the obstacles of ``environment``.

    Every joint move is sampled so that no point of the C-arm moves more than ``step`` mm between samples; each
    sampled pose (the start included, the goal last) must keep ``margin_mm`` from every obstacle. Returns a
    :class:`PathCheck` with the first pose closer than the margin (joint, configuration, bodies, distance), or
    clear. Raises InputError on bad joints, order, margin or step.
    """
    q = _check_q(device, q_start, "start")
    goal = _check_q(device, q_goal, "goal")
    order = _check_order(order)
    if not (np.isfinite(margin_mm) and margin_mm >= 0):
        raise InputError(f"margin_mm must be >= 0, got {margin_mm}")
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step must be > 0 mm, got {step}")
    margin, n = float(margin_mm), 1
    c0 = pose_clearance(device, q, environment)
    best = (c0.distance_mm, c0.closest)

    def result(joint, qk, f, contact):
        return PathCheck(contact is None, order, margin, joint, qk, f, contact, n, best[0], best[1], float(step))

    if c0.distance_mm < margin:
        return result(order[0], q, 0.0, c0.closest)
    for j in order:
        samples, hit = _segment(device, environment, q, j, goal[j], margin, step)
        n += len(samples)
        for _, _, c in samples:
            if c.distance_mm < best[0]:
                best = (c.distance_mm, c.closest)
        if hit is not None:
            f, qk, c = samples[hit]
            return result(j, qk, f, c.closest)
        q = q.copy()
        q[j] = goal[j]
    return result(None, None, None, None)


def plan_order(device, q_start, q_goal, environment, margin_mm: float = 20.0, step: float = 10.0,
               base_order=BASE_JOINTS) -> OrderPlan:
    """A collision-free joint order from ``q_start`` to ``q_goal`` (8,) (mm, rad): the base joints first in
    ``base_order``, then the arm joints, trying :data:`BASE_FIRST_ORDER` first and then the other permutations of
    the arm joints (lexicographic), each checked by :func:`check_path`. Only joints that move matter, and a joint
    move's check depends only on which joints moved before it, so each distinct move is sampled once.

    Returns an :class:`OrderPlan`: the first clear order, or ``order = None`` with the reason (the start or the
    goal pose itself too close, the base moves colliding, or every arm order blocked, with the blocking moves).
    """
    from carmnav.kinematics import JOINT_NAMES

    q0 = _check_q(device, q_start, "start")
    goal = _check_q(device, q_goal, "goal")
    base_order = tuple(int(i) for i in base_order)
    if sorted(base_order) != list(BASE_JOINTS):
        raise InputError(f"base_order must order the base joints 0, 1, 2, got {list(base_order)}")
    margin = float(margin_mm)
    for what, q in (("start", q0), ("goal", goal)):
        c = pose_clearance(device, q, environment)
        if c.distance_mm < margin:
            k = c.closest
            return OrderPlan(None, None, f"the {what} pose itself is too close: {k.part} to {k.obstacle} "
                                         f"{k.distance_mm:.0f} mm < margin {margin:g} mm", 0)
    moving = [j for j in ARM_JOINTS if goal[j] != q0[j]]
    cache, blocked, tried = {}, {}, 0
    qb = q0.copy()
    qb[list(base_order)] = goal[list(base_order)]

    def seg_ok(done: frozenset, j: int) -> bool:
        key = (done, j)
        if key not in cache:
            q = qb.copy()
            q[list(done)] = goal[list(done)]
            samples, hit = _segment(device, environment, q, j, goal[j], margin, step)
            cache[key] = hit is None
            if hit is not None:
                c = samples[hit][2].closest
                blocked[(JOINT_NAMES[j], c.part, c.obstacle)] = blocked.get((JOINT_NAMES[j], c.part, c.obstacle),
                                                                            0) + 1
        return cache[key]

    base_check = check_path(device, q0, qb, base_order + ARM_JOINTS, environment, margin, step)
    if not base_check.clear:
        return OrderPlan(None, base_check, f"the base moves collide: {base_check.message()}", 0)
    seen = set()
    for perm in itertools.permutations(ARM_JOINTS):
        seq = tuple(j for j in perm if j in moving)
        if seq in seen:
            continue
        seen.add(seq)
        tried += 1
        done, ok = frozenset(), True
        for j in seq:
            if not seg_ok(done, j):
                ok = False
                break
            done = done | {j}
        if ok:
            order = base_order + perm
            check = check_path(device, q0, goal, order, environment, margin, step)
            return OrderPlan(order, check, "clear" if check.clear else check.message(), tried)
    why = "; ".join(f"{j} sweeps {p} into {o}" for (j, p, o) in sorted(blocked))
    return OrderPlan(None, None, f"no base-first order reaches the goal clear of {margin:g} mm ({tried} arm orders "
                                 f"tried): {why}", tried)
