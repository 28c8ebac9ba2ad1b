"""DRR benchmark: carmnav's kernels against Plastimatch (exact) and DiffDRR (CPU) on the same geometry.

Run from the repository root with the project's venv (installs nothing; see benchmarks/README_drr.md):

    python benchmarks/drr.py                      # every part: analytic, layouts, peers
    python benchmarks/drr.py --parts analytic layouts          # the cheap parts (no peer needed)
    python benchmarks/drr.py --parts peers --sizes 256 --repeats 3 --no-diffdrr

Three parts:

- ``analytic``: the independent oracle. Volumes whose line integrals are known in closed form: nested boxes of
  uniform mu whose faces lie on voxel faces of an oblique, anisotropic grid (the line integral of the voxel volume
  is exactly sum_k mu_k * chord_k, the chords from a slab intersection of each ray with each box), and a uniform
  sphere voxelised at 0.75 mm (mu * 2 sqrt(r^2 - d^2), up to the voxelisation of its surface). Every method,
  ``exact`` included, against that; the max abs error is printed absolute and relative to the image maximum.
- ``layouts``: the contiguous ray-axis layout copy against the stored order (``contiguous_ray_axis=False``), per
  view and method, interleaved, medians (chest CT, or the phantom when it is absent).
- ``batch``: small images (64^2, registration's case): one call per pose against one batched call, and the
  time of a one-pixel call (the per-call thread-pool launch) in the process's numba threading layer (run it again
  with ``NUMBA_THREADING_LAYER=workqueue`` to compare layers).
- ``peers``: for each volume, size and pose it renders, interleaved repeat by repeat: carmnav fast, carmnav
  joseph, carmnav exact (the reference for the NCC column; it is itself checked by the analytic part) and
  ``plastimatch drr -i exact`` on the same geometry, then (once per size) DiffDRR's Siddon renderer on its own
  geometry, whose rays are read back so that carmnav's exact renderer renders exactly the same rays. Times:
  carmnav = wall time of ``render()`` on a prepared volume after a warm-up call (the first call, with the layout
  copy and any JIT compile, is printed separately); Plastimatch = its own "Total time" line (rendering alone, the
  volume already loaded; its wall time including loading is printed too); DiffDRR = wall time of ``drr(pose)``
  under ``torch.no_grad()`` after a warm-up. NCC of every image against carmnav exact on the same rays, and the
  max abs difference of fast from exact relative to the image maximum.

Unit conversions: both renderers get the same attenuation volume, mu = 0.02 /mm * (1 + HU / 1000) with HU below
-800 set to 0 (Plastimatch's own default conversion threshold), written as a MetaImage in LPS+ axes with
identity direction (Plastimatch ignores direction cosines) and rendered with ``-P none``; Plastimatch's output is
then compared by NCC (its scale factor against carmnav is printed: Plastimatch reports mu in 1/cm-like units
divided by 10). DiffDRR's normalised "density" buffer is replaced by the same mu array.
"""

from __future__ import annotations

import argparse
import contextlib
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
            reference = imgs["exact"]
            pl_med = np.median(times["plastimatch"]) if have_pl else float("nan")
            for m in ("fast", "joseph", "exact"):
                med = float(np.median(times[m]))
                note = f"first call {first[m] * 1e3:.0f} ms"
                if m != "exact":
                    note += f", max abs diff {max_rel_diff(imgs[m], reference):.1e} of max"
                rows_out.append((name, n, view, f"carmnav {m}", med, med / pl_med,
                                 None if m == "exact" else ncc(imgs[m], reference), note))
            if have_pl:
                pos = reference > 0.05 * reference.max()
                scale = float(np.median(pl_img[pos] / reference[pos]))
                rows_out.append((name, n, view, "plastimatch exact", pl_med, 1.0, ncc(pl_img, reference),
                                 f"wall {np.median(times['plastimatch_wall']) * 1e3:.0f} ms, scale x{scale:.4f}"))
            print_rows(rows_out[-4 if have_pl else -3:])
    if not args.no_diffdrr and ct_path is not None:
        from carmnav.ct import hu_to_mu

        dd = run_diffdrr(ct_path, volume, hu_to_mu(volume.hu, threshold_hu=HU_THRESHOLD), args.sizes,
                         args.repeats_diffdrr, tmp, args.detector_mm, args.sdd)
        if dd is None:
            print("DiffDRR: not installed (see benchmarks/README_drr.md); skipped")
        for n, (img, proj, med, flipped) in (dd or {}).items():
            reference = render(pv, np.eye(4), proj, method="exact")
            render(pv, np.eye(4), proj, method="fast")
            (fast_img, ts) = timed(lambda proj=proj: render(pv, np.eye(4), proj, method="fast"), args.repeats)
            pl_ref = [r[4] for r in rows_out if r[0] == name and r[1] == n and r[3] == "plastimatch exact"]
            pl_med = float(np.median(pl_ref)) if pl_ref else float("nan")
            rows_out.append((name, n, "DiffDRR pose", "carmnav fast", float(np.median(ts)), np.median(ts) / pl_med,
                             ncc(fast_img, reference), ""))
            rows_out.append((name, n, "DiffDRR pose", "DiffDRR siddon (CPU)", med, med / pl_med, ncc(img, reference),
                             "columns mirrored to carmnav's convention" if flipped else ""))
            print_rows(rows_out[-2:])


def max_rel_diff(img: np.ndarray, ref: np.ndarray) -> float:
    """max |img - ref| relative to max |ref|."""
    return float(np.abs(img.astype(np.float64) - ref).max() / np.abs(ref).max())


def print_rows(rows):
    for r in rows:
        nc = "reference" if r[6] is None else f"{r[6]:.6f}"
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4] * 1e3:.1f} | {r[5]:.2f} | {nc} | {r[7]} |")


# --- the independent oracle: analytic line integrals --------------------------------------------------------------
# Nested boxes (voxel index ranges [lo, hi) on each axis) and their HU: the body (HU 0, mu 0.02 /mm), a dense
# block (HU 1000, mu 0.04) and a thin plate (HU 500, mu 0.03) inside it; air (HU -1000, mu 0) around.
ANALYTIC_SHAPE = (240, 200, 100)
ANALYTIC_SPACING_MM = (0.8, 0.9, 2.5)
ANALYTIC_BOXES = (((20, 220), (30, 170), (10, 90), 0.0), ((90, 150), (70, 120), (30, 70), 1000.0),
                  ((40, 200), (140, 150), (20, 80), 500.0))
SPHERE_RADIUS_MM = 60.0
SPHERE_SPACING_MM = 0.75


def oblique_ct_from_voxel(shape, spacing, angles=(0.3, -0.2, 0.5)) -> np.ndarray:
    """A rotated, anisotropic ct_from_voxel whose grid is centred on the CT origin."""
    from carmnav.geometry import from_euler

    a = np.eye(4)
    a[:3, :3] = from_euler("xyz", angles)[:3, :3] @ np.diag(spacing)
    a[:3, 3] = -a[:3, :3] @ ((np.array(shape) - 1) / 2.0)
    return a


def slab_chords_mm(o_vox: np.ndarray, d_vox: np.ndarray, seg_len: np.ndarray, lo, hi, mm_per_t) -> np.ndarray:
    """mm length inside the voxel-space box [lo, hi] of each segment o + t d, t in [0, 1] (slab method)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (np.asarray(lo, float) - o_vox) / d_vox
        tb = (np.asarray(hi, float) - o_vox) / d_vox
    par = d_vox == 0
    inside_par = (o_vox >= lo) & (o_vox <= hi)
    t0 = np.where(par, np.where(inside_par, -np.inf, np.inf), np.minimum(ta, tb)).max(axis=1)
    t1 = np.where(par, np.where(inside_par, np.inf, -np.inf), np.maximum(ta, tb)).min(axis=1)
    t0, t1 = np.maximum(t0, 0.0), np.minimum(t1, 1.0)
    return np.clip(t1 - t0, 0.0, None) * mm_per_t * seg_len


def analytic_images(ct_from_voxel, boxes, projector: Projector) -> np.ndarray:
    """Exact line integral (rows, cols) of the nested-box volume: sum over boxes of (its mu - its parent's) x chord.

    Works in voxel coordinates from the Projector's own pixel positions (no carmnav ray code): the segment from the
    source to each pixel centre, clipped to each box's faces (voxel index lo - 0.5 to hi - 0.5)."""
    from carmnav.ct import hu_to_mu

    voxel_from_ct = np.linalg.inv(ct_from_voxel)
    o = projector.tracker_from_source[:3, 3]
    pix = projector.pixel_to_detector(projector.pixel_grid().reshape(-1, 2))
    o_vox = voxel_from_ct[:3, :3] @ o + voxel_from_ct[:3, 3]
    p_vox = pix @ voxel_from_ct[:3, :3].T + voxel_from_ct[:3, 3]
    d_vox = p_vox - o_vox
    seg = np.linalg.norm(pix - o, axis=1)
    out = np.zeros(len(pix))
    parent_mu = 0.0
    for k, (ri, rj, rk, hu) in enumerate(boxes):
        mu = float(hu_to_mu(np.array([hu]))[0])
        lo = np.array([ri[0], rj[0], rk[0]]) - 0.5
        hi = np.array([ri[1], rj[1], rk[1]]) - 0.5
        out += (mu - (parent_mu if k else 0.0)) * slab_chords_mm(o_vox, d_vox, seg, lo, hi, 1.0)
        if k == 0:
            parent_mu = mu
    return out.reshape(projector.size_px)


def box_volume() -> Volume:
    hu = np.full(ANALYTIC_SHAPE, -1000.0, np.float32)
    for ri, rj, rk, v in ANALYTIC_BOXES:
        hu[ri[0]:ri[1], rj[0]:rj[1], rk[0]:rk[1]] = v
    return Volume(hu, oblique_ct_from_voxel(ANALYTIC_SHAPE, ANALYTIC_SPACING_MM))


def sphere_volume() -> Volume:
    n = int(np.ceil(2 * SPHERE_RADIUS_MM / SPHERE_SPACING_MM)) + 4
    c = (n - 1) / 2.0
    i = (np.arange(n) - c) * SPHERE_SPACING_MM
    r2 = i[:, None, None] ** 2 + i[None, :, None] ** 2 + i[None, None, :] ** 2
    hu = np.where(r2 <= SPHERE_RADIUS_MM ** 2, 0.0, -1000.0).astype(np.float32)
    return Volume(hu, oblique_ct_from_voxel((n, n, n), (SPHERE_SPACING_MM,) * 3))


def sphere_images(projector: Projector) -> np.ndarray:
    """mu * 2 sqrt(r^2 - d^2) for the sphere centred on the CT origin (d: the ray's distance from the centre)."""
    from carmnav.ct import MU_WATER_PER_MM

    o = projector.tracker_from_source[:3, 3]
    pix = projector.pixel_to_detector(projector.pixel_grid().reshape(-1, 2))
    d = (pix - o) / np.linalg.norm(pix - o, axis=1, keepdims=True)
    dist2 = np.sum(o ** 2) - (d @ -o) ** 2
    return (MU_WATER_PER_MM * 2 * np.sqrt(np.clip(SPHERE_RADIUS_MM ** 2 - dist2, 0, None))).reshape(projector.size_px)


def posed_projectors(centre, args, n):
    from carmnav.geometry import beam_frame

    for view, src, _ in poses(centre, args.sad):
        yield view, Projector(args.sdd, (n, n), (args.detector_mm / n,) * 2,
                              tracker_from_source=make_transform(beam_frame(centre - src), src))


def bench_analytic(args) -> None:
    print("\n## analytic oracle: every method against closed-form line integrals")
    print("| volume | size | view | renderer | median ms | max abs error | / image max | mean abs error / image max "
          "| NCC vs analytic |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    boxes = box_volume()
    cases = [("boxes (exact)", boxes, lambda proj: analytic_images(boxes.ct_from_voxel, ANALYTIC_BOXES, proj)),
             ("sphere 0.75 mm (voxelised)", sphere_volume(), sphere_images)]
    summary = {}
    for vname, vol, truth_of in cases:
        pv = prepare(vol)
        for n in args.sizes:
            for view, proj in posed_projectors(np.zeros(3), args, n):
                truth = truth_of(proj)
                for m in ("fast", "joseph", "exact"):
                    render(pv, np.eye(4), proj, method=m)  # warm-up (layout copy, JIT cache)
                    img, ts = timed(lambda m=m, proj=proj, pv=pv: render(pv, np.eye(4), proj, method=m),
                                    args.repeats)
                    diff = np.abs(img.astype(np.float64) - truth)
                    err, rel, mean_rel = float(diff.max()), float(diff.max() / truth.max()), float(diff.mean()
                                                                                                  / truth.max())
                    summary.setdefault((vname, m), []).append((rel, mean_rel))
                    print(f"| {vname} | {n} | {view} | carmnav {m} | {np.median(ts) * 1e3:.1f} | {err:.2e} | "
                          f"{rel:.1e} | {mean_rel:.1e} | {ncc(img, truth):.6f} |")
    print("\n| volume | renderer | worst max abs error / image max | worst mean abs error / image max |")
    print("| --- | --- | --- | --- |")
    for (vname, m), rels in summary.items():
        print(f"| {vname} | carmnav {m} | {max(r[0] for r in rels):.1e} | {max(r[1] for r in rels):.1e} |")


def bench_layouts(args) -> None:
    """contiguous_ray_axis=True against False, per view and method, interleaved, medians."""
    n = args.layout_size
    if args.ct.exists():
        name, pv = "chest-ct", prepare(load_volume(args.ct), hu_threshold=HU_THRESHOLD)
    else:
        from carmnav.phantom import make_phantom

        name, pv = "phantom", prepare(make_phantom(0).volume, hu_threshold=HU_THRESHOLD)
    print(f"\n## layout copies: {name}, {n}^2, median of {args.repeats}, interleaved, "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| view | method | contiguous (ms) | stored order (ms) | speed-up | max abs diff / max |")
    print("| --- | --- | --- | --- | --- | --- |")
    notes = []
    for view, proj in posed_projectors(pv.ct_from_voxel[:3, :3] @ ((np.array(pv.shape) - 1) / 2)
                                       + pv.ct_from_voxel[:3, 3], args, n):
        if view == "oblique":
            continue
        for m in ("fast", "joseph", "exact"):
            ts = {True: [], False: []}
            imgs = {}
            for c in (True, False):
                render(pv, np.eye(4), proj, method=m, contiguous_ray_axis=c)  # warm-up (builds the layout)
            for _ in range(args.repeats):
                for c in (True, False):
                    imgs[c], t1 = timed(lambda m=m, c=c, proj=proj: render(pv, np.eye(4), proj, method=m,
                                                                          contiguous_ray_axis=c), 1)
                    ts[c] += t1
            a, b = np.median(ts[True]) * 1e3, np.median(ts[False]) * 1e3
            diff = max_rel_diff(imgs[True], imgs[False])
            print(f"| {view} | {m} | {a:.0f} | {b:.0f} | {b / a:.2f} | {diff:.1e} |")
            if diff > 1e-6:
                bad = np.abs(imgs[True].astype(np.float64) - imgs[False]) > 1e-4 * np.abs(imgs[False]).max()
                notes.append(f"{view} {m}: {int(bad.sum())} pixels differ by more than 1e-4 of the maximum, in rows "
                             f"{np.unique(np.nonzero(bad)[0]).tolist()}")
    for note in notes:
        print(f"layouts differ: {note}")


def bench_peers(args) -> None:
    print("| volume | size | view | renderer | median ms | / plastimatch | NCC vs carmnav exact | notes |")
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
    print("| volume | size | renderer | median | / Plastimatch | NCC vs carmnav exact |")
    print("| --- | --- | --- | --- | --- | --- |")
    for vol in sorted({r[0] for r in rows}):
        for n in args.sizes:
            for m in ("carmnav fast", "carmnav joseph", "carmnav exact", "plastimatch exact"):
                sel = [r for r in rows if r[0] == vol and r[1] == n and r[3] == m and r[2] != "DiffDRR pose"]
                if sel:
                    nc = ("reference" if sel[0][6] is None else f"NCC min {min(r[6] for r in sel):.6f}")
                    print(f"| {vol} | {n} | {m} | {np.median([r[4] for r in sel]) * 1e3:.1f} ms | "
                          f"x{np.median([r[5] for r in sel]):.2f} | {nc} |")


def bench_batch(args) -> None:
    """Small images (registration's case): one call per pose against one call for a batch of poses, and the cost
    of a call that renders one pixel (the per-call thread-pool launch), in this process's numba threading layer."""
    import numba

    from carmnav.geometry import from_euler
    from carmnav.phantom import make_phantom

    pv = prepare(make_phantom(0).volume)
    n, b = args.batch_size_px, args.batch_poses
    proj = next(posed_projectors(np.zeros(3), args, n))[1]
    rng = np.random.default_rng(0)
    batch = np.stack([from_euler("xyz", rng.normal(scale=0.05, size=3), rng.normal(scale=5.0, size=3))
                      for _ in range(b)])
    one_px = Projector(args.sdd, (1, 1), (1.0, 1.0), tracker_from_source=proj.tracker_from_source)
    render(pv, batch, proj)  # warm-up
    render(pv, np.eye(4), one_px)
    singles, batched, launch = [], [], []
    for _ in range(args.repeats):  # interleaved
        _, ts = timed(lambda: [render(pv, p, proj) for p in batch], 1)
        singles.append(ts[0] / b)
        _, ts = timed(lambda: render(pv, batch, proj), 1)
        batched.append(ts[0] / b)
        _, ts = timed(lambda: render(pv, np.eye(4), one_px), 20)
        launch.append(float(np.median(ts)))
    layer = numba.threading_layer()
    print(f"\n## batches: phantom, {n}^2, {b} poses, median of {args.repeats}, numba threading layer {layer!r} "
          f"(NUMBA_THREADING_LAYER={os.environ.get('NUMBA_THREADING_LAYER', 'unset')}), "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| threading layer | single calls (ms per pose) | one batched call (ms per pose) | one-pixel call (ms) |")
    print("| --- | --- | --- | --- |")
    print(f"| {layer} | {np.median(singles) * 1e3:.2f} | {np.median(batched) * 1e3:.2f} | "
          f"{np.median(launch) * 1e3:.3f} |")



# --- cold start and memory ----------------------------------------------------------------------------------------
MEASURE = r"""
import json, resource, subprocess, sys, time
t = time.perf_counter()
res = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_bytes": ru.ru_maxrss * 1024,
                  "rc": res.returncode, "stdout": res.stdout[-2000:], "stderr": res.stderr[-2000:]}))
"""

LIBRARY_FIRST_DRR = r"""
import sys, time
t0 = time.perf_counter()
import numpy as np
from carmnav.ct import load_volume
from carmnav.drr import render
from carmnav.geometry import Projector, beam_frame, make_transform
t1 = time.perf_counter()
vol = load_volume(sys.argv[1])
t2 = time.perf_counter()
n, det, sad, sdd = int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
c = vol.centre_ct()
src = c + np.array([0.0, sad, 0.0])  # anterior: an AP view
proj = Projector(sdd, (n, n), (det / n, det / n), tracker_from_source=make_transform(beam_frame(c - src), src))
img = render(vol, np.eye(4), proj, hu_threshold=-800.0)
t3 = time.perf_counter()
print(f"import {t1 - t0:.2f} s, load {t2 - t1:.2f} s, first render (prepare + layout + sums + cast) {t3 - t2:.2f} s; "
      f"max {float(img.max()):.4f}")
"""


LIBRARY_FIRST_DRR_OVERLAPPED = r"""
import sys, time
t0 = time.perf_counter()
from concurrent.futures import ThreadPoolExecutor
from carmnav.ct import load_volume
pool = ThreadPoolExecutor(1)
loading = pool.submit(load_volume, sys.argv[1])  # inflates while the DRR stage is imported and its kernels load
import numpy as np
from carmnav.drr import render
from carmnav.geometry import Projector, beam_frame, make_transform
try:
    from carmnav.drr._warm import load_kernels
except ImportError:  # a baseline tree from before it
    load_kernels = None
if load_kernels is not None:
    load_kernels()
t1 = time.perf_counter()
vol = loading.result()
t2 = time.perf_counter()
n, det, sad, sdd = int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
c = vol.centre_ct()
src = c + np.array([0.0, sad, 0.0])  # anterior: an AP view
proj = Projector(sdd, (n, n), (det / n, det / n), tracker_from_source=make_transform(beam_frame(c - src), src))
img = render(vol, np.eye(4), proj, hu_threshold=-800.0)
t3 = time.perf_counter()
print(f"imports and kernel loads (load started first) {t1 - t0:.2f} s, rest of the load {t2 - t1:.2f} s, first render "
      f"{t3 - t2:.2f} s; "
      f"max {float(img.max()):.4f}")
"""


WARM_JIT_CACHE = r"""
import numpy as np
import carmnav.drr._prepare_kernels as prepare_kernels
from carmnav.ct import Volume
from carmnav.drr import render
from carmnav.geometry import Projector, make_transform
proj = Projector(100.0, (4, 4), (1.0, 1.0), tracker_from_source=make_transform(np.eye(3), [2.5, 2.0, -50.0]))
for limit in (1 << 25, 0):  # float64 sums, then the block format of large CTs
    prepare_kernels.FULL_PREFIX_MAX_VOXELS = limit
    render(Volume(np.full((6, 5, 4), 100.0, np.float32), np.eye(4)), np.eye(4), proj, hu_threshold=-800.0)
"""


def measured(cmd: list[str], env: dict | None = None) -> dict:
    """Wall time, CPU time (user + system, all threads) and peak resident memory of ``cmd`` run in a fresh process
    (getrusage of the waited child), in the environment ``env`` (default: this one). On a machine shared with
    other jobs the CPU time is the steadier figure."""
    res = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True, check=True, env=env)
    out = json.loads(res.stdout)
    if out["rc"] != 0:
        raise SystemExit(f"{' '.join(cmd[:3])}... failed ({out['rc']}): {out['stderr']}")
    return out


def resampled_slices(volume: Volume, n_slices: int) -> Volume:
    """``volume`` linearly resampled along k to ``n_slices`` slices over the same extent (cell-centred), HU
    rounded to integers as a CT file holds them."""
    n = volume.shape[2]
    f = n / n_slices
    x = np.clip((np.arange(n_slices) + 0.5) * f - 0.5, 0, n - 1)  # new slice centres in old index units
    k0 = np.floor(x).astype(int)
    k1 = np.minimum(k0 + 1, n - 1)
    w = (x - k0).astype(np.float32)
    hu = np.empty(volume.shape[:2] + (n_slices,), dtype=np.float32)
    for i in range(0, volume.shape[0], 32):  # in slabs: the parent's memory is not what is measured, but small
        a = volume.hu[i:i + 32]
        hu[i:i + 32] = np.round(a[:, :, k0] * (1 - w) + a[:, :, k1] * w)
    new_from_old = np.eye(4)
    new_from_old[2, 2] = f
    new_from_old[2, 3] = 0.5 * f - 0.5
    return Volume(hu, volume.ct_from_voxel @ new_from_old, name=f"{volume.name} at {n_slices} slices")


def inflate_alone_s(path: Path, repeats: int) -> float:
    """Median wall time of inflating the gzip stream of ``path`` alone, in this process, on one thread (ISA-L's
    reader when installed, else the standard library's), into a reused 16 MB buffer: the floor of any loader that
    inflates the one deflate stream of a .nii.gz on one core."""
    from carmnav.ct._io import _gzip_reader

    buf = memoryview(bytearray(16 << 20))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        with open(path, "rb") as f, contextlib.closing(_gzip_reader(f)) as reader:
            while reader.readinto(buf):
                pass
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_cold(args) -> None:
    """Time to the first DRR from a fresh process (CLI and library) and its peak memory per CT voxel, on the chest
    CT as stored and resampled to thinner slices, with Plastimatch's whole command on the same volume.

    With ``--cold-baseline-src DIR`` every carmnav run is repeated, run by run, with ``PYTHONPATH=DIR`` (e.g. the
    ``src`` folder of ``git archive`` of an earlier commit): rows marked "baseline", measured under the same load."""
    from carmnav.ct import hu_to_mu, save_volume

    if not args.ct.exists():
        print(f"chest CT not found at {args.ct}; cold-start part skipped")
        return
    n, det = args.cold_size, args.detector_mm
    have_pl = shutil.which("plastimatch") is not None and not args.no_plastimatch
    carmnav_cli = shutil.which("carmnav") or str(Path(sys.executable).with_name("carmnav"))
    print(f"\n## cold start: first {n}^2 DRR (AP view, HU >= -800, fast) from a fresh process, median of "
          f"{args.cold_repeats}; peak = max resident set size of that process / CT voxels; files in the page cache")
    if not have_pl:
        print("Plastimatch: not installed (apt-get install plastimatch); its rows are missing")
    print("| CT | voxels | file | run | wall (s) | / Plastimatch | CPU (s) | / Plastimatch | peak (GB) | bytes / voxel "
          "| notes |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    variants = [("", None)]
    if args.cold_baseline_src is not None:
        env = dict(os.environ, PYTHONPATH=str(args.cold_baseline_src.resolve()))
        variants.append((", baseline", env))
        print(f"baseline rows: PYTHONPATH={args.cold_baseline_src}, alternating run by run with this tree's")
        subprocess.run([sys.executable, "-c", WARM_JIT_CACHE], env=env, check=True)  # not timed: fills its cache
    base = load_volume(args.ct)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n_slices in args.cold_slices:
            if n_slices == base.shape[2]:
                vol, files = base, [args.ct]
            else:
                vol = resampled_slices(base, n_slices)
                files = []
                for suffix in (".nii.gz", ".nii"):
                    files.append(save_volume(vol, tmp / f"ct_{n_slices}{suffix}"))
            voxels = int(np.prod(vol.shape))
            name = f"chest {vol.shape[0]}x{vol.shape[1]}x{vol.shape[2]} ({vol.spacing[2]:.3g} mm slices)"
            pl_wall = pl_cpu = float("nan")
            rows = []
            if have_pl:
                mha = tmp / f"mu_{n_slices}.mha"
                write_mha_lps(hu_to_mu(vol.hu, threshold_hu=HU_THRESHOLD), vol.ct_from_voxel, mha)
                centre = vol.centre_ct()
                to_lps = np.diag([-1.0, -1.0, 1.0])
                cmd = ["plastimatch", "drr", "-A", "cpu", "-i", "exact", "-P", "none", "--sad", f"{args.sad}",
                       "--sid", f"{args.sdd}", "-n", "0 -1 0", "--vup", "0 0 1",
                       "-o", " ".join(f"{x:.6f}" for x in to_lps @ centre), "-r", f"{n} {n}", "-z", f"{det} {det}",
                       "-t", "raw", "-O", str(tmp / "pl"), str(mha)]
                runs = [measured(cmd) for _ in range(args.cold_repeats)]
                pl_wall = float(np.median([r["wall_s"] for r in runs]))
                pl_cpu = float(np.median([r["cpu_s"] for r in runs]))
                rows.append(("mu .mha (float32)", "plastimatch drr -i exact", runs, "whole command, reads its MHA"))
            for f in files:
                sp = det / n
                c = vol.centre_ct()
                cli = [carmnav_cli, "drr", str(f), "--source-pose", f"{c[0]},{c[1] + args.sad},{c[2]},90,180,90",
                       "--sdd-mm", f"{args.sdd}", "--size", str(n), "--spacing-mm", f"{sp}", "--hu-threshold",
                       "-800", "--out", str(tmp / "cli.npy")]
                geometry = [str(f), str(n), str(det), str(args.sad), str(args.sdd)]
                lib = [sys.executable, "-c", LIBRARY_FIRST_DRR, *geometry]
                lib_overlapped = [sys.executable, "-c", LIBRARY_FIRST_DRR_OVERLAPPED, *geometry]
                kind = "".join(Path(f).suffixes[-2:]) if str(f).endswith(".gz") else Path(f).suffix
                for label, cmd in (("carmnav drr (CLI)", cli), ("library: load_volume + render", lib),
                                   ("library: load_volume on a thread during the imports and load_kernels()",
                                    lib_overlapped)):
                    runs = {tag: [] for tag, _ in variants}
                    for _ in range(args.cold_repeats):
                        for tag, env in variants:
                            runs[tag].append(measured(cmd, env))
                    for tag, _ in variants:
                        note = ""
                        if label.startswith("library"):  # the split of the median run
                            mid = sorted(runs[tag], key=lambda r: r["wall_s"])[len(runs[tag]) // 2]
                            note = mid["stdout"].strip().splitlines()[0]
                            if kind == ".nii.gz" and not tag:
                                note += f"; inflate alone {inflate_alone_s(Path(f), args.cold_repeats):.2f} s"
                        rows.append((f"HU {kind} (int16)", label + tag, runs[tag], note))
            for kind, label, runs, note in rows:
                wall = float(np.median([r["wall_s"] for r in runs]))
                cpu = float(np.median([r["cpu_s"] for r in runs]))
                peak = float(np.median([r["maxrss_bytes"] for r in runs]))
                print(f"| {name} | {voxels / 1e6:.1f} M | {kind} | {label} | {wall:.2f} | {wall / pl_wall:.2f} | "
                      f"{cpu:.2f} | {cpu / pl_cpu:.2f} | {peak / 1e9:.2f} | {peak / voxels:.1f} | {note} |", flush=True)
            print(f"load average {os.getloadavg()[0]:.2f}", flush=True)


PARTS = ("analytic", "layouts", "batch", "peers", "cold")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                    help="analytic: every method against closed-form line integrals; layouts: the layout copy "
                         "speed-up; batch: batched against single small renders; peers: Plastimatch and DiffDRR; "
                         "cold: first DRR from a fresh process and its peak memory (default: all)")
    ap.add_argument("--ct", type=Path, default=CHEST)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--layout-size", type=int, default=256)
    ap.add_argument("--batch-size-px", type=int, default=64, help="detector side of the batch part")
    ap.add_argument("--batch-poses", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repeats-diffdrr", type=int, default=2)
    ap.add_argument("--sad", type=float, default=600.0, help="source to isocentre (CT centre), mm")
    ap.add_argument("--sdd", type=float, default=1000.0)
    ap.add_argument("--detector-mm", type=float, default=400.0)
    ap.add_argument("--cold-slices", type=int, nargs="+", default=[133, 532],
                    help="cold part: the chest CT as stored (133) and resampled to these slice counts")
    ap.add_argument("--cold-size", type=int, default=512, help="cold part: detector side, pixels")
    ap.add_argument("--cold-repeats", type=int, default=3)
    ap.add_argument("--cold-baseline-src", type=Path, default=None,
                    help="cold part: also time carmnav with PYTHONPATH set to this src folder (an earlier commit), "
                         "alternating run by run")
    ap.add_argument("--blocked-sums", action="store_true",
                    help="the fast method's block cumulative sums at every size (the format of CTs above 2^25 "
                         "voxels), to time that format on smaller ones")
    ap.add_argument("--no-plastimatch", action="store_true")
    ap.add_argument("--no-diffdrr", action="store_true")
    ap.add_argument("--no-phantom", action="store_true")
    args = ap.parse_args(argv)
    import numba

    if args.blocked_sums:
        import carmnav.drr._prepare_kernels as prepare_kernels

        prepare_kernels.FULL_PREFIX_MAX_VOXELS = 0

    print(f"# DRR benchmark {time.strftime('%Y-%m-%d %H:%M')}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, numba {numba.__version__} ({numba.get_num_threads()} threads), "
          f"load average {os.getloadavg()[0]:.2f}; parts: {' '.join(args.parts)}"
          + ("; block cumulative sums at every size" if args.blocked_sums else ""))
    if "analytic" in args.parts:
        bench_analytic(args)
    if "layouts" in args.parts:
        bench_layouts(args)
    if "batch" in args.parts:
        bench_batch(args)
    if "peers" in args.parts:
        bench_peers(args)
    if "cold" in args.parts:
        bench_cold(args)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
