"""DRR benchmark: carmnav's kernels against Plastimatch (exact) and DiffDRR (CPU) on the same geometry.

Run from the repository root with the project's venv (installs nothing; see benchmarks/README_drr.md):

    python benchmarks/drr.py                      # chest CT (../shared/data/chest-ct) and the phantom
    python benchmarks/drr.py --sizes 256 --repeats 3 --no-diffdrr

For each volume, size and pose it renders, interleaved repeat by repeat: carmnav fast, carmnav joseph, carmnav
exact (the oracle) and ``plastimatch drr -i exact`` on the same geometry, then (once per size) DiffDRR's Siddon
renderer on its own geometry, whose rays are read back so that carmnav's oracle renders exactly the same rays.
Times: carmnav = wall time of ``render()`` on a prepared volume after a warm-up call (the JIT compile time of
the first call is printed separately); Plastimatch = its own "Total time" line (rendering alone, the volume
already loaded; its wall time including loading is printed too); DiffDRR = wall time of ``drr(pose)`` under
``torch.no_grad()`` after a warm-up. NCC of every image against carmnav's oracle on the same rays.

Unit conversions: both renderers get the same attenuation volume, mu = 0.02 /mm * (1 + HU / 1000) with HU below
-800 set to 0 (Plastimatch's own default conversion threshold), written as a MetaImage in LPS+ axes with
identity direction (Plastimatch ignores direction cosines) and rendered with ``-P none``; Plastimatch's output is
then compared by NCC (its scale factor against carmnav is printed: Plastimatch reports mu in 1/cm-like units
divided by 10). DiffDRR's normalised "density" buffer is replaced by the same mu array.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from carmnav.ct import RAS_FROM_LPS, Volume, load_volume
from carmnav.drr import ncc, prepare, render
from carmnav.geometry import Projector, invert, make_transform

ROOT = Path(__file__).resolve().parents[1]
CHEST = ROOT / ".." / "shared" / "data" / "chest-ct" / "ct.nii.gz"
DIFFDRR_PYTHON = Path(os.environ.get("DIFFDRR_PYTHON", "/work/peers/bin/python"))
HU_THRESHOLD = -800.0


# --- Plastimatch ------------------------------------------------------------------------------------------------
def write_mha_lps(mu: np.ndarray, ct_from_voxel: np.ndarray, path: Path) -> None:
    """Write ``mu`` (I, J, K) as a MetaImage whose array axes are LPS+ with identity direction."""
    import SimpleITK as sitk

    lps_from_voxel = RAS_FROM_LPS @ ct_from_voxel  # the same matrix maps RAS to LPS
    lin = lps_from_voxel[:3, :3]
    axis_of = np.argmax(np.abs(lin), axis=0)  # the LPS axis each voxel axis runs along
    if sorted(axis_of) != [0, 1, 2] or not np.allclose(np.sort(np.abs(lin), axis=0)[:2], 0, atol=1e-6):
        raise SystemExit("Plastimatch needs an axis-aligned CT (it ignores direction cosines); resample it first")
    arr = np.transpose(mu, np.argsort(axis_of))  # array axes now LPS x, y, z
    lin_sorted = lin[:, np.argsort(axis_of)]
    idx0 = np.zeros(3)
    for ax in range(3):
        if lin_sorted[ax, ax] < 0:
            arr = np.flip(arr, axis=ax)
            idx0[ax] = arr.shape[ax] - 1
    origin = lps_from_voxel[:3, 3] + lin_sorted @ idx0
    img = sitk.GetImageFromArray(np.ascontiguousarray(arr.transpose(2, 1, 0), dtype=np.float32))
    img.SetSpacing([float(abs(lin_sorted[a, a])) for a in range(3)])
    img.SetOrigin([float(x) for x in origin])
    sitk.WriteImage(img, str(path))


def plastimatch_drr(mha: Path, out_dir: Path, iso_ct, source_ct, vup_ct, sdd_mm, size, det_mm):
    """Run ``plastimatch drr -i exact``; returns (image (rows, cols), its Projector (tracker = ct), total_s, wall_s)."""
    to_lps = np.diag([-1.0, -1.0, 1.0])
    iso = to_lps @ np.asarray(iso_ct, float)
    nrm = to_lps @ (np.asarray(source_ct, float) - np.asarray(iso_ct, float))
    sad = float(np.linalg.norm(nrm))
    nrm /= sad
    vup = to_lps @ np.asarray(vup_ct, float)
    rows, cols = size
    prefix = out_dir / "pl"
    cmd = ["plastimatch", "drr", "-A", "cpu", "-i", "exact", "-P", "none", "--sad", f"{sad:.6f}",
           "--sid", f"{sdd_mm:.6f}", "-n", " ".join(f"{x:.9f}" for x in nrm),
           "--vup", " ".join(f"{x:.9f}" for x in vup),
           "-o", " ".join(f"{x:.6f}" for x in iso), "-r", f"{rows} {cols}", "-z", f"{det_mm[0]} {det_mm[1]}",
           "-t", "raw", "-O", str(prefix), str(mha)]
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t
    total = float(re.search(r"Total time:\s*([0-9.eE+-]+)", res.stdout + res.stderr).group(1))
    img = np.fromfile(f"{prefix}0000.raw", dtype=np.float32).reshape(rows, cols)
    lines = Path(f"{prefix}0000.txt").read_text().split("\n")
    k = lines.index("Extrinsic")
    extrinsic = np.array([[float(x) for x in lines[k + 1 + r].split()] for r in range(4)])
    centre_rc = [float(x) for x in lines[0].split()]
    tracker_from_source = RAS_FROM_LPS @ invert(extrinsic)  # camera_from_world -> world (LPS) -> RAS
    proj = Projector(sdd_mm, (rows, cols), (det_mm[0] / rows, det_mm[1] / cols),
                     principal_point_px=(centre_rc[1], centre_rc[0]), tracker_from_source=tracker_from_source)
    return img, proj, total, wall


# --- DiffDRR ----------------------------------------------------------------------------------------------------
DIFFDRR_WORKER = r'''
import sys, time, json, numpy as np, torch
from diffdrr.data import read
from diffdrr.drr import DRR
from diffdrr.pose import convert
args = json.loads(sys.argv[1])
torch.set_num_threads(args["threads"])
subject = read(args["ct"], orientation="AP")
mu = np.load(args["mu"])
out = {}
for n in args["sizes"]:
    drr = DRR(subject, sdd=args["sdd"], height=n, delx=args["det_mm"] / n, renderer="siddon")
    d = drr.density
    assert tuple(d.shape) == mu.shape, (d.shape, mu.shape)
    drr.density = torch.from_numpy(mu).to(d.dtype)
    rot = torch.tensor([args["rot"]], dtype=torch.float32)
    xyz = torch.tensor([args["xyz"]], dtype=torch.float32)
    pose = convert(rot, xyz, parameterization="euler_angles", convention="ZXY")
    with torch.no_grad():
        img = drr(pose)
        ts = []
        for _ in range(args["repeats"]):
            t = time.perf_counter(); img = drr(pose); ts.append(time.perf_counter() - t)
        source, target = drr.detector(pose, None)
    np.savez(args["out"] + f"_{n}.npz", img=img[0, 0].numpy(), source=source[0].numpy(), target=target[0].numpy(),
             affine=drr._affine[0].numpy(), times=np.array(ts))
print("ok")
'''


def projector_from_rays(source, target, rows, cols) -> tuple[Projector, bool]:
    """Fit a Projector to a pinhole's source (3,) and pixel targets (rows * cols, 3); flipped if left-handed."""
    grid = target.reshape(rows, cols, 3).astype(float)
    col = (grid[0, -1] - grid[0, 0]) / (cols - 1)
    row = (grid[-1, 0] - grid[0, 0]) / (rows - 1)
    flipped = False
    z = np.cross(col, row)
    z /= np.linalg.norm(z)
    if z @ (grid.mean(axis=(0, 1)) - source) < 0:  # left-handed: mirror the columns
        flipped = True
        grid = grid[:, ::-1]
        col = -col
        z = -z
    sdd = float((grid[0, 0] - source) @ z)
    foot = source + sdd * z
    sc, sr = np.linalg.norm(col), np.linalg.norm(row)
    x, y = col / sc, row / sr
    uv = np.linalg.lstsq(np.c_[col, row], foot - grid[0, 0], rcond=None)[0]
    t = make_transform(np.c_[x, y, z], source)
    return Projector(sdd, (rows, cols), (sr, sc), principal_point_px=(uv[0], uv[1]), tracker_from_source=t), flipped


def run_diffdrr(ct_path: Path, volume: Volume, mu_full: np.ndarray, sizes, repeats, tmp: Path, det_mm, sdd):
    """DiffDRR rows for each size, or None when it is not installed."""
    if not DIFFDRR_PYTHON.exists():
        return None
    chk = subprocess.run([str(DIFFDRR_PYTHON), "-c", "import diffdrr, torch"], capture_output=True)
    if chk.returncode != 0:
        return None
    np.save(tmp / "mu.npy", mu_full)
    args = {"ct": str(ct_path), "mu": str(tmp / "mu.npy"), "sizes": list(sizes), "repeats": repeats,
            "sdd": sdd, "det_mm": det_mm, "rot": [0.0, 0.0, 0.0], "xyz": [0.0, 600.0, 0.0], "out": str(tmp / "dd"),
            "threads": os.cpu_count() or 1}
    res = subprocess.run([str(DIFFDRR_PYTHON), "-c", DIFFDRR_WORKER, json.dumps(args)], capture_output=True, text=True)
    if res.returncode != 0:
        print("DiffDRR failed:", res.stderr[-2000:], file=sys.stderr)
        return None
    out = {}
    for n in sizes:
        z = np.load(tmp / f"dd_{n}.npz")
        ct_from_world = volume.ct_from_voxel @ np.linalg.inv(z["affine"].astype(float))
        src = (ct_from_world @ np.r_[z["source"][0], 1.0])[:3]
        tgt = z["target"] @ ct_from_world[:3, :3].T + ct_from_world[:3, 3]
        proj, flipped = projector_from_rays(src, tgt, n, n)
        img = z["img"][:, ::-1] if flipped else z["img"]
        out[n] = (img, proj, float(np.median(z["times"])), flipped)
    return out


# --- the benchmark ----------------------------------------------------------------------------------------------
def poses(centre, distance):
    """(name, source position, vup) in the CT frame (RAS): AP, lateral and an oblique view."""
    views = {
        "AP": (np.array([0.0, 1.0, 0.0]), [0, 0, 1.0]),
        "lateral": (np.array([1.0, 0.0, 0.0]), [0, 0, 1.0]),
        "oblique": (np.array([0.5, 0.8, 0.33]), [0, 0, 1.0]),
    }
    for name, (d, vup) in views.items():
        d = d / np.linalg.norm(d)
        yield name, centre + distance * d, vup


def timed(fn, repeats):
    ts = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, ts


def bench_volume(name, volume: Volume, ct_path, args, tmp: Path, rows_out: list):
    det_mm = (args.detector_mm, args.detector_mm)
    t = time.perf_counter()
    pv = prepare(volume, hu_threshold=HU_THRESHOLD)
    prep_s = time.perf_counter() - t
    print(f"\n## {name}: {volume.shape} voxels, spacing {np.round(volume.spacing, 3).tolist()} mm, "
          f"prepare {prep_s * 1e3:.0f} ms, cropped to {pv.shape}")
    have_pl = shutil.which("plastimatch") is not None and not args.no_plastimatch
    mha = tmp / f"{name}.mha"
    if have_pl:
        from carmnav.ct import hu_to_mu

        write_mha_lps(hu_to_mu(volume.hu, threshold_hu=HU_THRESHOLD), volume.ct_from_voxel, mha)
    centre = volume.centre_ct()
    for n in args.sizes:
        for view, src, vup in poses(centre, args.sad):
            if have_pl:
                pl_img, proj, _, _ = plastimatch_drr(mha, tmp, centre, src, vup, args.sdd, (n, n), det_mm)
            else:
                from carmnav.geometry import beam_frame

                r = beam_frame(centre - src)
                proj = Projector(args.sdd, (n, n), (det_mm[0] / n, det_mm[1] / n),
                                 tracker_from_source=make_transform(r, src))
            times = {m: [] for m in ("fast", "joseph", "exact", "plastimatch", "plastimatch_wall")}
            first = {}
            for m in ("fast", "joseph", "exact"):
                t = time.perf_counter()
                render(pv, np.eye(4), proj, method=m)
                first[m] = time.perf_counter() - t
            imgs = {}
            for _ in range(args.repeats):  # interleaved
                for m in ("fast", "joseph", "exact"):
                    imgs[m], ts = timed(lambda m=m, proj=proj: render(pv, np.eye(4), proj, method=m), 1)
                    times[m] += ts
                if have_pl:
                    pl_img, _, total, wall = plastimatch_drr(mha, tmp, centre, src, vup, args.sdd, (n, n), det_mm)
                    times["plastimatch"].append(total)
                    times["plastimatch_wall"].append(wall)
            oracle = imgs["exact"]
            pl_med = np.median(times["plastimatch"]) if have_pl else float("nan")
            for m in ("fast", "joseph", "exact"):
                med = float(np.median(times[m]))
                rows_out.append((name, n, view, f"carmnav {m}", med, med / pl_med, ncc(imgs[m], oracle),
                                 f"first call {first[m] * 1e3:.0f} ms"))
            if have_pl:
                pos = oracle > 0.05 * oracle.max()
                scale = float(np.median(pl_img[pos] / oracle[pos]))
                rows_out.append((name, n, view, "plastimatch exact", pl_med, 1.0, ncc(pl_img, oracle),
                                 f"wall {np.median(times['plastimatch_wall']) * 1e3:.0f} ms, scale x{scale:.4f}"))
            print_rows(rows_out[-4 if have_pl else -3:])
    if not args.no_diffdrr and ct_path is not None:
        from carmnav.ct import hu_to_mu

        dd = run_diffdrr(ct_path, volume, hu_to_mu(volume.hu, threshold_hu=HU_THRESHOLD), args.sizes,
                         args.repeats_diffdrr, tmp, args.detector_mm, args.sdd)
        if dd is None:
            print("DiffDRR: not installed (see benchmarks/README_drr.md); skipped")
        for n, (img, proj, med, flipped) in (dd or {}).items():
            oracle = render(pv, np.eye(4), proj, method="exact")
            render(pv, np.eye(4), proj, method="fast")
            (fast_img, ts) = timed(lambda proj=proj: render(pv, np.eye(4), proj, method="fast"), args.repeats)
            pl_ref = [r[4] for r in rows_out if r[0] == name and r[1] == n and r[3] == "plastimatch exact"]
            pl_med = float(np.median(pl_ref)) if pl_ref else float("nan")
            rows_out.append((name, n, "DiffDRR pose", "carmnav fast", float(np.median(ts)), np.median(ts) / pl_med,
                             ncc(fast_img, oracle), ""))
            rows_out.append((name, n, "DiffDRR pose", "DiffDRR siddon (CPU)", med, med / pl_med, ncc(img, oracle),
                             "columns mirrored to carmnav's convention" if flipped else ""))
            print_rows(rows_out[-2:])


def print_rows(rows):
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4] * 1e3:.1f} | {r[5]:.2f} | {r[6]:.6f} | {r[7]} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ct", type=Path, default=CHEST)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repeats-diffdrr", type=int, default=2)
    ap.add_argument("--sad", type=float, default=600.0, help="source to isocentre (CT centre), mm")
    ap.add_argument("--sdd", type=float, default=1000.0)
    ap.add_argument("--detector-mm", type=float, default=400.0)
    ap.add_argument("--no-plastimatch", action="store_true")
    ap.add_argument("--no-diffdrr", action="store_true")
    ap.add_argument("--no-phantom", action="store_true")
    args = ap.parse_args(argv)
    import numba

    print(f"# DRR benchmark {time.strftime('%Y-%m-%d %H:%M')}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, numba {numba.__version__} ({numba.get_num_threads()} threads), "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| volume | size | view | renderer | median ms | / plastimatch | NCC vs oracle | notes |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows: list = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.ct.exists():
            bench_volume("chest-ct", load_volume(args.ct), args.ct, args, tmp, rows)
        else:
            print(f"chest CT not found at {args.ct}; skipped")
        if not args.no_phantom:
            from carmnav.phantom import make_phantom

            args_ph = argparse.Namespace(**{**vars(args), "no_diffdrr": True})
            bench_volume("phantom", make_phantom(0).volume, None, args_ph, tmp, rows)
    print("\n## summary (median over views)")
    for vol in sorted({r[0] for r in rows}):
        for n in args.sizes:
            for m in ("carmnav fast", "carmnav joseph", "carmnav exact", "plastimatch exact"):
                sel = [r for r in rows if r[0] == vol and r[1] == n and r[3] == m and r[2] != "DiffDRR pose"]
                if sel:
                    print(f"| {vol} | {n} | {m} | {np.median([r[4] for r in sel]) * 1e3:.1f} ms | "
                          f"x{np.median([r[5] for r in sel]):.2f} | NCC min {min(r[6] for r in sel):.6f} |")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
