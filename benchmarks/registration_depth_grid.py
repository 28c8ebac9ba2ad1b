"""How much of one view's depth error the planning CT's grid decides.

One AP view sees depth along the beam only as magnification: at 600 mm from the source, 1 mm of depth changes
the target's image scale by 0.17 %, an edge of a 40 mm vertebra by 0.03 mm at the target. This script registers
the same X-rays on planning CTs that differ only in where their voxel grid starts (``planning_ct``'s
``origin_shift``, a fraction of the new voxel along each axis; the same spacing factor, no HU noise) and prints
the signed depth error of each, so the share of the error that the resampling alone sets is read off the table.

Data the registration's model did not make: the patient is the phantom (or ``--scene chest``: the chest CT's
T12 + L1), the X-rays are (a) the patient's exact (Siddon) line integrals, noise-free and monochromatic, and (b)
the physics model's exposure (carmnav.xray defaults, as the verdict benchmark). Starts are near the truth (within
``--start-mm`` / ``--start-deg``), so the capture range is not what is measured. Row "patient CT": registered on
the patient CT itself (no resampling), the floor. Signed depth: the error of the target centre along the beam
(+: the true centre lies further from the source than the registered one).

    NUMBA_NUM_THREADS=2 python benchmarks/registration_depth_grid.py --n 3
    NUMBA_NUM_THREADS=2 python benchmarks/registration_depth_grid.py --ablation --n 4
    NUMBA_NUM_THREADS=2 python benchmarks/registration_depth_grid.py --compare-methods phantom chest --n 20
    NUMBA_NUM_THREADS=2 python benchmarks/registration_depth_grid.py --scene chest --n 3 --methods fast
    python benchmarks/registration_depth_grid.py --scene chest --extent
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def _cases(scene: str, shifts, factor: float, n: int, start_mm: float, start_deg: float, noise_seed: int,
           methods):
    from carmnav.drr import render
    from carmnav.evaluation import _registration as ev
    from carmnav.geometry import apply
    from carmnav.registration import mtre, offset_params, perturb, prepared_volume, random_offsets, register

    key = ev.scene_key(scene=scene)
    _, pts, truth, projectors, _, _, box, _ = ev._physics_scene(*key)
    patient, _ = ev._target_scene(scene, 0, 1.0)
    proj = projectors[0]
    beam = np.asarray(proj.beam_direction, dtype=float)
    c_tr = apply(truth, pts.mean(axis=0))
    offs = random_offsets(n, start_mm, start_deg, 7)
    dv_patient = prepared_volume(patient)
    xrays = {"mono": [(render(dv_patient, truth, proj, method="exact"), proj)],
             "physics": ev.physics_xrays(key, 1, noise_seed)}
    rows = []
    for s in [None, *shifts]:
        t0 = time.perf_counter()
        dv = dv_patient if s is None else prepared_volume(
            ev.planning_ct(patient, spacing_factor=factor, noise_hu=0.0, origin_shift=float(s)))
        row = {"shift": s}
        for method in methods:
            for name, xr in xrays.items():
                depth, lateral, err = [], [], []
                for k in range(n):
                    res = register(dv, xr, perturb(truth, offs[k], c_tr), roi=box, restarts=0,
                                   depth_render_method=method)
                    e = offset_params(truth, res.tracker_from_ct, res.centre_tracker)[3:]
                    depth.append(float(e @ beam))
                    lateral.append(float(np.linalg.norm(e - (e @ beam) * beam)))
                    err.append(mtre(res.tracker_from_ct, truth, pts))
                row[method, name] = (np.array(depth), np.array(lateral), np.array(err))
        row["time_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


ABLATIONS = {
    "default": {},
    "metric ncc": {"options": {"metric": "ncc"}},
    "depth_margin_mm 60": {"options": {"depth_margin_mm": 60.0}},
    "depth_margin_mm 40": {"options": {"depth_margin_mm": 40.0}},
    "depth_margin_mm 20": {"options": {"depth_margin_mm": 20.0}},
    "no scatter field": {"options": {"scatter": False}},
    "no narrow scatter round": {"options": {"fine_scatter_rounds": 0}},
    "depth_render_method joseph": {"options": {"depth_render_method": "joseph"}},
    "planning CT smoothed 0.5 voxel": {"smooth_voxels": 0.5},
    "X-rays without scatter": {"xray_scatter": False},
}
"""``--ablation``: variants of the registration (RegistrationSettings options) and of the data, on the verdict
benchmark's own scene (its planning CT: grid shift 0.37, 15 HU noise)."""


def _ablation(scene: str, n: int, start_mm: float, start_deg: float) -> None:
    from dataclasses import replace

    from scipy.ndimage import gaussian_filter

    from carmnav.ct import Volume
    from carmnav.evaluation import _registration as ev
    from carmnav.geometry import apply
    from carmnav.registration import mtre, offset_params, perturb, prepared_volume, random_offsets, register
    from carmnav.xray import PhysicsModel, physics_from_mass

    key = ev.scene_key(scene=scene)
    dv, pts, truth, projectors, mass, materials, box, _ = ev._physics_scene(*key)
    proj = projectors[0]
    beam = np.asarray(proj.beam_direction, dtype=float)
    c_tr = apply(truth, pts.mean(axis=0))
    offs = random_offsets(n, start_mm, start_deg, 7)
    print(f"{'variant':<32} {'depth':>9} {'sd':>6} {'lateral':>8} {'mTRE':>8} {'< 1 mm':>7}")
    for name, v in ABLATIONS.items():
        vol = dv
        if v.get("smooth_voxels"):
            plan, _ = ev.physics_planning_ct(key)
            vol = prepared_volume(Volume(gaussian_filter(np.asarray(plan.hu, np.float32), v["smooth_voxels"]),
                                         plan.ct_from_voxel))
        model = PhysicsModel() if v.get("xray_scatter", True) else replace(PhysicsModel(), scatter=None)
        depth, lateral, err = [], [], []
        for k in range(n):
            rng = np.random.default_rng(1000 + k)
            xr = [(physics_from_mass(mass[0], proj, model, rng=rng, materials=materials).log, proj)]
            res = register(vol, xr, perturb(truth, offs[k], c_tr), roi=box, restarts=0, **v.get("options", {}))
            e = offset_params(truth, res.tracker_from_ct, res.centre_tracker)[3:]
            depth.append(float(e @ beam))
            lateral.append(float(np.linalg.norm(e - (e @ beam) * beam)))
            err.append(mtre(res.tracker_from_ct, truth, pts))
        d = np.array(depth)
        print(f"{name:<32} {d.mean():+6.2f} mm {d.std():6.2f} {np.mean(lateral):5.2f} mm {np.median(err):5.2f} mm "
              f"{np.mean(np.array(err) < 1.0):7.0%}", flush=True)


def _compare_methods(scenes, n: int) -> None:
    """Both depth render methods on the verdict benchmark's tuning cases (seed 101: starts within 30 mm / 15 deg,
    full register with restarts), per scene: the choice of the default is made on tuning seeds, not validation
    ones."""
    from carmnav.evaluation._registration import physics_registration_case, physics_registration_cases

    print(f"{'scene':<8} {'method':<7} {'n':>3} {'< 1 mm':>7} {'median':>9} {'p90':>9} {'max':>8} {'> 2 mm':>6} "
          f"{'called > 2 mm':>13} {'median time':>11}")
    for scene in scenes:
        cases = physics_registration_cases(n, seed=101, views=1, max_translation_mm=30.0, max_rotation_deg=15.0,
                                           scene=scene)
        for method in ("fast", "joseph"):
            recs = [physics_registration_case(**p, options={"depth_render_method": method}) for p in cases.values()]
            m = np.array([r["final_mtre_mm"] for r in recs])
            called = np.array([r["converged"] and r["depth_reliable"] for r in recs])
            t = np.median([r["register_time_s"] for r in recs])
            print(f"{scene:<8} {method:<7} {len(m):>3} {np.mean(m < 1):>7.0%} {np.median(m):6.3f} mm "
                  f"{np.quantile(m, 0.9):6.3f} mm {m.max():5.2f} mm {int(np.sum(m > 2)):>6} "
                  f"{int(np.sum(called & (m > 2))):>13} {t:9.2f} s", flush=True)


def _extent(scene: str) -> None:
    """Where the patient CT's faces lie from the target centre, how much of each face is tissue, and the X-ray's
    field of view at the target: a face that cuts the body inside that field shows as an edge in the DRR."""
    from carmnav.evaluation import _registration as ev
    from carmnav.geometry import apply

    key = ev.scene_key(scene=scene)
    _, pts, truth, projectors, _, _, _, _ = ev._physics_scene(*key)
    patient, _ = ev._target_scene(scene, 0, 1.0)
    proj = projectors[0]
    c_ct = pts.mean(axis=0)
    half = 0.5 * proj.size_px[1] * proj.pixel_spacing_mm[1] / proj.magnification_at(apply(truth, c_ct)[None])[0]
    hu = np.asarray(patient.hu)
    a = np.asarray(patient.ct_from_voxel, dtype=float)
    print(f"{scene}: shape {patient.shape}, spacing {np.round(patient.spacing, 3).tolist()} mm; field of view at the "
          f"target +-{half:.0f} mm (AP, across the image)")
    for axis in range(3):
        for end in (0, patient.shape[axis] - 1):
            face = np.take(hu, end, axis=axis)
            ijk = np.zeros(3)
            ijk[axis] = end
            d = abs(float((apply(a, ijk[None])[0] - c_ct) @ (a[:3, axis] / np.linalg.norm(a[:3, axis]))))
            print(f"  face voxel axis {axis} = {end}: {d:.0f} mm from the target centre, tissue (> -500 HU) "
                  f"{float((face > -500).mean()):.0%} of it")


def _machine() -> str:
    """The first line's machine, time and load."""
    return (f"machine: {platform.machine()}, {os.cpu_count()} CPUs, NUMBA_NUM_THREADS="
            f"{os.environ.get('NUMBA_NUM_THREADS', 'default')}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC; "
            f"load {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="phantom", choices=["phantom", "chest"])
    ap.add_argument("--n", type=int, default=3, help="registrations per planning CT and X-ray")
    ap.add_argument("--factor", type=float, default=1.3, help="planning voxel size / patient voxel size")
    ap.add_argument("--shifts", type=float, nargs="+", default=[0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875],
                    help="planning grid origin shifts, fractions of a planning voxel (0.37 is the benchmarks')")
    ap.add_argument("--start-mm", type=float, default=5.0)
    ap.add_argument("--start-deg", type=float, default=3.0)
    ap.add_argument("--noise-seed", type=int, default=1)
    ap.add_argument("--methods", nargs="+", default=["fast", "joseph"], choices=["fast", "joseph"],
                    help="RegistrationSettings.depth_render_method values to compare")
    ap.add_argument("--ablation", action="store_true",
                    help="instead: registration and data variants on the verdict benchmark's planning CT")
    ap.add_argument("--extent", action="store_true",
                    help="instead: the patient CT's faces against the target and the field of view")
    ap.add_argument("--compare-methods", nargs="*", choices=["phantom", "chest"], default=None,
                    help="instead: fast against joseph on the verdict benchmark's tuning cases of these scenes")
    args = ap.parse_args()
    if args.extent:
        _extent(args.scene)
        return
    if args.compare_methods:
        print(f"{_machine()}; one view, {args.n} tuning cases (seed 101) per scene and method")
        _compare_methods(args.compare_methods, args.n)
        return
    print(f"{_machine()}; scene {args.scene}, AP 256^2 at 1.2 mm, planning voxel {args.factor:g}x, "
          f"{args.n} starts within {args.start_mm:g} mm / {args.start_deg:g} deg per row, restarts 0")
    if args.ablation:
        print("ablation on the verdict benchmark's planning CT (grid shift 0.37, 15 HU noise), physics X-rays")
        _ablation(args.scene, args.n, args.start_mm, args.start_deg)
        return
    rows = _cases(args.scene, args.shifts, args.factor, args.n, args.start_mm, args.start_deg, args.noise_seed,
                  args.methods)
    for method in args.methods:
        print(f"\ndepth_render_method={method!r} (time: the row's registrations, both methods)")
        print(f"{'planning CT':<16} {'mono depth':>11} {'mono lat':>9} {'mono mTRE':>10} {'phys depth':>11} "
              f"{'phys lat':>9} {'phys mTRE':>10} {'time':>6}")
        for r in rows:
            name = "patient CT" if r["shift"] is None else f"shift {r['shift']:.3f}"
            cells = []
            for k in ("mono", "physics"):
                d, lat, e = r[method, k]
                cells += [f"{d.mean():+8.2f} mm", f"{lat.mean():6.2f} mm", f"{np.median(e):7.2f} mm"]
            print(f"{name:<16} {cells[0]:>11} {cells[1]:>9} {cells[2]:>10} {cells[3]:>11} {cells[4]:>9} "
                  f"{cells[5]:>10} {r['time_s']:5.0f} s")
        for k in ("mono", "physics"):
            means = np.array([r[method, k][0].mean() for r in rows if r["shift"] is not None])
            within = np.array([r[method, k][0].std() for r in rows if r["shift"] is not None])
            print(f"{method} {k}: mean depth error over the {len(means)} grids {means.mean():+.2f} mm, range "
                  f"{means.min():+.2f} to {means.max():+.2f} mm (spread between grids, sd {means.std():.2f} mm; "
                  f"within a grid, over starts, sd {np.sqrt(np.mean(within ** 2)):.2f} mm); patient CT "
                  f"{rows[0][method, k][0].mean():+.2f} mm")


if __name__ == "__main__":
    main()
