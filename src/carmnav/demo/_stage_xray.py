"""Demo stage: physical X-rays of the subject (carmnav.xray) beside the monochromatic DRR of the same AP view: a
CsI flat panel with scatter and a grid, and an image intensifier with a titanium ROI vertebra (an implant made
from a label; L3 by default).
"""

from __future__ import annotations

import time

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, image_panel

NAME = "xray"


def run(ctx: DemoContext) -> StageResult:
    from carmnav import xray
    from carmnav.ct import roi
    from carmnav.demo._room import default_room
    from carmnav.demo._stage_drr import shot_poses
    from carmnav.drr import ncc, prepare, render
    from carmnav.geometry import apply

    ph = ctx.state["phantom"]
    room = default_room(ph, detector_px=128 if ctx.quick else 256, pixel_mm=2.4 if ctx.quick else 1.2)
    c_tr = apply(room.tracker_from_ct, roi(ph.labels, ctx.roi).centre_ct)
    proj = room.imager.with_pose(shot_poses(room, c_tr)["ap"])
    t_ct = room.tracker_from_ct

    t0 = time.perf_counter()
    mats = xray.decompose(ph.volume)
    t_decompose = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = xray.PhysicsModel(spectrum=xray.tube_spectrum(80.0, filter_mm_al=3.0), mas=1.0, detector="csi")
    t_spectrum = time.perf_counter() - t0
    t0 = time.perf_counter()
    shot = xray.simulate_physics(mats, t_ct, proj, model, rng=ctx.seed)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    shot = xray.simulate_physics(mats, t_ct, proj, model, rng=ctx.seed)
    t_warm = time.perf_counter() - t0
    dv = prepare(ph.volume)
    render(dv, t_ct, proj)
    t0 = time.perf_counter()
    li = render(dv, t_ct, proj)
    t_drr = time.perf_counter() - t0

    ti_mats = xray.decompose(ph.volume, label_materials={"titanium": [ctx.roi]}, labels=ph.labels)
    ii_model = xray.PhysicsModel(spectrum=xray.tube_spectrum(80.0, filter_mm_al=3.0), mas=1.0, detector="ii",
                                 heel=True)
    ii_shot = xray.simulate_physics(ti_mats, t_ct, proj, ii_model, rng=ctx.seed)

    body = shot.water_cm > 1.0
    res = {
        "kvp": 80.0, "filter_mm_al": 3.0, "hvl_mm_al": xray.hvl_mm_al(model.spectrum),
        "mean_energy_kev": model.spectrum.mean_energy_kev,
        "log_vs_drr_ncc": ncc(shot.log, li),
        "spr_median_in_body": float(np.median(shot.spr[body])) if body.any() else 0.0,
        "water_equivalent_cm_max": float(shot.water_cm.max()),
        "decompose_s": t_decompose, "spectrum_s": t_spectrum, "first_image_s": t_first,
        "physics_image_ms": 1000 * t_warm, "monochromatic_drr_ms": 1000 * t_drr,
        "materials": mats.description,
    }
    ctx.state["xray_physics_ap"] = (shot, proj)
    rows, cols = proj.size_px
    table = {
        "spectrum": f"80 kVp, 3 mm Al, 12 deg anode: mean {res['mean_energy_kev']:.1f} keV, HVL "
                    f"{res['hvl_mm_al']:.2f} mm Al",
        "detector": "CsI flat panel 0.6 mm, 1 mAs; convolution scatter, 10:1 grid",
        "median scatter-to-primary ratio behind the grid (body)": round(res["spr_median_in_body"], 3),
        "NCC of the physics log image with the monochromatic DRR": round(res["log_vs_drr_ncc"], 4),
        "physics image / monochromatic DRR (ms, warm)": f"{res['physics_image_ms']:.0f} / "
                                                        f"{res['monochromatic_drr_ms']:.0f}",
        "decompose, first image (s)": f"{t_decompose:.2f}, {t_first:.2f}",
    }
    section = Section(
        "Physical X-rays (carmnav.xray)",
        text=(f"The AP view of {ctx.roi_short} on the {rows}x{cols} detector, imaged through materials decomposed "
              "from HU (air, soft tissue, cortical bone; DeepDRR's thresholds and density), an 80 kVp spekpy "
              "spectrum with NIST attenuation (beam hardening), the convolution scatter model with an anti-scatter "
              "grid, and an energy-integrating CsI detector (quantum and electronic noise, blur). Beside it: the "
              "monochromatic DRR of the same view, and an image intensifier (circular field, glare, heel effect) with "
              f"{ctx.roi_short} made of titanium from its label. These images do not share their forward model with "
              "the DRRs that registration renders; see docs/xray.md for the model and its validation."),
        tables=[("Physics model", table)],
        figures=[("AP: monochromatic DRR, CsI physics log image, image intensifier with a titanium "
                  f"{ctx.roi_short}",
                  image_panel([("DRR (line integral)", li), ("CsI physics X-ray (log)", shot.log),
                               (f"II, titanium {ctx.roi_short} (log)", ii_shot.log)]))],
    )
    return StageResult(section, res)
