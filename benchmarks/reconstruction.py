"""Appearance-model benchmark: the issue's configuration (24 images at 800x600 along a -35..35 deg orbital
sweep, tracker noise 0.5 mm / 0.1 deg) on the textured and the weakly textured phantom, several noise seeds;
prints the numbers of benchmarks/README_reconstruction.md as a Markdown table and writes them as JSON.

    python benchmarks/reconstruction.py [--images 24] [--width 800] [--seeds 0 1 2] [--out bench-recon.json]

Judged against the simulation's truth (true camera poses, marker centres, skin surface, the phantom's pose);
the reconstruction sees only the images, the tracker's noisy poses and the intrinsics.
"""

from __future__ import annotations

import argparse
import os
import platform
import time


def run_case(ph, texture: str, seed: int, n: int, width: int) -> dict:
    from carmnav.reconstruction import CaptureConfig, evaluate, reconstruct, simulate_capture

    cfg = CaptureConfig(n_images=n, width=width, height=width * 3 // 4, texture=texture, seed=seed)
    t0 = time.perf_counter()
    cap = simulate_capture(ph, cfg)
    t1 = time.perf_counter()
    model = reconstruct(cap.images, cap.tracked, cap.intrinsics, marker_set=(cap.marker_ids, cap.markers_tracker),
                        ct=ph.volume, seed=seed)
    t2 = time.perf_counter()
    e = evaluate(model, cap)
    return {"texture": texture, "seed": seed, "render_s": t1 - t0, "reconstruct_s": t2 - t1,
            "registered": model.report["sfm"]["registered"], "report": model.report, "scores": e}


def fmt(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--width", type=int, default=800)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--textures", nargs="+", default=["textured", "weak"])
    ap.add_argument("--out", default="bench-recon.json")
    a = ap.parse_args(argv)
    from carmnav.io import write_json
    from carmnav.phantom import make_phantom

    ph = make_phantom(0)
    rows = [run_case(ph, tex, s, a.images, a.width) for tex in a.textures for s in a.seeds]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"{a.images} images {a.width}x{a.width * 3 // 4}")
    print("| texture | seed | registered | markers found | M1-distance error mean / max (mm) | cloud to skin "
          "median / p90 (mm) | coverage | surface-to-CT (mm / deg) | camera centre err (mm) | reconstruct (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        m, d, s = r["scores"]["markers"], r["scores"].get("dense", {}), r["scores"].get("surface_to_ct", {})
        print(f"| {r['texture']} | {r['seed']} | {r['registered']}/{a.images} | {m['found']}/{m['of']} "
              f"(ref {m['distance_reference']}) | {fmt(m['distance_error_mm_mean'])} / "
              f"{fmt(m['distance_error_mm_max'])} | {fmt(d.get('distance_mm_median'))} / "
              f"{fmt(d.get('distance_mm_p90'))} | {100 * d.get('coverage_visible_skin', 0):.0f} % | "
              f"{fmt(s.get('translation_error_mm'))} / {fmt(s.get('rotation_error_deg'))} | "
              f"{r['scores']['cameras']['centre_error_mm_mean']:.2f} | {r['reconstruct_s']:.0f} |")
    write_json(a.out, {"images": a.images, "width": a.width, "rows": rows,
                       "machine": {"cpus": os.cpu_count(), "platform": platform.platform()}})


if __name__ == "__main__":
    main()
