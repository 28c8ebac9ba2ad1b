"""The paper's positioning experiment (section 5.3) end to end, printing every number docs/experiment.md quotes:
``python benchmarks/experiment.py [--n 5] [--workers 1] [--processes] [--quick] [--seed 0] [--sensitivity]
[--budget] [--no-fine]``.

Runs the demo's phantom, registration and planning stages, then the experiment stage (manual, fixed-base and 8-DoF
guided positioning, N runs each, through the batch harness) and prints its tables. ``--sensitivity`` first prints
how the CC of the X-ray with the planned image falls with a known pose error at the plan (focal spot shifted
along the detector columns, beam tilted about the focal spot, image rolled about the beam), on the same room.
``--budget`` prints the error budget of the guided settings (the true source-pose error at the exposure split
into registration, IK / kinematic model, the residual guidance accepted, tracker noise and motion after the
reading; :mod:`carmnav.sim._budget`), first of the same experiment with guidance stopping at its coarse
tolerances (``fine=False``, the behaviour before the fine phase) on seeds of their own (``BUDGET_SEED`` + k, apart
from the judged runs' and the calibration's), then of the judged runs. ``--no-fine`` runs the judged experiment
without the fine phase. The fine phase's tolerances, derived from the CC sensitivity measured in the room, are
printed with the results. The machine, its CPU count and the 1-minute load average are printed: on a shared
machine wall times are inflated.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BUDGET_SEED = 500_000
"""First seed of the coarse-only budget runs (judged runs start at --seed, the calibration at 1 000 000)."""


def _sensitivity(ctx) -> None:
    from scipy.spatial.transform import Rotation

    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.planning import read_plan
    from carmnav.sim import DETECTOR_FACTOR, floating_image, image_cc, make_room, room_spec, xray_at_source

    ph = ctx.state["phantom"]
    r0 = default_room(ph)
    factor = 2 * DETECTOR_FACTOR if ctx.quick else DETECTOR_FACTOR
    spec = room_spec(r0.tracker_from_ct, r0.table_min_mm, r0.table_max_mm, demo_base_pose(), phantom_seed=ctx.seed,
                     phantom_spacing_mm=ph.config.spacing_mm, detector_factor=factor)
    room = make_room(spec, ph)
    t_plan = np.asarray(read_plan(ctx.out_dir / "planning" / "plan.json")["tracker_from_source"])
    flo = floating_image(room, ctx.state.get("tracker_from_ct", r0.tracker_from_ct), t_plan)
    pj = room.projector(t_plan)
    print(f"CC sensitivity at the plan ({pj.size_px[0]} px of {pj.pixel_spacing_mm[0]:.2f} mm, source-to-detector "
          f"{pj.sdd_mm:.0f} mm, one noise seed):")
    for what, values, unit in (("shift", (0, 1, 2, 3, 5, 10), "mm"), ("tilt", (0.1, 0.25, 0.5, 1.0), "deg"),
                               ("roll", (0.5, 1.0, 2.0, 5.0), "deg")):
        row = []
        for v in values:
            t = t_plan.copy()
            if what == "shift":
                t[:3, 3] += v * t[:3, 0]
            else:
                axis = t[:3, 0] if what == "tilt" else t[:3, 2]
                t[:3, :3] = Rotation.from_rotvec(np.radians(v) * axis).as_matrix() @ t[:3, :3]
            row.append(f"{v:g} {unit}: {image_cc(xray_at_source(room, t, seed=7), flo):.3f}")
        print(f"  {what}: " + ", ".join(row))


def _print_budget(title: str, summary: dict) -> None:
    from carmnav.sim import TERMS

    print(f"error budget, {title} (RMS over runs; focal spot across / along the beam mm, tilt / roll deg; in the "
          "reference's source axes):")
    for s, st in summary["settings"].items():
        b = st.get("budget")
        if s == "manual" or not b:
            continue
        print(f"  {s}: mean CC {st['cc_mean']:.3f} (with the plan's own image {st.get('cc_vs_plan_mean') or 0:.3f})")
        for k in (*TERMS, "total"):
            if k in b:
                v = b[k]
                print(f"    {k:<18} {v['lateral_mm']:7.3f} {v['axial_mm']:7.3f} {v['tilt_deg']:8.4f} "
                      f"{v['roll_deg']:7.3f}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--processes", action="store_true", help="worker processes (default: threads of this one)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sensitivity", action="store_true")
    ap.add_argument("--budget", action="store_true")
    ap.add_argument("--no-fine", action="store_true", help="guidance without its fine-alignment phase")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    from carmnav.demo import _stage_experiment, _stage_phantom, _stage_planning, _stage_registration
    from carmnav.demo._context import DemoContext
    from carmnav.demo._run import warm_up

    t0 = time.perf_counter()
    out = a.out or Path(tempfile.mkdtemp(prefix="carmnav-experiment-"))
    out.mkdir(parents=True, exist_ok=True)
    ctx = DemoContext(out, seed=a.seed, quick=a.quick)
    warm_up()
    for st in (_stage_phantom, _stage_registration, _stage_planning):
        st.run(ctx)
    if a.sensitivity:
        _sensitivity(ctx)
    if a.budget:
        before = _coarse_only(ctx, a.n)
        _print_budget(f"guidance without the fine phase, seeds {BUDGET_SEED}..{BUDGET_SEED + a.n - 1}", before)
    t1 = time.perf_counter()
    res = _stage_experiment.run(ctx, n=a.n, workers=a.workers, processes=a.processes, fine=not a.no_fine)
    t_exp = time.perf_counter() - t1
    fine = res.results.get("fine")
    if fine:
        sens = res.results["sensitivity"]
        print("CC sensitivity at the plan (this room, calibration noise seed; x columns, y rows, z beam):")
        print(f"  at the plan: {sens['cc0']:.4f}")
        for k in ("shift_x", "shift_y", "shift_z", "tilt_x", "tilt_y", "roll"):
            print(f"  {k}: " + ", ".join(f"{e:g}: {c:.4f}" for e, c in sens[k]))
        print("fine-alignment tolerances (each the error that alone loses "
              f"{fine['loss_share']:.4f} CC): focal spot x / y / z "
              + " / ".join(f"{v:.3f}" for v in fine["shift_mm"]) + " mm, tilt about x / y "
              + " / ".join(f"{v:.4f}" for v in fine["tilt_deg"]) + f" deg, roll {fine['roll_deg']:.3f} deg; "
              f"{fine['frames']} frames averaged")
    if a.budget:
        _print_budget(f"the judged runs, seeds {a.seed}..{a.seed + a.n - 1}", res.results["summary"])
    for name, table in res.section.tables:
        print(f"{name}:")
        for k, v in table.items():
            print(f"  {k}: {v}")
    print("repetition sets (CC of the final image; of the first; exposures):")
    cases = res.results["cases"]
    for row in res.results["summary"]["repetition_sets"]:
        k = row["seed"]
        ex = {c["base"]: c["exposures"] for c in cases.values() if c["seed"] == k}
        print(f"  seed {k}: " + "; ".join(f"{b} {row[b]:.3f}, {row[b + '_first']:.3f}, {ex[b]}"
                                          for b in ("manual", "fixed", "mobile") if row.get(b) is not None)
              + f"; guided above manual: final {row['guided_above_manual']}, first "
              f"{row['guided_above_manual_first_shot']}")
    print(f"experiment stage {t_exp:.1f} s, total {time.perf_counter() - t0:.1f} s; n {a.n}, workers {a.workers} "
          f"({'processes' if a.processes else 'threads'}); {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{sys.version.split()[0]}, load average {os.getloadavg()[0]:.1f}")
    return res.results


def _coarse_only(ctx, n: int) -> dict:
    """The guided settings without the fine phase on the budget seeds: their summary (:func:`carmnav.sim.
    summarise`)."""
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.planning import read_plan
    from carmnav.sim import DETECTOR_FACTOR, make_room, room_spec, run_experiment

    ph = ctx.state["phantom"]
    r0 = default_room(ph)
    factor = 2 * DETECTOR_FACTOR if ctx.quick else DETECTOR_FACTOR
    spec = room_spec(r0.tracker_from_ct, r0.table_min_mm, r0.table_max_mm, demo_base_pose(), phantom_seed=ctx.seed,
                     phantom_spacing_mm=ph.config.spacing_mm, detector_factor=factor)
    t_reg = np.asarray(ctx.state.get("tracker_from_ct", r0.tracker_from_ct), dtype=float)
    plan = read_plan(ctx.out_dir / "planning" / "plan.json")
    res = run_experiment(spec, plan, t_reg, ctx.out_dir / "budget-coarse", n=n, seed=BUDGET_SEED,
                         room=make_room(spec, ph), fine=False, settings=(2, 3),
                         calibration_shots=6 if ctx.quick else None)
    return res["summary"]


if __name__ == "__main__":
    main()
