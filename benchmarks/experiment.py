"""The paper's positioning experiment (section 5.3) end to end, printing every number docs/experiment.md quotes:
``python benchmarks/experiment.py [--n 5] [--workers 1] [--processes] [--quick] [--seed 0] [--sensitivity]``.

Runs the demo's phantom, registration and planning stages, then the experiment stage (manual, fixed-base and 8-DoF
guided positioning, N runs each, through the batch harness) and prints its tables. ``--sensitivity`` first prints
how the CC of the X-ray with the planned image falls with a known pose error at the plan (focal spot shifted
along the detector columns, beam tilted about the focal spot, image rolled about the beam), on the same room.
The machine, its CPU count and the 1-minute load average are printed: on a shared machine wall times are inflated.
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


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--processes", action="store_true", help="worker processes (default: threads of this one)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sensitivity", action="store_true")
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
    t1 = time.perf_counter()
    res = _stage_experiment.run(ctx, n=a.n, workers=a.workers, processes=a.processes)
    t_exp = time.perf_counter() - t1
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


if __name__ == "__main__":
    main()
