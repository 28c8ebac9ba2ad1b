"""Guidance to a planned C-arm pose: from the live tracker frame, per joint the remaining move (sign and unit),
in order (base first), with tolerances per joint and for the final source pose, and a done state.

Safety rule: a state shows a pose only when it comes from the newest tracker frame and that frame is at most
``max_age_s`` old; otherwise (no frame, a stale or future frame, a frame older than one already shown, a C-arm
body missing, an inconsistent reading) the state is ``stopped`` with the reason, and it carries no pose, no joint
values and no moves. Nothing from an earlier frame is ever shown as current.

Retargeting: once the base joints are inside their tolerance, the arm targets are recomputed by fixed-base IK
from the *measured* base to the planned source pose (the base is never placed exactly; without this its residual
error, up to the base tolerance plus the yaw error times the arm's reach, would land in the final pose). The
recomputation is latched and repeated only when the measured base moves by more than the retarget hysteresis.

Fine alignment (optional, ``fine=``): after the coarse alignment, the pose shown is the mean of still frames (the
newest frame's timestamp and index; only frames captured after the operator's last move), judged against finer
tolerances per direction of the pose error (:mod:`carmnav.guidance._fine`); status "hold" while it fills.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from carmnav.geometry import invert
from carmnav.guidance._target import GuidanceTarget

__all__ = ["Tolerances", "JointMove", "GuidanceState", "Guide", "BASE_FIRST_ORDER"]

BASE_FIRST_ORDER = (0, 1, 2, 3, 4, 5, 6, 7)
"""The default move order: base x, y, yaw (the paper's order: the base first), then the arm in chain order. The
collision-free order (issue 12, item 2) plugs in through :class:`Guide`'s ``order``."""

_RETARGET_MM, _RETARGET_RAD = 1.0, np.radians(0.1)


@dataclass(frozen=True)
class Tolerances:
    """How close is close enough: base translation (mm) and yaw (deg), arm prismatic joints (mm) and revolute
    joints (deg), and the final source pose: focal-spot position (mm) and central-beam direction (deg)."""

    base_mm: float = 5.0
    base_yaw_deg: float = 0.5
    arm_mm: float = 2.0
    arm_deg: float = 0.25
    source_mm: float = 5.0
    beam_deg: float = 0.5

    def per_joint(self) -> np.ndarray:
        """(8,) tolerance of each joint in code units (mm, rad)."""
        return np.array([self.base_mm, self.base_mm, np.radians(self.base_yaw_deg), self.arm_mm,
                         np.radians(self.arm_deg), self.arm_mm, np.radians(self.arm_deg), np.radians(self.arm_deg)])


@dataclass(frozen=True)
class JointMove:
    """One joint's remaining move at the user's edge: ``remaining`` = target - reading in ``unit`` (mm or deg),
    ``tolerance`` in the same unit, ``within`` when |remaining| <= tolerance."""

    joint: str
    remaining: float
    unit: str
    tolerance: float
    within: bool

    def text(self, fine: bool = False) -> str:
        """"joint +remaining unit" (fine: 2 decimals for mm, 3 for deg)."""
        d = (3 if self.unit == "deg" else 2) if fine else 1
        return f"{self.joint} {self.remaining:+.{d}f} {self.unit}"


@dataclass(frozen=True)
class GuidanceState:
    """What the display shows after one update.

    status : "move" (the next move is ``next_move``), "done", "check" (every joint inside its tolerance but the
        source pose is not: the model or the calibration disagrees) or "stopped" (no usable tracking; ``message``
        says why).
    now_s : when the state was made; timestamp_s, age_s, frame_index : capture time, age and index of the frame
        the pose comes from (None when stopped).
    q : (8,) joint reading shown (mm, rad) or None; target_q : (8,) targets in force (mm, rad).
    moves : every joint's remaining move, in the move order; next_move : the first not within tolerance.
    source_error_mm, beam_error_deg : measured source pose against the plan (None when stopped).
    update_s : how long the update took (s).
    tracker_from_source : (4, 4) the measured source pose shown (None when stopped).
    phase : "coarse" or "fine" (the fine-alignment phase of :class:`carmnav.guidance.FineAlignment`: the pose shown
        is the mean of ``frames_averaged`` still frames, its timestamp and index the newest one's; status "hold"
        while the average fills: stand still, no next move, the newest frame's own reading shown).
    fine_met : on a fine "done", whether the fine tolerances were met (False: the fine phase ran out of time),
        else None.
    """

    status: str
    message: str
    now_s: float
    timestamp_s: float | None
    age_s: float | None
    frame_index: int | None
    q: np.ndarray | None
    target_q: np.ndarray
    moves: tuple[JointMove, ...]
    next_move: JointMove | None
    source_error_mm: float | None
    beam_error_deg: float | None
    update_s: float = 0.0
    tracker_from_source: np.ndarray | None = None
    phase: str = "coarse"
    frames_averaged: int = 1
    fine_met: bool | None = None

    @property
    def shows_pose(self) -> bool:
        return self.q is not None


class Guide:
    """The guidance loop's state: ``update(frame, now_s)`` per tracker frame.

    target : :class:`GuidanceTarget`; device : the :class:`carmnav.kinematics.Device` it is for.
    tolerances : :class:`Tolerances`; max_age_s : the oldest frame shown as current (s).
    order : joint indices in the order to move them (default :data:`BASE_FIRST_ORDER`).
    bodies : the C-arm's marker layout (:class:`carmnav.tracking.CarmBodies`, default the simulated one).
    retarget : recompute the arm targets from the measured base once the base is in tolerance (module docstring).
    fine : :class:`carmnav.guidance.FineAlignment` or None: after the coarse alignment is done, a fine phase on
        the averaged reading with finer tolerances (:mod:`carmnav.guidance._fine`); None: done after the coarse one.
    """

    def __init__(self, target: GuidanceTarget, device, tolerances: Tolerances | None = None, max_age_s: float = 0.2,
                 order=BASE_FIRST_ORDER, bodies=None, retarget: bool = True, fine=None):
        from carmnav.guidance._target import GuidanceError
        from carmnav.kinematics import JOINT_KEYS

        if target.device and target.device != device.name:
            raise GuidanceError(f"the plan is for device {target.device!r}, not {device.name!r}")
        if not (np.isfinite(max_age_s) and max_age_s > 0):
            raise GuidanceError(f"max_age_s must be > 0, got {max_age_s}")
        if sorted(order) != list(range(8)):
            raise GuidanceError(f"order must list each of the 8 joints once, got {list(order)}")
        self.target = target
        self.device = device
        self.tolerances = Tolerances() if tolerances is None else tolerances
        self.tol = self.tolerances.per_joint()
        self.max_age_s = float(max_age_s)
        self.order = tuple(int(i) for i in order)
        from carmnav.tracking import default_carm_bodies

        self.bodies = default_carm_bodies() if bodies is None else bodies
        self.retarget = retarget
        self.target_q = target.q.copy()
        self._keys = JOINT_KEYS
        self._base_from_tracker = invert(target.tracker_from_base)
        bs = self._base_from_tracker @ target.tracker_from_source
        self._p_base, self._b_base = bs[:3, 3].copy(), bs[:3, 2].copy()
        self._latched_base: np.ndarray | None = None
        self._last_q: np.ndarray | None = None
        self._last_shown_t = -np.inf
        self.fine = fine
        self.phase = "coarse"
        self._window: list = []
        self._moved_t = -np.inf
        self._fine_tol: np.ndarray | None = None
        self._fine_start_t = -np.inf

    def moved(self, now_s: float) -> None:
        """The operator ended a move and let go at ``now_s`` (s): the fine phase's average restarts with frames
        captured from then on."""
        self._window = []
        self._moved_t = float(now_s)

    def _collect(self, frame) -> None:
        """Add the newest frame to the still window (once per frame index), restarting it on motion."""
        if frame.timestamp_s < self._moved_t - 1e-9 or any(f.index == frame.index for f in self._window):
            return
        w = [f for f in self._window if f.timestamp_s >= frame.timestamp_s - self.fine.max_span_s]
        if w and frame.markers:
            keys = set(frame.markers)
            for k in keys:
                ps = [f.markers[k] for f in w if k in f.markers]
                if ps and np.linalg.norm(np.asarray(frame.markers[k]) - np.mean(ps, axis=0)) > self.fine.gate_mm:
                    w = []  # the C-arm moved: only this frame is still
                    break
        w.append(frame)
        self._window = w[-int(self.fine.frames):]

    def _retarget_from(self, q) -> None:
        """Fine phase: the arm targets by fixed-base IK from this (averaged) base reading, every time."""
        from carmnav.kinematics import ik_beam

        cur = np.clip(np.concatenate([q[:3], self.target_q[3:]]), self.device.lower, self.device.upper)
        r = ik_beam(self.device, self._p_base, self._b_base, base="fixed", current=cur)
        self._latched_base = q[:3].copy()
        if r.reachable:
            self.target_q = np.concatenate([self.target.q[:3], r.q[3:]])

    def _stopped(self, now_s, message, t0) -> GuidanceState:
        return GuidanceState("stopped", message, now_s, None, None, None, None, self.target_q.copy(), (), None, None,
                             None, time.perf_counter() - t0)

    def _maybe_retarget(self, q) -> None:
        from carmnav.kinematics import ik_beam

        base_ok = np.all(np.abs(q[:3] - self.target.q[:3]) <= self.tol[:3])
        if not (self.retarget and base_ok):
            if not base_ok:
                self._latched_base = None
                self.target_q = self.target.q.copy()
            return
        lb = self._latched_base
        if lb is not None and np.all(np.abs(q[:2] - lb[:2]) <= _RETARGET_MM) and abs(q[2] - lb[2]) <= _RETARGET_RAD:
            return
        cur = np.clip(np.concatenate([q[:3], self.target_q[3:]]), self.device.lower, self.device.upper)
        r = ik_beam(self.device, self._p_base, self._b_base, base="fixed", current=cur)
        self._latched_base = q[:3].copy()
        if r.reachable:
            self.target_q = np.concatenate([q[:3], r.q[3:]])
            self.target_q[:3] = self.target.q[:3]
        else:
            self.target_q = self.target.q.copy()

    def update(self, frame, now_s: float) -> GuidanceState:
        """One guidance update from the newest tracker frame (:class:`carmnav.tracking.TrackerFrame` or None) at
        time ``now_s`` (s, the frame's clock)."""
        from carmnav.tracking import read_carm

        t0 = time.perf_counter()
        if frame is None:
            return self._stopped(now_s, "STOP: no tracking data", t0)
        age = now_s - frame.timestamp_s
        if age > self.max_age_s:
            return self._stopped(now_s, f"STOP: tracking is stale (newest frame {1000 * age:.0f} ms old, limit "
                                 f"{1000 * self.max_age_s:.0f} ms)", t0)
        if age < -1e-6:
            return self._stopped(now_s, f"STOP: the tracker frame is {-1000 * age:.0f} ms in the future: check the "
                                 "tracker clock", t0)
        if frame.timestamp_s < self._last_shown_t:
            return self._stopped(now_s, "STOP: the tracker sent a frame older than one already shown", t0)
        reading = read_carm(frame, self.device, self.target.tracker_from_base, self.bodies, self._last_q)
        if not reading.complete:
            if reading.tracker_from_cart is None and reading.tracker_from_source is None:
                msg = "STOP: the tracker sees no C-arm body (" + "; ".join(reading.problems) + ")"
            else:
                msg = "STOP: " + "; ".join(reading.problems)
            return self._stopped(now_s, msg, t0)
        q = reading.q
        self._last_q = q.copy()
        self._last_shown_t = frame.timestamp_s
        ts = self.target.tracker_from_source
        if self.phase == "fine" and not np.all(np.abs(q[:3] - self.target.q[:3]) <= self.tol[:3]):
            self.phase, self._window, self._latched_base = "coarse", [], None  # the cart moved: start again
        if self.phase == "fine":
            return self._fine_update(frame, reading, now_s, age, t0)
        self._maybe_retarget(q)
        rem = self.target_q - q
        moves, nxt = self._moves(rem, self.tol)
        ms = reading.tracker_from_source
        e_mm = float(np.linalg.norm(ms[:3, 3] - ts[:3, 3]))
        e_deg = float(np.degrees(np.arccos(np.clip(ms[:3, 2] @ ts[:3, 2], -1.0, 1.0))))
        pose_ok = e_mm <= self.tolerances.source_mm and e_deg <= self.tolerances.beam_deg
        if nxt is not None:
            status, msg = "move", f"move {nxt.text()}"
        elif pose_ok and self.fine is not None:
            from carmnav.guidance._fine import fine_joint_tolerances

            self.phase, self._window, self._moved_t = "fine", [], frame.timestamp_s
            self._fine_start_t = frame.timestamp_s
            self._fine_tol = fine_joint_tolerances(self.device, np.concatenate([q[:3], self.target_q[3:]]),
                                                   self.fine, self.tol[:3])
            return self._fine_update(frame, reading, now_s, age, t0)
        elif pose_ok:
            status, msg = "done", f"DONE: source within {e_mm:.1f} mm and {e_deg:.2f} deg of the plan"
        else:
            status, msg = "check", (f"CHECK: every joint is within tolerance but the source is {e_mm:.1f} mm / "
                                    f"{e_deg:.2f} deg off the plan: check the calibration and the device profile")
        return GuidanceState(status, msg, now_s, frame.timestamp_s, age, frame.index, q.copy(), self.target_q.copy(),
                             moves, nxt, e_mm, e_deg, time.perf_counter() - t0, ms.copy())

    def _moves(self, rem, tol):
        from carmnav.kinematics import IS_ANGLE, JOINT_UNITS

        user = np.where(IS_ANGLE, np.degrees(rem), rem)
        tol_user = np.where(IS_ANGLE, np.degrees(tol), tol)
        within = np.abs(rem) <= tol
        moves = tuple(JointMove(self._keys[i], float(user[i]), JOINT_UNITS[i], float(tol_user[i]), bool(within[i]))
                      for i in self.order)
        return moves, next((m for m in moves if not m.within), None)

    def _fine_update(self, frame, reading, now_s, age, t0) -> GuidanceState:
        """The fine phase: the reading averaged over the still window, the fine tolerances (module docstring of
        :mod:`carmnav.guidance._fine`)."""
        from carmnav.guidance._fine import average_frames, pose_components
        from carmnav.tracking import read_carm

        fine = self.fine
        self._collect(frame)
        k = len(self._window)
        full = k >= int(fine.frames)
        avg, n = reading, 1  # while the average fills, the newest frame's reading is shown
        if full and k > 1:
            avg = read_carm(average_frames(self._window), self.device, self.target.tracker_from_base, self.bodies,
                            reading.q)
            n = k
            if not avg.complete:
                avg, n, full = reading, 1, False
        q, ms = avg.q, avg.tracker_from_source
        if full:
            self._retarget_from(q)
        rem = self.target_q - q
        moves, nxt = self._moves(rem, self._fine_tol)
        d6 = pose_components(ms, self.target.tracker_from_source)
        e_mm = float(np.linalg.norm(d6[:3]))
        e_deg = float(np.degrees(np.hypot(d6[3], d6[4])))
        met = fine.met(d6)
        w = np.degrees(d6[3:])
        errs = (f"focal spot {d6[0]:+.2f} / {d6[1]:+.2f} / {d6[2]:+.2f} mm (x / y / beam), tilt {w[0]:+.3f} / "
                f"{w[1]:+.3f} deg, roll {w[2]:+.2f} deg")
        fine_met = None
        if not full:
            status, nxt = "hold", None
            msg = f"HOLD STILL: fine alignment, averaging {k} of {int(fine.frames)} frames"
        elif (nxt is not None or not met) and frame.timestamp_s - self._fine_start_t > fine.max_s:
            status, nxt, fine_met = "done", None, False
            msg = f"DONE (fine alignment stopped after {fine.max_s:.0f} s, tolerances not met): {errs}"
        elif nxt is not None or not met:
            # sub-millimetre moves: the worst arm joint first (remaining over its tolerance), not the path order
            arm = [m for m in moves if self._keys.index(m.joint) >= 3]
            nxt = max(arm, key=lambda m: abs(m.remaining) / max(m.tolerance, 1e-12))
            status, msg = "move", f"fine: move {nxt.text(fine=True)}"
        else:
            status, fine_met, msg = "done", True, f"DONE (fine, {n} frames averaged): {errs}"
        return GuidanceState(status, msg, now_s, frame.timestamp_s, age, frame.index, q.copy(), self.target_q.copy(),
                             moves, nxt, e_mm, e_deg, time.perf_counter() - t0, ms.copy(), "fine", n, fine_met)
