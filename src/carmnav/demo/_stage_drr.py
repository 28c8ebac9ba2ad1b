"""Demo stage: DRRs of the phantom in the demo room (AP and lateral), the exact oracle against the fast kernel,
and a simulated X-ray (Poisson noise and scatter) for the stages after it."""

from __future__ import annotations

import time

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, image_panel

NAME = "drr"


def shot_poses(room, centre_tracker, distance_mm: float = 600.0) -> dict[str, np.ndarray]:
    """``tracker_from_source`` of the AP shot (tube under the table, beam up) and the lateral shot (tube on the
    patient's right side, beam towards the left), both through ``centre_tracker`` at ``distance_mm``, rolled so
    that image rows run from the head (tracker +x, row 0) to the feet, as surgeons view a spine."""
    from carmnav.geometry import make_transform

    down = np.array([-1.0, 0.0, 0.0])  # image +y (rows) towards the feet
    poses = {}
    for name, beam in (("ap", np.array([0.0, 0.0, 1.0])), ("lateral", np.array([0.0, 1.0, 0.0]))):
        rot = np.column_stack([np.cross(down, beam), down, beam])
        poses[name] = make_transform(rot, centre_tracker - distance_mm * beam)
    return poses


def run(ctx: DemoContext) -> StageResult:
    from carmnav.ct import roi
    from carmnav.demo._room import default_room
    from carmnav.drr import ncc, prepare, render, simulate_xray

    ph = ctx.state["phantom"]
    room = default_room(ph, detector_px=128 if ctx.quick else 256, pixel_mm=2.4 if ctx.quick else 1.2)
    c = roi(ph.labels, "vertebrae_L3").centre_ct
    c_tr = room.tracker_from_ct[:3, :3] @ c + room.tracker_from_ct[:3, 3]
    vol = prepare(ph.volume)
    images = []
    timing = {}
    for name, pose in shot_poses(room, c_tr).items():
        proj = room.imager.with_pose(pose)
        render(vol, room.tracker_from_ct, proj)  # warm-up: JIT compilation is not timed
        t0 = time.perf_counter()
        fast = render(vol, room.tracker_from_ct, proj)
        t_fast = time.perf_counter() - t0
        t0 = time.perf_counter()
        exact = render(vol, room.tracker_from_ct, proj, method="exact")
        t_exact = time.perf_counter() - t0
        timing[name] = {"fast_s": t_fast, "exact_s": t_exact, "ncc_fast_vs_exact": ncc(fast, exact),
                        "max_abs_diff": float(np.abs(fast - exact).max()), "max_line_integral": float(exact.max())}
        images.append((f"{name} DRR (fast)", fast))
        if name == "ap":
            xray = simulate_xray(vol, room.tracker_from_ct, proj, i0=2e4, scatter_fraction=0.1, rng=ctx.seed)
            images.append(("AP simulated X-ray (log, noise + scatter)", xray.log))
            ctx.state["xray_ap"] = (xray, proj)
    rows, cols = room.imager.size_px
    section = Section(
        "Digitally reconstructed radiographs",
        text=(f"Line integrals of mu through the phantom on a {rows}x{cols} detector at SDD "
              f"{room.imager.sdd_mm:g} mm, source 600 mm from L3: AP (tube under the table) and lateral (tube on the "
              "patient's right). The fast kernel is compared with the exact Siddon oracle on the same geometry; the "
              "simulated X-ray adds scatter (10 %, 20 mm blur) and Poisson noise (2e4 photons per pixel)."),
        tables=[(f"{k}: fast vs exact", {kk: (round(v, 6) if isinstance(v, float) else v) for kk, v in t.items()})
                for k, t in timing.items()],
        figures=[("DRRs and a simulated X-ray (row 0 at the top)", image_panel(images))],
    )
    return StageResult(section, {"detector_px": [rows, cols], **timing})
