"""Joint readings of the mobile C-arm from two tracked bodies: the cart (base joints) and the source housing
(the five arm joints, by inverse kinematics).

Why these two bodies: they are the marker sets the paper uses (a reference on the base, three markers on the
source housing) and the two that guidance needs (where the cart stands, where the focal spot is). The base
joints are read directly from the cart's pose in the base frame 0 (the floor frame of the plan's
``tracker_from_base``): ``base_from_cart = Tx(x) Ty(y) Rz(yaw)`` (plus the profile's joint zeros). The arm joints
follow from the measured ``base_from_source`` by the closed-form fixed-base IK of :mod:`carmnav.kinematics`
(``ik_pose``), whose branches (and the 2 pi turns of the angular joint, whose range exceeds a full turn) are
resolved by taking the one nearest the previous reading. The IK residual (the measured source pose against FK of
the reading) is kept: it is large when the markers, the calibration or the device model disagree. A body on every
link would read each joint directly, at the price of five more marker sets; the seam for it is
:func:`read_carm`'s ``bodies``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from carmnav.geometry import invert
from carmnav.tracking._bodies import BodyPose, RigidBody, fit_body, source_frame_from_markers
from carmnav.tracking._tracker import TrackerFrame

__all__ = ["CarmBodies", "CarmReading", "default_carm_bodies", "read_carm"]

_ANGULAR = 6
_TWO_PI = 2.0 * np.pi
# distance between IK branches: arm joints only (the base is read directly), 1 rad counted as 500 mm
_BRANCH_WEIGHTS = np.array([0.0, 0.0, 0.0, 1.0, 500.0, 1.0, 500.0, 500.0])


@dataclass(frozen=True, eq=False)
class CarmBodies:
    """The C-arm's tracked bodies.

    cart : :class:`RigidBody` whose body frame is the kinematic ``cart`` frame (markers on the cart, mm).
    source : :class:`RigidBody` whose body frame is the paper's housing frame (:func:`source_frame_from_markers`
        of its first three markers S1, S2, S3).
    source_from_housing : (4, 4) calibration: the housing frame in the source (focal spot) frame.
    max_ik_residual_mm : a reading whose source pose disagrees with FK of its joints by more than this is flagged.
    """

    cart: RigidBody
    source: RigidBody
    source_from_housing: np.ndarray
    max_ik_residual_mm: float = 5.0

    @cached_property
    def housing_from_source(self) -> np.ndarray:
        return invert(self.source_from_housing)


@lru_cache(maxsize=1)
def default_carm_bodies() -> CarmBodies:
    """The marker layout of the simulated C-arm: four markers on the cart's top (cart frame), four on the source
    housing's side, 160 mm off the beam (source frame: S1 behind, S2 in front of the focal spot along the beam, S3
    towards the detector rows, S4 a spare), mm."""
    p_cart = np.array([[-650.0, -220.0, 900.0], [-650.0, 220.0, 900.0], [-150.0, -200.0, 960.0],
                       [-250.0, 180.0, 1050.0]])
    p_src = np.array([[160.0, 0.0, -120.0], [160.0, 0.0, 60.0], [160.0, 110.0, -30.0], [160.0, -90.0, -80.0]])
    source_from_housing = source_frame_from_markers(*p_src[:3])
    p_housing = (p_src - source_from_housing[:3, 3]) @ source_from_housing[:3, :3]
    return CarmBodies(
        cart=RigidBody("cart", ("C1", "C2", "C3", "C4"), p_cart),
        source=RigidBody("source", ("S1", "S2", "S3", "S4"), p_housing),
        source_from_housing=source_from_housing,
    )


@dataclass(frozen=True)
class CarmReading:
    """The C-arm as read from one tracker frame.

    timestamp_s : capture time of the frame, s; index : its sequence number.
    q : (8,) joint readings (mm, rad); NaN for joints that could not be read (a body missing).
    tracker_from_cart, tracker_from_source : (4, 4) measured poses, or None when that body is missing.
    bodies : {name: :class:`BodyPose`} as fitted.
    ik_residual_mm, ik_residual_rad : measured source pose against FK of q (NaN when not read).
    problems : why the reading is incomplete or suspect (empty when complete and consistent).
    """

    timestamp_s: float
    index: int
    q: np.ndarray
    tracker_from_cart: np.ndarray | None
    tracker_from_source: np.ndarray | None
    bodies: dict
    ik_residual_mm: float
    ik_residual_rad: float
    problems: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        return not self.problems and bool(np.all(np.isfinite(self.q)))


def _body(frame: TrackerFrame, body: RigidBody) -> BodyPose:
    reported = frame.bodies.get(body.name)
    if reported is not None:
        return reported
    return fit_body(body, frame.markers, frame.timestamp_s)


def _nearest_branch(device, solutions, prev) -> np.ndarray | None:
    """The IK branch (angular joint also turned by +-2 pi where that stays in the limits) nearest ``prev``."""
    best, best_d = None, np.inf
    w = _BRANCH_WEIGHTS
    for s in solutions:
        for turn in (0.0, _TWO_PI, -_TWO_PI):
            q = s.q.copy()
            q[_ANGULAR] += turn
            if turn and not (device.lower[_ANGULAR] <= q[_ANGULAR] <= device.upper[_ANGULAR]):
                continue
            d = float(np.sum((w * (q - prev)) ** 2))
            if d < best_d:
                best, best_d = q, d
    return best


def read_carm(frame: TrackerFrame, device, tracker_from_base, bodies: CarmBodies | None = None,
              previous_q=None) -> CarmReading:
    """Joint readings of the C-arm from one tracker frame.

    device : :class:`carmnav.kinematics.Device`; tracker_from_base : (4, 4) pose of the base frame 0 (the plan's).
    bodies : the marker layout (default :func:`default_carm_bodies`).
    previous_q : (8,) the previous reading (mm, rad), to pick the IK branch nearest it (default: the home pose).
    """
    from carmnav.kinematics import ik_pose

    bodies = default_carm_bodies() if bodies is None else bodies
    prev = device.home if previous_q is None or not np.all(np.isfinite(previous_q)) else np.asarray(previous_q)
    cart, src = _body(frame, bodies.cart), _body(frame, bodies.source)
    q = np.full(8, np.nan)
    problems = []
    tb = np.asarray(tracker_from_base, dtype=float)
    base_from_tracker = np.eye(4)  # the rigid inverse (tracker_from_base was checked rigid when read)
    base_from_tracker[:3, :3] = tb[:3, :3].T
    base_from_tracker[:3, 3] = -tb[:3, :3].T @ tb[:3, 3]
    t_cart = t_src = None
    if cart.missing:
        problems.append(f"cart markers: {cart.reason}")
    else:
        t_cart = cart.tracker_from_body
        bc = base_from_tracker @ t_cart
        q[0] = bc[0, 3] - device.zeros[0]
        q[1] = bc[1, 3] - device.zeros[1]
        q[2] = np.arctan2(bc[1, 0], bc[0, 0]) - device.zeros[2]
        q[2] = (q[2] + np.pi) % _TWO_PI - np.pi
        outside = (q[:3] < device.lower[:3] - 1e-6) | (q[:3] > device.upper[:3] + 1e-6)
        if np.any(outside):
            problems.append("the cart stands outside the base joints' range of the device profile (check "
                            "tracker_from_base)")
        tilt = float(np.degrees(np.arccos(np.clip(bc[2, 2], -1.0, 1.0))))
        if abs(bc[2, 3]) > 10.0 or tilt > 1.0:
            problems.append(f"cart is {bc[2, 3]:.1f} mm off the floor plane and tilted {tilt:.2f} deg: check "
                            "tracker_from_base")
    if src.missing:
        problems.append(f"source markers: {src.reason}")
    else:
        t_src = src.tracker_from_body @ bodies.housing_from_source
    res_mm = res_rad = float("nan")
    if t_cart is not None and t_src is not None:
        cur = np.clip(np.concatenate([q[:3], prev[3:]]), device.lower, device.upper)
        r = ik_pose(device, base_from_tracker @ t_src, base="fixed", current=cur)
        sols = [s for s in r.solutions if s.within_limits]
        best_res = min((s.residual_rad for s in sols), default=np.inf)
        near = [s for s in sols if s.residual_rad <= best_res + 1e-3]
        qa = _nearest_branch(device, near, np.concatenate([q[:3], prev[3:]])) if near else None
        qa = r.q.copy() if qa is None else qa
        q[3:] = qa[3:]
        fk = tb @ device.fk(q)
        res_mm = float(np.linalg.norm(fk[:3, 3] - t_src[:3, 3]))
        res_rad = float(np.arccos(np.clip((np.trace(fk[:3, :3].T @ t_src[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
        if res_mm > bodies.max_ik_residual_mm:
            problems.append(f"the source pose disagrees with the C-arm model by {res_mm:.1f} mm (IK residual): "
                            "check the markers' calibration, tracker_from_base and the device profile")
    return CarmReading(frame.timestamp_s, frame.index, q, t_cart, t_src, {"cart": cart, "source": src}, res_mm,
                       res_rad, tuple(problems))


def tracker_from_cart_of(device, q, tracker_from_base) -> np.ndarray:
    """Ground truth of the cart body's frame: ``tracker_from_base @ base_from_cart(q)`` (4, 4)."""
    return np.asarray(tracker_from_base, dtype=float) @ device.frames(q)["cart"]

