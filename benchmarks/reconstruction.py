"""Appearance-model benchmark: the issue's configuration (24 images at 800x600 along the -45..50 deg orbital
sweep with the cart moving sideways 6 mm/deg, tracker noise 0.5 mm / 0.1 deg) on the textured and the weakly
textured phantom, several noise seeds; prints the numbers of benchmarks/README_reconstruction.md as Markdown
tables and writes them as JSON.

    python benchmarks/reconstruction.py [--images 24] [--width 800] [--seeds 0 1 2] [--out bench-recon.json]
    python benchmarks/reconstruction.py --seeds 1 --textures textured --placements 20 [--placement-seed0 0]

Judged against the simulation's truth (true camera poses, marker centres, skin surface, the phantom's pose);
the reconstruction sees only the images, the tracker's noisy poses and the intrinsics.

``--placements N``: the seeded study of patient placements for the surface-to-CT initial pose. The patient is
placed at N seeded poses on the table (translation up to +-50 mm along the table's axes and +-10 mm up, rotation
up to +-15 deg about the vertical, tilts up to +-3 deg, about the patient's centre). The capture is the
expensive part, so the first case's reconstruction (cloud and triangulated markers) is moved rigidly with the
patient instead of re-rendered and re-reconstructed per placement (what the camera sees does not change with
the placement here); the truth moves with it. Surface-to-CT runs from each moved surface with the
initialisations of ``--placement-inits``: the fiducial correspondence ('markers', the default) and the global
FPFH + RANSAC one without markers ('fpfh', slow: about a minute per placement here). Success: within 5 mm /
3 deg of the truth (the issue's goal: >= 95 %). Because the whole reconstruction moves rigidly, the marker
initialisation sees the same relative geometry at every placement: the study tests the registration's
independence of the start, not a new capture.

``--recaptures N``: the same placements (seeds from ``--placement-seed0``), each rendered, captured and
reconstructed anew from the images (the first texture; noise seed the first ``--seeds`` value plus the placement
seed), with the fiducial start: the camera sees the moved patient. About a minute per placement unloaded.

    python benchmarks/reconstruction.py --seeds 1 --textures textured --recaptures 10
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def run_case(ph, texture: str, seed: int, n: int, width: int, tracker_from_ct=None):
    from carmnav.reconstruction import CaptureConfig, evaluate, reconstruct, simulate_capture

    cfg = CaptureConfig(n_images=n, width=width, height=width * 3 // 4, texture=texture, seed=seed)
    t0 = time.perf_counter()
    cap = simulate_capture(ph, cfg, tracker_from_ct=tracker_from_ct)
    t1 = time.perf_counter()
    steps: dict = {}
    last = [None, time.perf_counter()]

    def progress(name):
        now = time.perf_counter()
        if last[0] is not None:
            steps[last[0]] = now - last[1]
        last[0], last[1] = name, now

    model = reconstruct(cap.images, cap.tracked, cap.intrinsics, marker_set=(cap.marker_ids, cap.markers_tracker),
                        ct=ph.volume, seed=seed, progress=progress)
    t2 = time.perf_counter()
    steps[last[0]] = t2 - last[1]
    e = evaluate(model, cap)
    row = {"texture": texture, "seed": seed, "render_s": t1 - t0, "reconstruct_s": t2 - t1, "steps_s": steps,
           "registered": model.report["sfm"]["registered"], "report": model.report, "scores": e}
    return row, model, cap


def random_placement(rng, max_shift_mm=(50.0, 50.0, 10.0), max_yaw_deg=15.0, max_tilt_deg=3.0) -> np.ndarray:
    """A rigid motion (4x4, tracker frame, about the origin) of the patient on the table: uniform shifts along
    the table's axes and up, a rotation about the vertical (z) and small tilts about x and y."""
    from carmnav.geometry import from_rotvec

    rz = from_rotvec(np.array([0.0, 0.0, np.radians(rng.uniform(-max_yaw_deg, max_yaw_deg))]))
    rx = from_rotvec(np.array([np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg)), 0.0, 0.0]))
    ry = from_rotvec(np.array([0.0, np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg)), 0.0]))
    t = rz @ rx @ ry
    t[:3, 3] = rng.uniform(-1, 1, 3) * np.asarray(max_shift_mm)
    return t


def placement_study(ph, model, cap, n: int, seed0: int = 0, tol_mm: float = 5.0, tol_deg: float = 3.0,
                    inits=("markers",)) -> dict:
    """Surface-to-CT from the reconstruction moved rigidly to ``n`` seeded placements (seeds seed0..seed0+n-1)
    with both initialisations; per placement the errors against the moved truth, and the success rates."""
    from carmnav.ct import isosurface
    from carmnav.geometry import rotation_angle
    from carmnav.reconstruction import ct_fiducials, register_surface_to_ct

    skin = isosurface(ph.volume, -500.0, step=2)
    fid = ct_fiducials(ph.volume)
    centre = cap.skin_tracker.vertices.mean(axis=0)
    rows = []
    for k in range(seed0, seed0 + n):
        m = random_placement(np.random.default_rng(k))
        about = np.eye(4)
        about[:3, 3] = centre
        move = about @ m @ np.linalg.inv(about)  # the patient's motion about its centre
        truth = move @ cap.tracker_from_ct
        pts = model.points @ move[:3, :3].T + move[:3, 3]
        mk = model.markers @ move[:3, :3].T + move[:3, 3]
        row = {"seed": k, "shift_mm": m[:3, 3].tolist(), "rotation_deg": float(np.degrees(rotation_angle(m[:3, :3])))}
        for how in inits:
            markers = mk if how == "markers" else None
            t0 = time.perf_counter()
            reg = register_surface_to_ct(pts, skin, markers, fid if markers is not None else None, seed=k)
            diff = np.linalg.inv(truth) @ reg.tracker_from_ct
            row[how] = {"translation_error_mm": float(np.linalg.norm(diff[:3, 3])),
                        "rotation_error_deg": float(np.degrees(rotation_angle(diff[:3, :3]))),
                        "init": reg.init, "s": time.perf_counter() - t0}
            err = row[how]
            err["ok"] = bool(err["translation_error_mm"] < tol_mm and err["rotation_error_deg"] < tol_deg)
        rows.append(row)
    rate = {how: float(np.mean([r[how]["ok"] for r in rows])) for how in inits}
    return {"n": n, "seed0": seed0, "tol_mm": tol_mm, "tol_deg": tol_deg, "success_rate": rate, "rows": rows}


def recapture_study(ph, texture: str, noise_seed: int, n: int, seed0: int, images: int, width: int,
                    tol_mm: float = 5.0, tol_deg: float = 3.0) -> dict:
    """Surface-to-CT at ``n`` seeded placements (seeds seed0..seed0+n-1, :func:`random_placement` about the
    patient's centre) each CAPTURED AND RECONSTRUCTED anew: the camera sees the moved patient, the pipeline runs
    from the images (fiducial start), and the pose is judged against that placement's truth."""
    from carmnav.demo._room import default_room
    from carmnav.geometry import apply

    truth0 = default_room(ph).tracker_from_ct
    centre = apply(truth0, ph.skin_mesh().vertices.mean(axis=0))
    rows = []
    for k in range(seed0, seed0 + n):
        m = random_placement(np.random.default_rng(k))
        about = np.eye(4)
        about[:3, 3] = centre
        truth = about @ m @ np.linalg.inv(about) @ truth0
        row, _, _ = run_case(ph, texture, noise_seed + k, images, width, tracker_from_ct=truth)
        s = row["scores"].get("surface_to_ct", {})
        ok = bool(s and s["translation_error_mm"] < tol_mm and s["rotation_error_deg"] < tol_deg)
        rows.append({"seed": k, "translation_error_mm": s.get("translation_error_mm"),
                     "rotation_error_deg": s.get("rotation_error_deg"), "ok": ok,
                     "markers_found": row["scores"]["markers"]["found"], "s": row["reconstruct_s"]})
        print(f"  placement {k}: {fmt(s.get('translation_error_mm'))} mm / {fmt(s.get('rotation_error_deg'))} deg, "
              f"{row['scores']['markers']['found']} markers, {'ok' if ok else 'FAILED'}", flush=True)
    return {"n": n, "seed0": seed0, "success_rate": float(np.mean([r["ok"] for r in rows])), "rows": rows}


def fmt(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--width", type=int, default=800)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--textures", nargs="+", default=["textured", "weak"])
    ap.add_argument("--placements", type=int, default=0, help="seeded patient placements for surface-to-CT")
    ap.add_argument("--placement-seed0", type=int, default=0, help="first placement seed (tune on others)")
    ap.add_argument("--placement-inits", nargs="+", default=["markers"], choices=["markers", "fpfh"],
                    help="surface-to-CT initialisations of the placement study (fpfh: no fiducials; slow)")
    ap.add_argument("--recaptures", type=int, default=0, help="seeded placements each captured and reconstructed "
                    "anew (the first texture; noise seed: the first seed + the placement seed)")
    ap.add_argument("--out", default="bench-recon.json")
    a = ap.parse_args(argv)
    from carmnav.io import write_json
    from carmnav.phantom import make_phantom

    ph = make_phantom(0)
    rows, first = [], None
    for tex in a.textures:
        for s in a.seeds:
            row, model, cap = run_case(ph, tex, s, a.images, a.width)
            rows.append(row)
            first = first or (model, cap)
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
              f"{fmt(d.get('distance_mm_p90'))} | {100 * d.get('coverage_visible_skin', 0):.1f} % | "
              f"{fmt(s.get('translation_error_mm'))} / {fmt(s.get('rotation_error_deg'))} | "
              f"{r['scores']['cameras']['centre_error_mm_mean']:.2f} | {r['reconstruct_s']:.0f} |")
    print()
    print("| texture | seed | " + " | ".join(f"{k} (s)" for k in rows[0]["steps_s"]) + " | Sim3 centre residual "
          "rms (mm) | warnings |")
    print("| --- | --- | " + " | ".join("---" for _ in rows[0]["steps_s"]) + " | --- | --- |")
    for r in rows:
        warn = "; ".join(r["report"].get("warnings", [])) or "none"
        print(f"| {r['texture']} | {r['seed']} | " + " | ".join(f"{v:.0f}" for v in r["steps_s"].values())
              + f" | {r['report']['sim3']['centre_residual_mm']['rms']:.2f} | {warn} |")
    out = {"images": a.images, "width": a.width, "rows": rows,
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform()}}
    if a.placements:
        study = placement_study(ph, *first, a.placements, a.placement_seed0, inits=tuple(a.placement_inits))
        out["placements"] = study
        e = {h: (np.array([r[h]["translation_error_mm"] for r in study["rows"]]),
                 np.array([r[h]["rotation_error_deg"] for r in study["rows"]])) for h in a.placement_inits}
        print()
        print(f"surface-to-CT over {a.placements} placements (seeds {a.placement_seed0}..."
              f"{a.placement_seed0 + a.placements - 1}) of the {rows[0]['texture']} seed {rows[0]['seed']} "
              "reconstruction, moved rigidly:")
        print("| initialisation | within 5 mm / 3 deg | translation error median / max (mm) | rotation error median "
              "/ max (deg) |")
        print("| --- | --- | --- | --- |")
        for h, (tr, rot) in e.items():
            print(f"| {h} | {100 * study['success_rate'][h]:.0f} % | {np.median(tr):.2f} / {tr.max():.2f} | "
                  f"{np.median(rot):.2f} / {rot.max():.2f} |")
    if a.recaptures:
        print()
        print(f"surface-to-CT over {a.recaptures} placements (seeds {a.placement_seed0}..."
              f"{a.placement_seed0 + a.recaptures - 1}), each captured and reconstructed anew ({a.textures[0]}):")
        study = recapture_study(ph, a.textures[0], a.seeds[0], a.recaptures, a.placement_seed0, a.images, a.width)
        out["recaptures"] = study
        tr = np.array([r["translation_error_mm"] if r["translation_error_mm"] is not None else np.inf
                       for r in study["rows"]])
        rot = np.array([r["rotation_error_deg"] if r["rotation_error_deg"] is not None else np.inf
                        for r in study["rows"]])
        print(f"within 5 mm / 3 deg: {100 * study['success_rate']:.0f} %; translation error median / max "
              f"{np.median(tr):.2f} / {tr.max():.2f} mm; rotation error median / max {np.median(rot):.2f} / "
              f"{rot.max():.2f} deg")
    write_json(a.out, out)


if __name__ == "__main__":
    main()
