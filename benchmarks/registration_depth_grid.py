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
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, NUMBA_NUM_THREADS="
          f"{os.environ.get('NUMBA_NUM_THREADS', 'default')}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC; "
          f"load {os.getloadavg()[0]:.2f}; scene {args.scene}, AP 256^2 at 1.2 mm, planning voxel {args.factor:g}x, "
          f"{args.n} starts within {args.start_mm:g} mm / {args.start_deg:g} deg per row, restarts 0")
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
