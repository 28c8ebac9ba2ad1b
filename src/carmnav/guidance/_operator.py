"""A simulated operator who executes the displayed moves, and the closed loop tracker -> guide -> operator.

The operator (seeded) reads the state; on "move" they take the shown next move and drive that one joint towards
``reading + remaining * gain`` (gain ~ N(1, ``gain_sd``) and an absolute error ~ N(0, ``error_mm`` / ``error_deg``)),
at a joint speed, so the tracker sees the motion; after each move they wait ``settle_s`` for the display to catch
up. On "stopped" they halt at once and wait (the safe state); on "done", "check" or "hold" they stand still.

Fine moves (a state of the fine-alignment phase, ``state.phase == "fine"``) are small nudges of the housing by
hand: their landing error is the operator's fine RESOLUTION, ``fine_travel_mm`` (default
:data:`FINE_TRAVEL_MM` = 0.2 mm, 1 sd) of travel of the focal spot, so per joint it is 0.2 mm for the lift and
the horizontal arm and 0.2 mm / lever for an angle (the lever: how far the focal spot moves per radian of that
joint, the norm of its Jacobian column; e.g. 0.008 deg for the swivel at 1.4 m, 0.02 deg for the orbital at
0.6 m). At the end of every move the operator lets go and confirms it (:meth:`Guide.moved`, the display's OK),
so the fine phase averages only frames captured after the move.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.guidance._guide import GuidanceState, Guide

__all__ = ["SimulatedOperator", "GuidanceRun", "simulate_guidance", "FINE_TRAVEL_MM"]

FINE_TRAVEL_MM = 0.2
"""Landing error (1 sd) of a fine move, as travel of the focal spot (mm): a nudge of the housing by hand."""

# joint speeds of a person moving a mobile C-arm (mm/s, rad/s), in joint order
_SPEEDS = np.array([250.0, 250.0, np.radians(15.0), 60.0, np.radians(10.0), 60.0, np.radians(20.0), np.radians(20.0)])


class SimulatedOperator:
    """Executes displayed moves with a seeded error model (module docstring). ``device`` gives the limits."""

    def __init__(self, device, seed: int = 0, gain_sd: float = 0.05, error_mm: float = 0.5, error_deg: float = 0.1,
                 settle_s: float = 0.3, speeds=_SPEEDS, fine_travel_mm: float = FINE_TRAVEL_MM):
        from carmnav.kinematics import IS_ANGLE

        self.device = device
        self.rng = np.random.default_rng(seed)
        self.gain_sd, self.settle_s = float(gain_sd), float(settle_s)
        self.error = np.where(IS_ANGLE, np.radians(error_deg), error_mm)
        self.fine_travel_mm = float(fine_travel_mm)
        self.finished_at: float | None = None  # when the last move ended (the operator's confirmation), s
        self.speeds = np.asarray(speeds, dtype=float)
        self._joint: int | None = None
        self._goal = 0.0
        self._wait_until = -np.inf
        self.moves_made = 0

    def fine_resolution(self, q, j: int) -> float:
        """The landing error (1 sd, mm or rad) of a fine move of joint j at joints q (8,): ``fine_travel_mm`` of
        focal-spot travel divided by the joint's lever (mm per unit joint motion, its Jacobian column's norm)."""
        lever = float(np.linalg.norm(self.device.jacobian(np.asarray(q, float))[:3, j]))
        return self.fine_travel_mm / max(lever, 1e-9)

    def act(self, state: GuidanceState, q_true: np.ndarray, now_s: float, dt_s: float) -> np.ndarray:
        """The true joints (8,) after ``dt_s`` seconds of the operator's action on ``state`` (mm, rad)."""
        from carmnav.kinematics import JOINT_KEYS

        q = q_true.copy()
        if state.status == "stopped":
            self._joint = None  # halt: never move on without tracking
            self._wait_until = now_s + self.settle_s
            return q
        if self._joint is None:
            if state.status != "move" or now_s < self._wait_until:
                return q
            j = JOINT_KEYS.index(state.next_move.joint)
            rem = state.target_q[j] - state.q[j]
            err = self.fine_resolution(q, j) if getattr(state, "phase", "coarse") == "fine" else self.error[j]
            goal = q[j] + rem * self.rng.normal(1.0, self.gain_sd) + self.rng.normal(0.0, err)
            self._joint, self._goal = j, float(np.clip(goal, self.device.lower[j], self.device.upper[j]))
            self.moves_made += 1
        j = self._joint
        step = self.speeds[j] * dt_s
        d = self._goal - q[j]
        if abs(d) <= step:
            q[j] = self._goal
            self._joint = None
            self._wait_until = now_s + self.settle_s
            self.finished_at = now_s
        else:
            q[j] += np.sign(d) * step
        return q


@dataclass
class GuidanceRun:
    """A closed-loop run: every displayed state, the true joints at each step, and the outcome."""

    states: list = field(default_factory=list)
    q_true: list = field(default_factory=list)
    done: bool = False
    steps: int = 0
    time_s: float = 0.0
    moves: int = 0


def simulate_guidance(guide: Guide, tracker, operator: SimulatedOperator | None, steps: int, dt_s: float | None = None,
                      t0_s: float = 0.0, stop_when_done: bool = True) -> GuidanceRun:
    """Run the loop ``steps`` times on a simulated clock (no sleeping): now += dt_s (default one tracker frame);
    state = guide.update(tracker.latest(now), now); the operator acts; the new true joints go to the tracker."""
    dt = (1.0 / tracker.rate_hz) if dt_s is None else float(dt_s)
    run = GuidanceRun()
    now = t0_s
    for k in range(int(steps)):
        now = t0_s + (k + 1) * dt
        state = guide.update(tracker.latest(now), now)
        q = tracker.true_joints(now)
        run.states.append(state)
        run.q_true.append(q)
        run.steps = k + 1
        if state.status == "done":
            run.done = True
            if stop_when_done:
                break
        if operator is not None:
            operator.finished_at = None
            q_new = operator.act(state, q, now, dt)
            if not np.array_equal(q_new, q):
                tracker.set_joints(q_new, now)
            if operator.finished_at is not None:
                guide.moved(now)
    run.time_s = now - t0_s
    run.moves = 0 if operator is None else operator.moves_made
    return run
