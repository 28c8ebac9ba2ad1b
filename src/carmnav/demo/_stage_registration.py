"""Demo stage: register the subject's CT (the phantom's or a user's) into the tracker frame from a simulated
biplane pair (AP + lateral).

View names are those of :mod:`carmnav.planning` (``view_direction("ap")``: source anterior, beam anterior to
posterior; ``"lateral"``), as :data:`VIEW_NAMES` gives them for the two exposures."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DEFAULT_ROI, DemoContext, StageResult
from carmnav.report import Section, image_panel

NAME = "registration"
ROI = DEFAULT_ROI  # the default label; a run aims at ctx.roi
# The appearance model's surface pose is used as the start only when it lies this close (ROI centre mm, rotation
# deg) to the rough pre-registration: two independent initial estimates that disagree more mean one failed (on a
# real CT the quick 6-view sweep may triangulate too few markers and fall back to a global surface match).
SURFACE_AGREEMENT = (50.0, 10.0)
VIEW_NAMES = ("AP", "lateral")  # carm_view lao 0 (source anterior, beam -y) and 90: planning's "ap" and "lateral"


def run(ctx: DemoContext) -> StageResult:
    from carmnav.ct import roi
    from carmnav.demo._room import default_room
    from carmnav.drr import render
    from carmnav.geometry import apply, rotation_angle
    from carmnav.registration import carm_view, mtre, overlay_image, perturb, prepared_volume, register, simulate_views

    ph = ctx.state["phantom"]
    roi_name = ctx.roi  # the label the views centre on and mTRE is measured over
    room = default_room(ph)
    truth = room.tracker_from_ct
    r = roi(ph.labels, roi_name)
    lab = ph.labels
    target_ct = apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of(roi_name))[::5])
    centre_tr = apply(truth, r.centre_ct)
    size, px = ((128, 128), 1.6) if ctx.quick else ((256, 256), 0.8)
    # Views set up in the CT frame (AP and lateral of the patient), then placed in the tracker by the true pose.
    projectors = []
    for lao in (0.0, 90.0):
        p_ct = carm_view(r.centre_ct, lao_deg=lao, size_px=size, pixel_spacing_mm=(px, px))
        projectors.append(p_ct.with_pose(truth @ p_ct.tracker_from_source))
    vol = prepared_volume(ph.volume)
    xrays = simulate_views(ph.volume, truth, projectors, seed=ctx.seed + 1)
    # The start: the appearance model's surface-to-CT pose when that stage ran and it agrees with the rough
    # pre-registration (as from skin markers, 9 mm / 4.5 deg off) within SURFACE_AGREEMENT; else the latter.
    offset = np.r_[np.deg2rad([2.0, -3.0, 2.5]), 6.0, -4.0, 5.0]
    pre = perturb(truth, offset, centre_tr)
    init, start = pre, "a rough pre-registration (9 mm / 4.5 deg off the truth)"
    surface_start = ctx.state.get("tracker_from_ct_surface")
    rejected = None
    if surface_start is not None:
        surf = np.asarray(surface_start, dtype=float)
        d_mm = float(np.linalg.norm(apply(surf, r.centre_ct) - apply(pre, r.centre_ct)))
        d_deg = float(np.degrees(rotation_angle(surf @ np.linalg.inv(pre))))
        if d_mm <= SURFACE_AGREEMENT[0] and d_deg <= SURFACE_AGREEMENT[1]:
            init, start = surf, "the appearance model's surface-to-CT pose"
        else:
            rejected = {"roi_centre_mm": d_mm, "rotation_deg": d_deg}
            start += (f" (the appearance model's pose was {d_mm:.0f} mm / {d_deg:.0f} deg from it, beyond "
                      f"{SURFACE_AGREEMENT[0]:g} mm / {SURFACE_AGREEMENT[1]:g} deg: not used)")
    res = register(vol, xrays, init, roi=r)
    single = register(vol, xrays[:1], init, roi=r)
    e0, e1, e2 = (mtre(t, truth, target_ct) for t in (init, single.tracker_from_ct, res.tracker_from_ct))
    ctx.state["tracker_from_ct"] = res.tracker_from_ct
    ctx.state["tracker_from_ct_cov"] = res.covariance
    ctx.state["tracker_from_ct_cov_calibrated"] = res.covariance_calibrated
    sd = np.sqrt(np.diag(res.covariance_centre))
    figs = []
    for k, (img, p) in enumerate(xrays):
        before = render(vol, init, p)
        after = render(vol, res.tracker_from_ct, p)
        figs.append((f"X-ray {k} ({VIEW_NAMES[k]}) with DRR edges: initial pose, registered pose.",
                     image_panel([("initial", overlay_image(img, before)), ("registered", overlay_image(img, after))])))
    results = {
        "roi": roi_name,
        "initial_mtre_mm": e0,
        "start": start,
        "surface_start_rejected": rejected,
        "biplane": {"mtre_mm": e2, "converged": bool(res.converged), "message": res.message, "time_s": res.time_s,
                    "iterations": res.iterations, "ncc": res.ncc.tolist(),
                    "rotation_error_deg": float(np.degrees(rotation_angle(res.tracker_from_ct
                                                                          @ np.linalg.inv(truth))))},
        "single_view": {"mtre_mm": e1, "converged": bool(single.converged), "time_s": single.time_s},
        "tracker_from_ct": res.tracker_from_ct.tolist(),
        "tracker_from_ct_cov": res.covariance.tolist(),
        "covariance_calibrated": bool(res.covariance_calibrated),
        "view_names": list(VIEW_NAMES),
        "std_about_roi_centre": {"rotation_deg": np.degrees(sd[:3]).tolist(), "translation_mm": sd[3:].tolist()},
    }
    section = Section(
        "Registration (CT to tracker, intensity-based 2D/3D)",
        text=(f"Simulated {VIEW_NAMES[0]} and {VIEW_NAMES[1]} exposures of the {ctx.subject_word} at its true pose "
              f"(exact line integrals, Poisson noise, 20 % scatter blur), registered from {start}, {e0:.1f} mm "
              f"mTRE off over {roi_name}. Biplane: mTRE {e2:.2f} mm in {res.time_s:.1f} s ({res.message}). One view "
              f"({VIEW_NAMES[0]}): mTRE {e1:.2f} mm (depth along the beam is its weak direction). The planning "
              "stage uses the registered pose and its covariance, which is uncalibrated (a noise-model estimate; "
              "the benchmark measured the actual spread at several times its std)."),
        tables=[("registration", {
            "initial mTRE (mm)": round(e0, 2),
            "biplane mTRE (mm)": round(e2, 3),
            "single-view mTRE (mm)": round(e1, 3),
            "biplane time (s)": round(res.time_s, 2),
            "final NCC per view": [round(v, 4) for v in res.ncc],
            "1-sigma about the ROI centre, rotation (deg; uncalibrated)": np.round(np.degrees(sd[:3]), 3).tolist(),
            "1-sigma about the ROI centre, translation (mm; uncalibrated)": np.round(sd[3:], 3).tolist(),
        })],
        figures=figs,
    )
    return StageResult(section, results)
