"""Benchmark: where a registration's time goes, the speed settings against the old ones, and the CLI's cold start.

Three parts (all on the benchmark's scenes of benchmarks/registration.py: the chest CT with T12 + L1, or the 1 mm
phantom with L3; AP and lateral 512^2 views at 0.6 mm; simulated X-rays; seeded starts within 20 mm / 10 deg):

1. ``--part ab`` (default): every case is registered with each configuration of ``--configs`` in turn (the same
   X-ray, the same start, one after the other, so that all see the same machine load): wall and CPU time,
   attempts, renders, mTRE, and per case the mTRE and the covariance's size against the first configuration.
   ``before`` (the default baseline) is the defaults before the second speed pass (commit 9561e81), ``old`` those
   before the first (commit f7c4916: also restarts after a verdict failure on the residual's structure alone, the
   depth profile in 0.5 mm steps), ``new`` today's defaults; ``forward`` and ``no_narrow_before_depth`` are changes
   measured and not kept. Also the time per step of the kept run (``Result.step_times_s``).
2. ``--part cli``: ``carmnav register`` on the chest CT as a user runs it (a new process each time): without a
   cache, with ``--cache`` on an empty folder (miss: prepares and stores), and again (hit), each ``--repeats``
   times; wall times of the whole command and its registration time, against the library's ``register`` on the
   same inputs with the volume prepared and warm, measured first in the same run (the ``/ library`` column is
   issue 10's goal, at most 2), and the cache entry's size.
3. ``--part load``: the CT's load, HU -> mu and prepare, the first renders per pyramid level, from the file and
   from the cache.

    NUMBA_NUM_THREADS=2 python benchmarks/registration_speed.py --scene chest --n 8
    NUMBA_NUM_THREADS=2 python benchmarks/registration_speed.py --scene chest --n 8 --configs old new
    NUMBA_NUM_THREADS=2 python benchmarks/registration_speed.py --part cli --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from carmnav.drr import render  # noqa: E402
from carmnav.registration import mtre, perturb, prepared_volume, random_offsets, register, simulate_views  # noqa: E402
from registration import DATA, _commit, chest_scene, phantom_scene, setup  # noqa: E402

BEFORE = {"stop_on_small_rejected": False, "depth_profile_finer": True, "reuse_jacobian_at_tol": False,
          "reuse_round_jacobian": False}
"""The defaults before the second speed change (commit 9561e81): three more damped batches after a rejected
Levenberg-Marquardt step however short it was; one view's coarse depth profile one level finer (as the rest of
the depth refinement); a new Jacobian for the covariance after a last step below the tolerance, and for the first
step of a second scatter round with the same field."""

OLD = {"restart_on_structure": True, "depth_profile_step_mm": 0.5, **BEFORE}
"""The settings before the speed work (commit f7c4916): every option that changed its default since."""

CONFIGS = {"old": OLD, "before": BEFORE, "new": {},
           "forward": {"forward_jacobian": True}, "no_narrow_before_depth": {"narrow_before_depth": False}}
"""The settings compared by ``--configs``: the baselines, today's defaults, and two changes measured and not kept
(docs/registration.md, Speed)."""


def _header():
    print(f"commit {_commit()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {os.cpu_count()} CPUs, "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}; load average "
          f"{os.getloadavg()[0]:.1f}", flush=True)


def _renders(r) -> int:
    n = sum(lv["renders"] for lv in r.levels)
    return n + int((r.depth_search or {}).get("renders", 0))


def part_ab(args):
    name, vol, lab, mask = chest_scene() if args.scene == "chest" else phantom_scene()
    pts, truth, c_tr, projectors = setup(vol, lab, mask)
    dv = prepared_volume(vol)
    box = np.array([pts.min(axis=0), pts.max(axis=0)])
    li = [render(dv, truth, p, method="exact") for p in projectors]
    configs = [(label, CONFIGS[label]) for label in args.configs]
    for _, c in configs:  # warm-up (JIT) outside the timings
        register(dv, simulate_views(dv, truth, projectors, line_integrals=li, seed=999), truth, roi=box, **c)
    offsets = random_offsets(args.n, 20.0, 10.0, seed=args.seed)
    rows = []
    for nv in args.views:
        res = {label: [] for label, _ in configs}
        steps = {label: [] for label, _ in configs}
        for k, x in enumerate(offsets):
            xr = simulate_views(dv, truth, projectors[:nv], line_integrals=li[:nv], seed=k)
            init = perturb(truth, x, c_tr)
            for label, c in configs:
                t, cpu = time.perf_counter(), time.process_time()
                r = register(dv, xr, init, roi=box, **c)
                wall, cpu = time.perf_counter() - t, time.process_time() - cpu
                e = mtre(r.tracker_from_ct, truth, pts)
                sd = np.nan if r.covariance_centre is None else float(np.sqrt(np.trace(r.covariance_centre[3:, 3:])))
                res[label].append((wall, cpu, e, r.attempts, _renders(r), r.converged, sd))
                steps[label].append(r.step_times_s)
                if args.verbose:
                    print(f"  {nv} view(s) case {k} {label}: {wall:.2f} s (CPU {cpu:.2f} s), mTRE {e:.3f} mm, "
                          f"{r.attempts} attempt(s), {_renders(r)} renders; {r.message[:80]}", flush=True)
        for label, _ in configs:
            a = np.array(res[label], dtype=float)
            st = {key: float(np.median([s.get(key, 0.0) for s in steps[label]])) for key in steps[label][0]}
            row = {"scene": name, "views": nv, "config": label, "n": len(a), "median_wall_s": float(np.median(a[:, 0])),
                   "median_cpu_s": float(np.median(a[:, 1])), "median_mtre_mm": float(np.median(a[:, 2])),
                   "max_mtre_mm": float(a[:, 2].max()), "success_rate": float(np.mean(a[:, 2] < 1.0)),
                   "median_attempts": float(np.median(a[:, 3])), "median_renders": float(np.median(a[:, 4])),
                   "mtre_mm": a[:, 2].tolist(), "translation_std_mm": a[:, 6].tolist(),
                   "converged": a[:, 5].astype(bool).tolist(), "median_step_s": st}
            rows.append(row)
    print(f"\n{'scene':<22} {'views':>5} {'config':>6} {'n':>3} {'wall':>8} {'CPU':>8} {'attempts':>8} "
          f"{'renders':>8} {'success':>7} {'median mTRE':>11} {'max mTRE':>9}")
    for r in rows:
        print(f"{r['scene']:<22} {r['views']:>5} {r['config']:>6} {r['n']:>3} {r['median_wall_s']:>7.2f}s "
              f"{r['median_cpu_s']:>7.2f}s {r['median_attempts']:>8.1f} {r['median_renders']:>8.0f} "
              f"{r['success_rate']:>7.0%} {r['median_mtre_mm']:>8.3f} mm {r['max_mtre_mm']:>6.3f} mm")
    if len(configs) >= 2:
        a, b = configs[0][0], configs[-1][0]
        print(f"\nper case mTRE (mm), {a} -> {b}:")
        for nv in args.views:
            ra = [r for r in rows if r["views"] == nv and r["config"] == a][0]
            rb = [r for r in rows if r["views"] == nv and r["config"] == b][0]
            d = np.subtract(rb["mtre_mm"], ra["mtre_mm"])
            print(f"  {nv} view(s): " + ", ".join(f"{x:.3f} -> {y:.3f}" for x, y in zip(ra["mtre_mm"], rb["mtre_mm"],
                                                                                     strict=True))
                  + f"; change median {np.median(d):+.4f}, largest {d[np.argmax(np.abs(d))]:+.4f} mm")
            q = np.divide(rb["translation_std_mm"], ra["translation_std_mm"])
            print(f"    covariance (RMS translation std at the target centre), {b} / {a}: median "
                  f"{np.nanmedian(q):.4f}, range {np.nanmin(q):.4f}-{np.nanmax(q):.4f}; same verdict in every case: "
                  f"{ra['converged'] == rb['converged']}")
    print("\nmedian time per step of the kept run (s):")
    for r in rows:
        steps = ", ".join(f"{k} {v:.2f}" for k, v in r["median_step_s"].items())
        print(f"  {r['views']} view(s) {r['config']}: {steps}")
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return rows


def _cli_inputs(folder: Path):
    """The chest CT's AP and lateral X-rays and an initial pose (the first seeded start) as CLI files; (X-ray
    paths, init path, the prepared volume)."""
    from carmnav.io import write_transform, write_xray

    name, vol, lab, mask = chest_scene()
    pts, truth, c_tr, projectors = setup(vol, lab, mask)
    dv = prepared_volume(vol)
    xr = []
    for k, (img, p) in enumerate(simulate_views(dv, truth, projectors, seed=0)):
        xr.append(str(write_xray(folder / f"xray{k}.json", img.astype(np.float32), p)))
    write_transform(folder / "init.json", perturb(truth, random_offsets(1, 20.0, 10.0, seed=0)[0], c_tr), "ct",
                    "tracker")
    return xr, folder / "init.json", dv


def _du(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def part_cli(args):
    """The CLI as a user runs it, against the library in the same run: the baseline is ``register`` on the same
    inputs with the volume prepared and warm (median of ``--repeats`` after one warm-up run), in this process."""
    from carmnav.ct import load_labels, roi
    from carmnav.io import read_transform, read_xray

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        xr, init, dv = _cli_inputs(tmp)
        ct = DATA / "ct.nii.gz"
        rows = []
        lib = {}
        target = roi(load_labels(DATA / "labels.nii.gz"), "vertebrae_L1")
        for nv in args.views:
            views = [read_xray(x) for x in xr[:nv]]
            start = read_transform(init)
            register(dv, views, start, roi=target)  # warm: kernels loaded, layouts built
            ts = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                register(dv, views, start, roi=target)
                ts.append(time.perf_counter() - t)
            lib[nv] = float(np.median(ts))
            print(f"  {nv} view(s) library, prepared and warm: median {lib[nv]:.2f} s "
                  f"({', '.join(f'{x:.2f}' for x in ts)}), load {os.getloadavg()[0]:.1f}", flush=True)
        for nv in args.views:
            base = ["carmnav", "register", str(ct), *xr[:nv], "--init", str(init), "--roi", "vertebrae_L1",
                    "--labels", str(DATA / "labels.nii.gz")]
            cache = tmp / f"cache{nv}"
            runs = [("no cache", [])] * args.repeats + [("cache miss", ["--cache", str(cache)])] + \
                [("cache hit", ["--cache", str(cache)])] * args.repeats
            for j, (label, extra) in enumerate(runs):
                out = tmp / f"out{nv}_{j}" / "r.json"
                out.parent.mkdir()
                t = time.perf_counter()
                proc = subprocess.run([*base, "--out", str(out), *extra], capture_output=True, text=True)
                wall = time.perf_counter() - t
                d = json.loads(out.read_text()) if out.exists() else {}
                c = d.get("cache", {})
                rows.append({"views": nv, "run": label, "wall_s": wall, "register_s": d.get("time_s"),
                             "exit": proc.returncode, "matrix": d.get("matrix"), "covariance": d.get("covariance"),
                             "load": os.getloadavg()[0], "layouts_used": c.get("layouts_used"),
                             "layouts_store_s": c.get("layouts_store_s")})
                extra_s = f", {c['layouts_used']} stored layouts used" if c.get("layouts_used") else ""
                extra_s += f", layouts stored in {c['layouts_store_s']:.2f} s" if c.get("layouts_stored") else ""
                print(f"  {nv} view(s) {label}: wall {wall:.2f} s, registration {d.get('time_s', float('nan')):.2f} s, "
                      f"exit {proc.returncode}{extra_s}, load {os.getloadavg()[0]:.1f}", flush=True)
            stored = ", ".join(sorted(p.name for p in cache.glob("*/layouts/*")))
            print(f"  {nv} view(s) cache entry: {_du(cache) / 1e6:.0f} MB (stored layouts: {stored})")
        print(f"\n{'views':>5} {'run':<11} {'median wall':>11} {'median registration':>19} {'ratio':>6} "
              f"{'/ library':>9}")
        for nv in args.views:
            for label in ("no cache", "cache miss", "cache hit"):
                sel = [r for r in rows if r["views"] == nv and r["run"] == label]
                w = float(np.median([r["wall_s"] for r in sel]))
                g = float(np.median([r["register_s"] for r in sel if r["register_s"] is not None]))
                print(f"{nv:>5} {label:<11} {w:>10.2f}s {g:>18.2f}s {w / g:>6.2f} {w / lib[nv]:>9.2f}")
            same = {json.dumps([r["matrix"], r["covariance"]]) for r in rows if r["views"] == nv}
            print(f"      identical pose and covariance in every run: {len(same) == 1}; library median {lib[nv]:.2f} s")
        _compare_overlays(tmp, dv, xr, max(args.views))
        return rows


def _compare_overlays(tmp: Path, dv, xr, nv: int):
    """The CLI's overlays (the DRR of the finest stage's volume level) against the same overlays drawn from the
    full-resolution volume at the overlay's pixels (as before the fixed-cost change): NCC of the PNGs, of the
    DRRs behind them, and how many edge pixels of either lie within 2 pixels of the other's."""
    from PIL import Image
    from scipy.ndimage import binary_dilation

    from carmnav.drr import ncc
    from carmnav.io import read_transform, read_xray
    from carmnav.registration import write_overlay

    out = tmp / f"out{nv}_0" / "r.json"
    d = json.loads(out.read_text())
    pose = read_transform(out)
    level = min(int(lv["volume_level"]) for lv in d["levels"])
    for k, name in enumerate(d["overlays"]):
        x = read_xray(xr[k])
        new = np.asarray(Image.open(out.with_name(name)), dtype=float)
        old = np.asarray(Image.open(write_overlay(tmp / f"full_{k}.png", dv, pose, x.line_integral(), x.projector)),
                         dtype=float)
        d0 = render(dv, pose, x.projector)
        d1 = render(dv, pose, x.projector, level=level)
        pooled = d0[: d1.shape[0] * 2 ** level, : d1.shape[1] * 2 ** level].reshape(
            d1.shape[0], 2 ** level, d1.shape[1], 2 ** level).mean(axis=(1, 3))
        e_old, e_new = (a[..., 0] != a[..., 1] for a in (old, new))
        near = [float((a & binary_dilation(b, iterations=2)).sum() / max(a.sum(), 1))
                for a, b in ((e_old, e_new), (e_new, e_old))]
        print(f"  overlay {k} (volume level {level} against level 0, {new.shape[1]}x{new.shape[0]} px): NCC of the "
              f"PNGs {ncc(old.ravel(), new.ravel()):.4f}, of the DRRs {ncc(d1, pooled):.5f} (level 0 block-averaged); "
              f"edge pixels {int(e_old.sum())} -> {int(e_new.sum())}, within 2 px of the other's: "
              f"{near[0]:.0%} of the old, {near[1]:.0%} of the new")


def part_load(args):
    from carmnav.ct import load_volume
    from carmnav.registration._cache import cached_prepared_volume

    name, vol, lab, mask = chest_scene()
    pts, truth, c_tr, projectors = setup(vol, lab, mask)
    p = projectors[0].downsampled(4)
    render(prepared_volume(vol), truth, p)  # JIT
    with tempfile.TemporaryDirectory() as tmp:
        for label in ("file", "cache miss", "cache hit"):
            t = time.perf_counter()
            if label == "file":
                dv = prepared_volume(load_volume(DATA / "ct.nii.gz"))
            else:
                dv, _ = cached_prepared_volume(DATA / "ct.nii.gz", tmp)
            t_vol = time.perf_counter() - t
            firsts = []
            for lv in (2, 1, 0):
                t = time.perf_counter()
                render(dv, truth, p, level=lv)
                firsts.append(time.perf_counter() - t)
            print(f"  {label}: volume {t_vol:.2f} s; first render at level 2 / 1 / 0: "
                  + " / ".join(f"{x:.2f}" for x in firsts) + f" s; load {os.getloadavg()[0]:.1f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["ab", "cli", "load"], default="ab")
    ap.add_argument("--scene", choices=["chest", "phantom"], default="chest")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--views", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), default=["before", "new"],
                    help="settings to compare on each case, the baseline first (default: before new)")
    args = ap.parse_args()
    if args.scene == "chest" and not (DATA / "ct.nii.gz").exists():
        print(f"chest CT not found at {DATA}; nothing measured")
        return
    _header()
    rows = {"ab": part_ab, "cli": part_cli, "load": part_load}[args.part](args)
    if args.json and rows is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
