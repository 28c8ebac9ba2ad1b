"""Demo stage: plan the AP view of the ROI (``ctx.roi``, L3 by default) with the surgeon's hand near the beam, on
the Arcadis Varic model."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DEFAULT_ROI, DemoContext, StageResult
from carmnav.demo._room import default_room, demo_base_pose
from carmnav.report import Section, image_panel

NAME = "planning"
ROI = DEFAULT_ROI  # the default label; a run aims at ctx.roi


def _environment(ph, room, t_base, table, hand):
    """The C-arm's obstacles for the path check (the table, the skin where the phantom truly lies, the hand), or
    None without python-fcl (the ``motion`` extra): then the plan checks the goal pose only."""
    try:
        from carmnav.motion import Environment, hand_obstacle, mesh_obstacle, table_obstacle

        mesh = ph.skin_mesh()
        return Environment(t_base, [table_obstacle(table), mesh_obstacle("skin", mesh.vertices, mesh.faces,
                                                                         room.tracker_from_ct),
                                    hand_obstacle(hand, 0)])
    except ImportError:
        return None


def run(ctx: DemoContext) -> StageResult:
    from carmnav.ct import roi
    from carmnav.drr import render
    from carmnav.geometry import apply
    from carmnav.kinematics import load_device
    from carmnav.planning import (
        Hand,
        Table,
        plan_figure,
        plan_uncertainty,
        plan_view,
        request_for_roi,
        surface_from_mesh,
        write_plan,
    )

    ph = ctx.state["phantom"]
    roi_name = ctx.roi  # the label to image
    room = default_room(ph)
    # The planner works with the registered CT pose when registration ran, else with the true one.
    t_ct = ctx.state.get("tracker_from_ct", room.tracker_from_ct)
    device = load_device("arcadis-varic")
    t_base = demo_base_pose()
    pts, nrm = surface_from_mesh(ph.skin_mesh(), room.tracker_from_ct)
    centre = roi(ph.labels, roi_name).centre_ct
    c_tr = apply(t_ct, centre)
    # the surgeon's hand and forearm above the back, reaching towards the ROI
    hand = Hand(c_tr + [40, 90, 135], c_tr + [200, 300, 215], radius_mm=40, name="right hand")
    table = Table(room.table_min_mm, room.table_max_mm)
    common = dict(hands=[hand], surface_points_mm=pts, surface_normals=nrm, table=table, near_mm=300.0,
                  far_mm=450.0, device=device, tracker_from_base=t_base, current_q=device.home,
                  environment=_environment(ph, room, t_base, table, hand))
    req = request_for_roi(ph.labels, roi_name, t_ct, device.projector(np.eye(4)), view="ap", **common)
    # the Arcadis Varic images through a round image intensifier: a circular cone. The first call compiles the
    # kinematics kernels (numba JIT): it is timed on its own and the plans shown are the warm calls after it.
    cold_s = plan_view(req, method="optimal", cone="circular").time_s
    plans = {m: plan_view(req, method=m, cone="circular") for m in ("paper", "optimal")}
    best = plans["optimal"]
    unc = None
    calibrated = bool(ctx.state.get("tracker_from_ct_cov_calibrated", False))
    if "tracker_from_ct_cov" in ctx.state:
        # The registration covariance goes in as registration reported it. Until it is calibrated on validation
        # cases (registration's covariance_calibrated flag), the predicted spread is labelled uncalibrated.
        unc = plan_uncertainty(best, t_ct, centre, cov_ct=np.asarray(ctx.state["tracker_from_ct_cov"]),
                               cov_source=np.diag([1e-6] * 3 + [0.25] * 3),
                               roi_normal_ct=roi(ph.labels, roi_name).axes_ct[:, 1])
        unc["calibrated"] = calibrated
    out = ctx.out_dir / "planning"
    inputs = {"roi": roi_name, "view": "ap", "image_up": "superior"}
    write_plan(out / "plan.json", best, unc, inputs=inputs)
    write_plan(out / "plan_paper.json", plans["paper"], inputs=inputs)
    proj = best.projector.downsampled(4 if ctx.quick else 2)
    from carmnav.planning._clearance import field_mask

    preview = np.where(field_mask(proj, "circular"), render(ph.volume, room.tracker_from_ct, proj), 0.0)
    results = {
        "roi": roi_name,
        "roi_centre_tracker_mm": c_tr.tolist(),  # where the plan aims: the ROI centre at the planner's CT pose
        "plan_file": "planning/plan.json",
        "first_call_time_s": cold_s,
        **{m: {"mode": p.mode, "distance_mm": p.distance_mm, "tilt_deg": float(np.degrees(p.tilt_rad)),
               "cost": p.cost["total"], "hand_clearance_mm": p.clearances_mm["hand_0"], "time_s": p.time_s,
               "fixed_base_reachable": p.joints_fixed_base["reachable"],
               "mobile_base_reachable": p.joints_mobile_base["reachable"], "motion": p.motion}
          for m, p in plans.items()},
    }
    if unc is not None:
        results["uncertainty"] = {"roi_shift_px_95": unc["roi_shift_px_95"],
                                  "roi_shift_mm_at_roi_std": unc["roi_shift_mm_at_roi_std"].tolist(),
                                  "beam_angle_std_deg": unc.get("beam_angle_std_deg"),
                                  "calibrated": calibrated}
    moves = ", ".join(f"{m['joint']} {m['delta']:+.1f}" for m in best.joints_mobile_base["moves"])
    table = {f"{m}: mode": p.mode for m, p in plans.items()}
    for m, p in plans.items():
        table[f"{m}: distance (mm) / tilt (deg)"] = f"{p.distance_mm:.1f} / {np.degrees(p.tilt_rad):.2f}"
        table[f"{m}: cost"] = round(p.cost["total"], 4)
        table[f"{m}: hand clearance (mm)"] = round(p.clearances_mm["hand_0"], 1)
        table[f"{m}: time (ms, warm)"] = round(1000 * p.time_s, 1)
    table["first planning call, with JIT compilation (ms)"] = round(1000 * cold_s, 1)
    table["optimal: moves (mobile base, base first)"] = moves
    if best.motion is not None:
        m = best.motion
        table["optimal: collision-free path (mobile base, sampled every 10 mm of C-arm motion)"] = (
            f"{'clear' if m['clear'] else 'blocked'}: order {', '.join(m['order'] or [])}; closest "
            f"{m['closest']} {m['min_distance_mm']:.1f} mm (>= {m['guaranteed_mm']:.1f} mm between samples)")
    if unc is not None:
        label = "" if calibrated else " (uncalibrated: registration's covariance as reported)"
        table[f"predicted ROI shift, 95 % radius (px){label}"] = round(unc["roi_shift_px_95"], 2)
    section = Section(
        "Reference-pose planning",
        text=(f"AP view of {roi_name}: beam through its centre along its anatomical AP axis, source distance in [300, "
              "450] mm, head at the top of the image, the surgeon's hand and forearm (a 40 mm capsule) at least 20 mm "
              "outside the X-ray cone (circular: an image intensifier), the "
              "tube and detector housings clear of the skin and the table, reachable by the Arcadis Varic model "
              "along a base-first joint path that keeps every C-arm part 20 mm from the table, the skin and the "
              "hand (carmnav.motion, when python-fcl is installed). "
              "The paper's Algorithm 1 and the default constrained optimisation, side by side. Times are warm "
              "calls, after one first call that includes the JIT compilation of the kinematics (shown apart)."
              + ("" if unc is None or calibrated else " The predicted ROI shift propagates registration's "
                 "covariance as reported: it is uncalibrated (not yet checked against validation cases).")),
        tables=[("plans", table)],
        figures=[(f"{m} method: the plane of the hand and the beam (cone, candidates, chosen source)",
                  plan_figure(p, req, cone="circular")) for m, p in plans.items()]
        + [("Preview: the DRR the optimal plan will give", image_panel([("planned view", preview)]))],
    )
    ctx.state["plan"] = best
    return StageResult(section, results)
