"""Settings 2 and 3 of the paper's positioning experiment (section 5.3): IK guidance of the simulated C-arm.

- ``"fixed"`` (setting 2): the cart stays where it was wheeled in; the arm targets are the fixed-base IK from the
  TRACKED base (the first frame's cart reading) to the planned source pose. When that IK has no solution within
  the joint limits the plan is out of reach from there: reported ``unreachable``, no exposure.
- ``"mobile"`` (setting 3): the plan's 8-DoF joint targets, base first, from wherever the cart starts.

Both run the closed loop (:class:`carmnav.tracking.SimulatedTracker` with noise, dropouts and latency ->
:class:`carmnav.guidance.Guide` -> :class:`carmnav.guidance.SimulatedOperator`) in the joint order of
:func:`carmnav.motion.plan_order` (collision-free along the path at its margin), then take the X-ray at the TRUE
reached configuration. An image below the acceptance threshold is one more exposure: guidance goes on with its
tolerances halved (the surgeon asks for a finer alignment), up to ``max_exposures``.

With ``fine`` (what :func:`carmnav.sim.run_experiment` passes, derived from the room's CC sensitivity) guidance
ends with its fine-alignment phase (:class:`carmnav.guidance.FineAlignment`), and the floating image is rendered
at the reference re-planned at the TRACKED base (setting 2: from the first reading; setting 3: from the base as read
when guidance ends): the planned focal spot and beam, the roll the five arm joints give. Each run records its error
budget (:func:`carmnav.sim.error_chain`).
"""

from __future__ import annotations

import json

import numpy as np

__all__ = ["guided_positioning", "fixed_base_reachable", "GUIDED_MAX_EXPOSURES", "TRACKER_SETTINGS"]

GUIDED_MAX_EXPOSURES = 3
"""Exposures a guided run may take before it is counted as failed."""
TRACKER_SETTINGS = dict(rate_hz=30.0, noise_mm=0.25, latency_s=0.03, dropout=0.05, dropout_burst=8)
"""The simulated tracker of the experiment (as the demo's guidance stage): 30 Hz, 0.25 mm marker noise, 30 ms
latency, bursts of 8 lost frames with probability 0.05."""


_FIRST_READING_S = 10.0  # a fixed-base run whose cart is not read within this (s) is reported unreachable


def _fixed_target(room, plan, tracker, q_start):
    """The fixed-base target from the tracked base (and the time it was read, s), or None when the plan is out of
    reach from there or the tracker gives no complete reading within ``_FIRST_READING_S``."""
    from carmnav.guidance import GuidanceTarget
    from carmnav.kinematics import ik_beam
    from carmnav.tracking import read_carm

    dev = room.device
    t_plan = np.asarray(plan["tracker_from_source"], dtype=float)
    base_from_source = np.linalg.inv(room.tracker_from_base) @ t_plan
    t, reading = 0.0, None
    while reading is None or not reading.complete:  # the first complete reading of the cart and the source
        t += 1.0 / tracker.rate_hz
        if t > _FIRST_READING_S:
            return None, t
        frame = tracker.latest(t)
        reading = None if frame is None else read_carm(frame, dev, room.tracker_from_base)
    q_base = reading.q[:3]
    cur = np.clip(np.concatenate([q_base, q_start[3:]]), dev.lower, dev.upper)
    r = ik_beam(dev, base_from_source[:3, 3], base_from_source[:3, 2], base="fixed", current=cur)
    if not r.reachable:
        return None, t
    q = np.concatenate([q_base, r.q[3:]])
    # the reference re-planned at the tracked base: the planned focal spot and beam (so the beam still passes
    # through the ROI centre in the planned direction) with the roll the five arm joints give from there
    t_ref = room.tracker_from_source(q)
    return GuidanceTarget(q, "fixed", room.tracker_from_base, t_ref, dev.name, True), t


def fixed_base_reachable(room, plan: dict, q_start) -> bool:
    """Whether fixed-base IK reaches the planned source pose with the cart at the true base joints of q_start
    (8,) (what setting 2 would find from there, without tracking noise)."""
    from carmnav.kinematics import ik_beam

    dev = room.device
    b_s = np.linalg.inv(room.tracker_from_base) @ np.asarray(plan["tracker_from_source"], dtype=float)
    cur = np.clip(np.asarray(q_start, dtype=float), dev.lower, dev.upper)
    return bool(ik_beam(dev, b_s[:3, 3], b_s[:3, 2], base="fixed", current=cur).reachable)


def _subsampled(times, path, every_s: float = 0.5) -> dict:
    """The trajectory every ``every_s`` s (and its last pose): {"t_s": [...], "q": [[8 joints], ...]} (mm, rad)."""
    t = np.asarray(times, dtype=float)
    keep = np.flatnonzero(np.diff(np.floor(t / every_s), prepend=-1) > 0).tolist()
    if keep[-1] != len(t) - 1:
        keep.append(len(t) - 1)
    return {"t_s": [float(t[i]) for i in keep], "q": [np.asarray(path[i], float).tolist() for i in keep]}


def guided_positioning(room, plan: dict, base: str, q_start, floating, accept_cc: float, *, seed: int = 0,
                       max_exposures: int = GUIDED_MAX_EXPOSURES, steps: int = 4000,
                       tracker_from_ct_registered=None, fine: dict | None = None, replan: bool = False) -> dict:
    """One guided positioning run from the true start joints q_start (8,) (mm, rad; base frame 0 at
    ``room.tracker_from_base``, which must be the plan's).

    plan : as :func:`carmnav.planning.read_plan` gives it; base : "fixed" (setting 2) or "mobile" (setting 3);
    floating : the planned image (:func:`carmnav.sim.floating_image`); accept_cc : the acceptance threshold.
    tracker_from_ct_registered : (4, 4) the registration's CT pose; given, a fixed-base run compares its X-rays
        with the floating image at the pose ITS targets reach (forward kinematics of the fixed-base IK from the
        tracked base): five arm joints meet the beam but not the plan's image roll, and the system knows the roll
        it will get, so that is the image it promises. Without it (or for "mobile"), ``floating`` is used.
    fine : None (guidance ends after its coarse tolerances) or the keyword arguments of
        :class:`carmnav.guidance.FineAlignment` (e.g. :func:`carmnav.sim.fine_from_sensitivity`'s): a final
        fine-alignment phase on the averaged reading.
    replan : (default False) with ``tracker_from_ct_registered``, a "mobile" run too compares its X-ray with the
        floating image re-planned at its TRACKED base: the plan's focal spot and beam, the roll the five arm joints
        give from the base as read when guidance ended. Off by default: eight joints reach the plan's own pose, the
        fine phase aligns the measured source pose to it, and the base as read carries the cart reading's noise
        into such a reference (in one run of the unloaded benchmark 2 mm off where the source truly ended, 0.25 mm
        from the plan: CC 0.752 against the re-planned image, 0.958 against the plan's). ``cc_vs_plan`` is the CC
        with the plan's image either way.
    Returns a JSON-able dict: status ("ok", "unreachable", "blocked": no collision-free order), reached
    (guidance said done), cc (of the last image), ccs, exposures, accepted, true source errors (against the plan;
    ``*_ref`` against the reference the floating image is rendered from), the error budget of the last guidance
    pass (:func:`carmnav.sim.error_chain`), the independent path verdict, simulated time (s), moves, and the joint
    order.
    """
    from carmnav.guidance import (
        FineAlignment,
        Guide,
        SimulatedOperator,
        Tolerances,
        simulate_guidance,
        target_from_plan,
    )
    from carmnav.motion import plan_order
    from carmnav.sim._budget import error_chain
    from carmnav.sim._errors import EXPOSURE_TIME_S, roll_error_deg, source_errors
    from carmnav.sim._imaging import image_cc, take_xray
    from carmnav.sim._path_check import check_executed_path
    from carmnav.tracking import SimulatedTracker

    dev = room.device
    q0 = np.asarray(q_start, dtype=float)
    if not np.allclose(np.asarray(plan["tracker_from_base"], float), room.tracker_from_base, atol=1e-6):
        from carmnav.errors import InputError

        raise InputError("the plan's tracker_from_base is not the room's: plan in this room")
    tracker = SimulatedTracker(dev, room.tracker_from_base, q0, seed=seed, **TRACKER_SETTINGS)
    out = {"base": base, "status": "ok", "reached": False, "accepted": False, "exposures": 0, "cc": None,
           "ccs": [], "source_error_mm": None, "beam_error_deg": None, "path": None, "simulated_s": 0.0,
           "moves": 0, "order": None, "reason": ""}
    if base == "fixed":
        target, t_read = _fixed_target(room, plan, tracker, q0)
        if target is None:
            out.update(status="unreachable", reason="the plan is out of reach of the arm from the tracked base (or "
                                                    "the tracker never read the cart)")
            return out
    else:
        target, t_read = target_from_plan(plan, "mobile", dev), 0.0
    t_ref = np.asarray(plan["tracker_from_source"], dtype=float)
    plan_floating = floating
    replan = bool(replan)
    if base == "fixed" and tracker_from_ct_registered is not None:
        from carmnav.sim._imaging import floating_image

        t_ref = target.tracker_from_source
        floating = floating_image(room, tracker_from_ct_registered, t_ref)
        out["floating_at"] = "fixed-base target"
        out["reference_roll_deg"] = roll_error_deg(t_ref, plan["tracker_from_source"])
    env = room.environment()
    order_plan = plan_order(dev, q0, target.q, env)
    if order_plan.order is None:
        out.update(status="blocked", reason=order_plan.reason)
        return out
    out["order"] = list(order_plan.order)
    operator = SimulatedOperator(dev, seed=seed + 1)
    tol = Tolerances()
    fine_k = None if fine is None else {k: v for k, v in fine.items() if k in FineAlignment.__dataclass_fields__}
    path, times, now, moves = [q0], [0.0], t_read, 0
    while out["exposures"] < max_exposures:
        guide = Guide(target, dev, tol, max_age_s=0.2, order=order_plan.order,
                      fine=None if fine_k is None else FineAlignment(**fine_k))
        if fine_k is not None:
            out.setdefault("fine_passes", []).append(json.loads(json.dumps(fine_k)))
        run = simulate_guidance(guide, tracker, operator, steps=steps, t0_s=now)
        dt = 1.0 / tracker.rate_hz
        times += [now + (i + 1) * dt for i in range(len(run.q_true))]
        now += run.time_s
        path += run.q_true
        moves = operator.moves_made
        out["reached"] = bool(run.done)
        q_true = tracker.true_joints(now)
        shown = [st for st in run.states if st.shows_pose]
        if shown and base == "mobile" and replan and tracker_from_ct_registered is not None:
            from carmnav.sim._imaging import floating_image

            st = shown[-1]  # guidance's goal from the base as read: the pose the system knows it will reach
            t_ref = room.tracker_from_source(np.concatenate([st.q[:3], st.target_q[3:]]))
            floating = floating_image(room, tracker_from_ct_registered, t_ref)
            out["floating_at"] = "mobile goal at the tracked base"
            out["reference_roll_deg"] = roll_error_deg(t_ref, plan["tracker_from_source"])
        if shown:
            out["budget"] = error_chain(room, t_ref, tracker_from_ct_registered, shown[-1],
                                        tracker.true_joints(shown[-1].timestamp_s), q_true)
            out["fine_phase"] = shown[-1].phase == "fine"
            if fine_k is not None:
                out["fine_met"] = bool(shown[-1].fine_met)
        img = take_xray(room, q_true, seed=seed + 100 + out["exposures"])
        cc = image_cc(img, floating)
        out.setdefault("ccs_vs_plan", []).append(image_cc(img, plan_floating))
        out["exposures"] += 1
        out["ccs"].append(cc)
        now += EXPOSURE_TIME_S
        if cc >= accept_cc:
            out["accepted"] = True
            break
        tol = Tolerances(**{k: v / 2 for k, v in vars(tol).items()})
        if fine_k is not None:  # a finer fine phase too: half the tolerances, four times the frames
            fine_k = {**fine_k, "shift_mm": [v / 2 for v in fine_k["shift_mm"]],
                      "tilt_deg": [v / 2 for v in fine_k["tilt_deg"]],
                      "frames": min(4 * int(fine_k.get("frames", 30)), 300)}
            if fine_k.get("roll_deg") is not None:
                fine_k["roll_deg"] = fine_k["roll_deg"] / 2
        q_now = tracker.true_joints(now)
        order_plan = plan_order(dev, q_now, target.q, env)
        if order_plan.order is None:
            out.update(status="blocked", reason="finer alignment: " + order_plan.reason)
            break
    q_true = tracker.true_joints(now)
    t_true = room.tracker_from_source(q_true)
    e_mm, e_deg = source_errors(t_true, plan["tracker_from_source"])
    r_mm, r_deg = source_errors(t_true, t_ref)
    out.update(cc=out["ccs"][-1], cc_vs_plan=out["ccs_vs_plan"][-1], source_error_mm=e_mm, beam_error_deg=e_deg,
               roll_error_deg=roll_error_deg(t_true, plan["tracker_from_source"]), source_error_ref_mm=r_mm,
               beam_error_ref_deg=r_deg, roll_error_ref_deg=roll_error_deg(t_true, t_ref), simulated_s=float(now),
               moves=moves,
               q_final=q_true.tolist(), path=check_executed_path(room, np.array(path)).to_dict(),
               trajectory=_subsampled(times, path))
    return out
