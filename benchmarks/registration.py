"""Benchmark: intensity-based 2D/3D registration accuracy, success rate, capture range and time.

Cases: seeded random initial offsets (translation uniform in length up to R mm, rotation up to A deg, about the
target centre); simulated X-rays at the true pose from exact (Siddon) line integrals at full detector resolution,
Poisson noise and 20 % scatter blur, a fresh noise draw per case. Registration renders with ``method="fast"``,
the exact path in voxel-column runs: the same line integrals as the simulator's Siddon renderer (to float32
rounding), on pyramid levels. The two differ by noise, scatter and resolution, not by the DRR model, so this is not
a test against an independent forward model. mTRE over the target's voxels; success: mTRE < 1 mm.

Scenes: the chest CT (../shared/data/chest-ct, target T12 + L1) and the phantom (target L3), one AP view or
biplane (AP + lateral), 512^2 detectors at 0.6 mm, SDD 1000 mm, source 600 mm from the target.

Peer: DiffDRR (CPU) on the first --peer-cases chest cases when it imports (see benchmarks/README_registration.md).

The independent evaluation (physics X-rays of the patient, a different planning CT; the verdict tuned on some seeds
and judged on others, the covariance's calibration) is benchmarks/registration_verdict.py.

    python benchmarks/registration.py --n 50            # everything
    python benchmarks/registration.py --n 10 --scenes chest

With ``--scheduler local|tcp://host:8786`` the phantom cases are mapped through carmnav.evaluation's dask harness
instead (one run per ``--workers`` count, each case's record kept in ``--results``; see
benchmarks/README_evaluation.md):

    python benchmarks/registration.py --scheduler local --workers 1 2 --n 8 --quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from carmnav.ct import load_labels, load_volume
from carmnav.drr import render
from carmnav.geometry import apply, from_rotvec
from carmnav.registration import carm_view, evaluate, perturb, prepared_volume, register, simulate_views
from carmnav.registration._pose import offset_params

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "chest-ct"


def chest_scene():
    vol = load_volume(DATA / "ct.nii.gz")
    lab = load_labels(DATA / "labels.nii.gz")
    m = np.isin(lab.labels, [lab.id_of("vertebrae_T12"), lab.id_of("vertebrae_L1")])
    return "chest CT, T12+L1", vol, lab, m


def phantom_scene():
    from carmnav.phantom import make_phantom

    ph = make_phantom(0)
    lab = ph.labels
    return "phantom (1 mm), L3", ph.volume, lab, lab.labels == lab.id_of("vertebrae_L3")


def setup(vol, lab, mask):
    ijk = np.argwhere(mask)
    pts = apply(lab.ct_from_voxel, ijk[:: max(1, len(ijk) // 4000)])
    truth = from_rotvec([0.02, -0.03, 0.05], [10.0, 5.0, 300.0])
    c_tr = apply(truth, pts.mean(axis=0))
    projectors = [carm_view(c_tr, lao_deg=a, size_px=(512, 512), pixel_spacing_mm=(0.6, 0.6)) for a in (0.0, 90.0)]
    return pts, truth, c_tr, projectors


def run_scene(name, vol, lab, mask, args, out_rows, curves):
    pts, truth, c_tr, projectors = setup(vol, lab, mask)
    dv = prepared_volume(vol)
    box = np.array([pts.min(axis=0), pts.max(axis=0)])
    t0 = time.perf_counter()
    li = [render(dv, truth, p, method="exact") for p in projectors]
    t_sim = time.perf_counter() - t0
    # Warm-up (JIT compilation) outside the timings.
    register(dv, simulate_views(dv, truth, projectors, line_integrals=li, seed=999), truth, roi=box)
    for nv in args.views:
        label = f"{name}, {'AP' if nv == 1 else 'biplane'}"

        def xrays(k, nv=nv):
            return simulate_views(dv, truth, projectors[:nv], line_integrals=li[:nv], seed=k)

        def progress(k, d, label=label):
            if args.verbose:
                print(f"  {label} case {k}: {d['initial_mtre_mm']:.2f} -> {d['final_mtre_mm']:.3f} mm, "
                      f"{d['time_s']:.2f} s, converged {d['converged']}", flush=True)

        ev = evaluate(lambda xr, init: register(dv, xr, init, roi=box), truth, pts, n=args.n,
                      max_translation_mm=args.max_translation_mm, max_rotation_deg=args.max_rotation_deg,
                      seed=args.seed, xrays=xrays, progress=progress)
        s = ev.summary()
        cal = calibration(ev, truth, projectors[0].beam_direction)
        out_rows.append({"scene": label, **{k: v for k, v in s.items() if k != "capture_range"},
                         "simulation_s": t_sim, **cal})
        curves[label] = s["capture_range"]
        print(f"{label}: success {s['success_rate']:.0%}, median mTRE {s['median_mtre_mm']:.3f} mm, "
              f"median time {s['median_time_s']:.2f} s", flush=True)
        if args.peer_cases and nv == 1 and name.startswith("chest"):
            out_rows.extend(run_peer(ev, args, dv, truth, projectors[0], li[0], pts))


def calibration(ev, truth, beam):
    """Covariance check over the cases whose verdict passed with a reliable depth: actual / predicted std of the
    error about the target centre (RMS over cases of the error component against RMS of its predicted 1-sigma),
    for the 3 rotations (rad), the 3 translations (mm) and the depth along the first view's beam; and the
    failures (mTRE >= 1 mm) flagged by ``depth_reliable`` among those the verdict passed."""
    errs, sds, dep_e, dep_s, raw = [], [], [], [], []
    for r in ev.results:
        if not r.converged or not r.depth_reliable or r.covariance_centre is None:
            continue
        xi = offset_params(truth, r.tracker_from_ct, r.centre_tracker)
        errs.append(xi)
        sds.append(np.sqrt(np.diag(r.covariance_centre)))
        raw.append(sds[-1] / np.sqrt(r.covariance_factor))
        dep_e.append(xi[3:] @ beam)
        dep_s.append(np.sqrt(beam @ r.covariance_centre[3:, 3:] @ beam))
    if not errs:
        return {}
    ratio = np.sqrt(np.mean(np.square(errs), axis=0)) / np.sqrt(np.mean(np.square(sds), axis=0))
    ratio_raw = np.sqrt(np.mean(np.square(errs), axis=0)) / np.sqrt(np.mean(np.square(raw), axis=0))
    rel = np.array([r.depth_reliable for r in ev.results])
    conv = ev.converged
    return {"std_ratio": ratio.tolist(), "std_ratio_median": float(np.median(ratio)),
            "std_ratio_unscaled_median": float(np.median(ratio_raw)),
            "std_ratio_depth": float(np.sqrt(np.mean(np.square(dep_e))) / np.sqrt(np.mean(np.square(dep_s)))),
            "failures_depth_flagged": int(np.sum(~ev.success & conv & ~rel)),
            "successes_depth_flagged": int(np.sum(ev.success & ~rel)),
            "median_covariance_factor": float(np.median([r.covariance_factor for r in ev.results]))}


def run_peer(ev, args, dv, truth, projector, li, pts):
    """DiffDRR on the first cases (benchmarks/_diffdrr_peer.py, in the peer environment); skipped with a reason
    when the peer is absent. Same offsets and noise draws as ours; its X-rays are ours block-averaged to 128^2."""
    import subprocess
    import tempfile

    from carmnav.registration._views import block_mean

    py = os.environ.get("PEER_PYTHON", "/work/peers/bin/python")
    script = Path(__file__).with_name("_diffdrr_peer.py")
    if not Path(py).exists():
        print(f"DiffDRR: no peer python at {py} (set PEER_PYTHON); not measured")
        return []
    n = args.peer_cases
    f = max(1, projector.size_px[0] // 128)
    xrays = [block_mean(simulate_views(dv, truth, [projector], line_integrals=[li], seed=k)[0][0], f)
             for k in range(n)]
    inits = [perturb(truth, x, apply(truth, pts.mean(axis=0))) for x in ev.offsets[:n]]
    p = projector.downsampled(f)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "peer.npz"
        np.savez(path, xrays=np.stack(xrays), size_px=p.size_px, pixel_spacing_mm=p.pixel_spacing_mm,
                 sdd_mm=p.sdd_mm, tracker_from_source=p.tracker_from_source, truth=truth, inits=np.stack(inits),
                 target_ct=pts[::10], ct_path=str(DATA / "ct.nii.gz"), threads=args.threads,
                 iterations=args.peer_iterations, renderer=args.peer_renderer)
        proc = subprocess.run([py, str(script), str(path)], capture_output=True, text=True, timeout=7200)
    if proc.returncode != 0:
        print("DiffDRR: failed:", (proc.stderr.strip().splitlines() or ["?"])[-1])
        return []
    peer = json.loads(proc.stdout.strip().splitlines()[-1])
    ours = [{"mtre_mm": float(e), "time_s": float(t)} for e, t in zip(ev.final_mtre_mm[:n], ev.time_s[:n],
                                                                     strict=True)]
    print(f"\nside by side (chest CT, AP, same offsets and noise; DiffDRR {args.peer_renderer}, 128^2, "
          f"{args.peer_iterations} Adam iterations; its NCC at the true pose {peer['ncc_at_truth']:.4f}):")
    print(f"{'case':>4} {'carmnav mTRE':>13} {'time':>7} | {'DiffDRR mTRE':>13} {'time':>8}")
    for k, (o, q) in enumerate(zip(ours, peer["cases"], strict=True)):
        print(f"{k:>4} {o['mtre_mm']:>10.3f} mm {o['time_s']:>6.2f}s | {q['mtre_mm']:>10.3f} mm {q['time_s']:>7.1f}s")
    return [{"scene": f"DiffDRR ({args.peer_renderer}), chest AP", "n": n,
             "median_mtre_mm": float(np.median([q["mtre_mm"] for q in peer["cases"]])),
             "median_time_s": float(np.median([q["time_s"] for q in peer["cases"]])),
             "success_rate": float(np.mean([q["mtre_mm"] < 1 for q in peer["cases"]]))},
            {"scene": "carmnav, same cases", "n": n,
             "median_mtre_mm": float(np.median([o["mtre_mm"] for o in ours])),
             "median_time_s": float(np.median([o["time_s"] for o in ours])),
             "success_rate": float(np.mean([o["mtre_mm"] < 1 for o in ours]))}]


def _commit() -> str:
    """The repository's commit (short hash, "+changes" when the tree differs from it), for the provenance line."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+changes" if dirty else "")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-translation-mm", type=float, default=20.0)
    ap.add_argument("--max-rotation-deg", type=float, default=10.0)
    ap.add_argument("--scenes", nargs="+", default=["chest", "phantom"])
    ap.add_argument("--views", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--peer-cases", type=int, default=3)
    ap.add_argument("--peer-iterations", type=int, default=100)
    ap.add_argument("--peer-renderer", default="trilinear", choices=["trilinear", "siddon"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--scheduler", default=None,
                    help="map the phantom cases over dask.distributed: 'local' or tcp://host:8786")
    ap.add_argument("--workers", nargs="+", type=int, default=[2], help="worker processes per run (local)")
    ap.add_argument("--quick", action="store_true", help="distributed runs: 256^2 detectors at 1.2 mm")
    ap.add_argument("--results", type=Path, default=None, help="distributed runs: keep the case records here")
    ap.add_argument("--numba-threads", type=int, default=None,
                    help="distributed runs: numba threads per worker (default: CPUs // workers)")
    args = ap.parse_args()
    if args.scheduler is not None:
        return run_distributed(args)
    rows, curves = [], {}
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {_commit()}")
    for sc in args.scenes:
        if sc == "chest":
            if not (DATA / "ct.nii.gz").exists():
                print(f"chest CT not found at {DATA}; skipped")
                continue
            run_scene(*chest_scene(), args, rows, curves)
        elif sc == "phantom":
            run_scene(*phantom_scene(), args, rows, curves)
    print(f"\n{'scene':<34} {'n':>3} {'success':>8} {'median mTRE':>12} {'p90 mTRE':>9} {'median t':>9} "
          f"{'flagged':>8} {'unflagged':>9} {'depth-flag':>10} {'ok-flag':>7} {'sd ratio':>8} {'unscaled':>8} "
          f"{'depth':>6} {'F':>5}")
    for r in rows:
        print(f"{r['scene']:<34} {r['n']:>3} {r['success_rate']:>8.0%} {r['median_mtre_mm']:>9.3f} mm "
              f"{r.get('p90_mtre_mm', float('nan')):>6.2f} mm {r['median_time_s']:>7.2f} s "
              f"{r.get('failures_flagged', ''):>8} {r.get('failures_unflagged', ''):>9} "
              f"{r.get('failures_depth_flagged', ''):>10} {r.get('successes_depth_flagged', ''):>7} "
              f"{r.get('std_ratio_median', float('nan')):>8.2f} "
              f"{r.get('std_ratio_unscaled_median', float('nan')):>8.2f} "
              f"{r.get('std_ratio_depth', float('nan')):>6.2f} "
              f"{r.get('median_covariance_factor', float('nan')):>5.1f}")
    print("\ncapture range (success rate by initial mTRE):")
    for label, c in curves.items():
        print(f"  {label}: " + ", ".join(f"[{b['lo_mm']:.0f},{b['hi_mm']:.0f}) mm: "
                                         + ("-" if b["success_rate"] is None else f"{b['success_rate']:.0%}")
                                         + f" (n={b['n']})" for b in c))
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "capture_range": curves}, indent=1))


def run_distributed(args):
    """The phantom's seeded cases through carmnav.evaluation.run_cases, once per worker count (each worker's numba
    gets os.cpu_count() // workers threads); prints wall time (cluster start included), speed-up over the first
    count, and accuracy."""
    import sys
    import tempfile

    from carmnav.errors import InputError
    from carmnav.evaluation import phantom_registration_case, phantom_registration_cases, run_cases

    scene = {"size_px": 256, "pixel_spacing_mm": 1.2} if args.quick else {"size_px": 512, "pixel_spacing_mm": 0.6}
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {_commit()}; scheduler {args.scheduler}; "
          f"phantom L3, {scene['size_px']}^2 at {scene['pixel_spacing_mm']} mm; load average {os.getloadavg()[0]:.1f}")
    rows = []
    for nv in args.views:
        cases = phantom_registration_cases(args.n, seed=args.seed, max_translation_mm=args.max_translation_mm,
                                           max_rotation_deg=args.max_rotation_deg, views=nv, **scene)
        for w in args.workers:
            threads = args.numba_threads or max(1, (os.cpu_count() or 1) // max(1, w))
            os.environ["NUMBA_NUM_THREADS"] = str(threads)  # the worker processes inherit it
            with tempfile.TemporaryDirectory() as tmp:
                folder = (args.results / f"{nv}v-{w}w") if args.results else Path(tmp)
                try:
                    b = run_cases(phantom_registration_case, cases, folder, scheduler=args.scheduler, workers=w)
                except InputError as e:
                    print(f"carmnav: error: {e}", file=sys.stderr)
                    raise SystemExit(2) from None
            ok = [r.result for r in b.ok]
            rows.append({"views": nv, "workers": b.workers, "n": len(b.records), "failed": len(b.failed),
                         "wall_s": b.wall_s, "sum_case_s": sum(r.time_s for r in b.records),
                         "success_rate": float(np.mean([d["final_mtre_mm"] < 1.0 for d in ok])) if ok else 0.0,
                         "median_mtre_mm": float(np.median([d["final_mtre_mm"] for d in ok])) if ok else float("nan"),
                         "numba_threads": threads, "load_after": os.getloadavg()[0]})
    print(f"\n{'views':<8} {'workers':>7} {'numba thr':>9} {'n':>3} {'failed':>6} {'wall':>8} {'sum of cases':>12} "
          f"{'speed-up':>8} {'success':>7} {'median mTRE':>11} {'load':>5}")
    for r in rows:
        base = next(q for q in rows if q["views"] == r["views"])
        print(f"{'AP' if r['views'] == 1 else 'biplane':<8} {r['workers']:>7} {r['numba_threads']:>9} {r['n']:>3} "
              f"{r['failed']:>6} {r['wall_s']:>7.1f}s {r['sum_case_s']:>11.1f}s {base['wall_s'] / r['wall_s']:>7.2f}x "
              f"{r['success_rate']:>7.0%} {r['median_mtre_mm']:>8.3f} mm {r['load_after']:>5.1f}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1))


if __name__ == "__main__":
    main()
