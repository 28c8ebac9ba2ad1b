"""Demo stage: DRRs of the subject (phantom or CT) in the demo room (the AP and lateral views of
``carmnav.planning``), timed warm, the fast kernel checked against the exact renderer and compared with the
Joseph kernel, and a simulated X-ray (Poisson noise and scatter) for the stages after it."""

from __future__ import annotations

import time

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, image_panel

NAME = "drr"
REPEATS = 3  # timed calls per method and view, after one warm-up call (median reported)
# View names as carmnav.planning.view_direction spells them, with what each means in this room.
VIEWS = {"ap": "AP (source anterior: tube under the table, beam up)",
         "lateral": "lateral (source at the patient's right)"}


def shot_poses(room, centre_tracker, distance_mm: float = 600.0) -> dict[str, np.ndarray]:
    """``tracker_from_source`` of the AP and lateral views (beams from :func:`carmnav.planning.view_direction` on
    the CT axes, placed by ``room.tracker_from_ct``), both through ``centre_tracker`` at ``distance_mm``, rolled
    so that image rows run from the head (tracker +x, row 0) to the feet, as surgeons view a spine."""
    from carmnav.geometry import apply_direction, make_transform
    from carmnav.planning import view_direction

    down = np.array([-1.0, 0.0, 0.0])  # image +y (rows) towards the feet
    poses = {}
    for name in VIEWS:
        beam = apply_direction(room.tracker_from_ct, view_direction(name))
        rot = np.column_stack([np.cross(down, beam), down, beam])
        poses[name] = make_transform(rot, centre_tracker - distance_mm * beam)
    return poses


def _median_ms(fn, repeats: int = REPEATS) -> tuple[np.ndarray, float]:
    """(result, median wall time in ms) of ``repeats`` calls of ``fn`` after one untimed warm-up call."""
    out = fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, 1000.0 * float(np.median(ts))


def _max_rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b).max() / max(float(np.abs(b).max()), 1e-30))


def run(ctx: DemoContext) -> StageResult:
    from carmnav.ct import roi
    from carmnav.demo._room import default_room
    from carmnav.drr import ncc, prepare, render, simulate_xray
    from carmnav.geometry import apply

    ph = ctx.state["phantom"]
    room = default_room(ph, detector_px=128 if ctx.quick else 256, pixel_mm=2.4 if ctx.quick else 1.2)
    c_tr = apply(room.tracker_from_ct, roi(ph.labels, ctx.roi).centre_ct)
    vol = prepare(ph.volume)
    images = []
    timing = {}
    for name, pose in shot_poses(room, c_tr).items():
        proj = room.imager.with_pose(pose)
        imgs, ms = {}, {}
        for m in ("fast", "exact", "joseph"):
            imgs[m], ms[m] = _median_ms(lambda m=m, proj=proj: render(vol, room.tracker_from_ct, proj, method=m))
        timing[name] = {
            "view": VIEWS[name],
            "fast_ms": ms["fast"], "exact_ms": ms["exact"], "joseph_ms": ms["joseph"],
            "fast_vs_exact_max_abs_diff_rel": _max_rel(imgs["fast"], imgs["exact"]),
            "fast_vs_joseph_ncc": ncc(imgs["fast"], imgs["joseph"]),
            "fast_vs_joseph_max_abs_diff_rel": _max_rel(imgs["fast"], imgs["joseph"]),
            "max_line_integral": float(imgs["exact"].max()),
        }
        images.append((f"{VIEWS[name].split(' (')[0]} DRR (fast)", imgs["fast"]))
        if name == "ap":
            xray = simulate_xray(vol, room.tracker_from_ct, proj, i0=2e4, scatter_fraction=0.1, rng=ctx.seed)
            images.append(("AP simulated X-ray (log, noise + scatter)", xray.log))
            ctx.state["xray_ap"] = (xray, proj)
    rows, cols = room.imager.size_px
    tables = []
    for t in timing.values():
        tables.append((t["view"], {
            f"fast / exact / joseph (ms, median of {REPEATS} warm calls)":
                f"{t['fast_ms']:.1f} / {t['exact_ms']:.1f} / {t['joseph_ms']:.1f}",
            "fast vs exact: max abs difference / image max": f"{t['fast_vs_exact_max_abs_diff_rel']:.1e}",
            "fast vs joseph: NCC": round(t["fast_vs_joseph_ncc"], 6),
            "fast vs joseph: max abs difference / image max": f"{t['fast_vs_joseph_max_abs_diff_rel']:.1e}",
            "max line integral": round(t["max_line_integral"], 3),
        }))
    section = Section(
        "Digitally reconstructed radiographs",
        text=(f"Line integrals of mu through the {ctx.subject_word} on a {rows}x{cols} detector at SDD "
              f"{room.imager.sdd_mm:g} mm, source 600 mm from {ctx.roi_short}, in the views of carmnav.planning: "
              f"{VIEWS['ap']} and {VIEWS['lateral']}. Times are medians of {REPEATS} calls after a warm-up call "
              "(no JIT compilation or layout building in them).\n\n"
              "What is compared: 'fast' (the default) and 'exact' (Siddon) are two implementations of the same "
              "exact radiological path through the voxels, so they must agree up to float rounding: their "
              "difference checks the fast kernel, it is not an accuracy figure (benchmarks/drr.py checks both "
              "against analytic line integrals). 'joseph' integrates the bilinearly interpolated volume, a "
              "different discretisation: its NCC and difference from 'fast' show how much the choice of kernel "
              "changes the image. The simulated X-ray adds scatter (10 %, 20 mm blur) and Poisson noise (2e4 "
              "photons per pixel)."),
        tables=tables,
        figures=[("DRRs and a simulated X-ray (row 0 at the top: the head)", image_panel(images))],
    )
    return StageResult(section, {"detector_px": [rows, cols], "repeats": REPEATS, **timing})
