"""``run_demo``: every stage that exists, in pipeline order, on the built-in phantom or on a user's CT."""

from __future__ import annotations

import importlib
import time
from pathlib import Path

import numpy as np

from carmnav.demo._context import demo_context
from carmnav.io import atomic_write, ensure_folder, write_json
from carmnav.report import Report, Section

__all__ = ["DEMO_STAGES", "run_demo", "warm_up"]

# Pipeline order; each module has NAME and run(ctx) -> StageResult.
DEMO_STAGES = (
    "carmnav.demo._stage_phantom",
    "carmnav.demo._stage_drr",
    "carmnav.demo._stage_xray",
    "carmnav.demo._stage_appearance",
    "carmnav.demo._stage_registration",
    "carmnav.demo._stage_kinematics",
    "carmnav.demo._stage_planning",
    "carmnav.demo._stage_guidance",
    "carmnav.demo._stage_experiment",
    "carmnav.demo._stage_scene",
)


def warm_up() -> float:
    """Compile (or load from numba's on-disk cache) the compiled kernels the stages call, on tiny inputs, so that
    the stage times that follow are warm. Returns its own wall time in seconds (the one-off cost of a process)."""
    from carmnav.ct import Volume
    from carmnav.drr import render
    from carmnav.geometry import Projector, make_transform
    from carmnav.kinematics import ik_beam, ik_pose, load_device

    t0 = time.perf_counter()
    tiny = Volume(np.zeros((6, 5, 4), np.float32), np.eye(4))
    proj = Projector(100.0, (4, 4), (1.0, 1.0), tracker_from_source=make_transform(np.eye(3), [0.0, 0.0, -50.0]))
    for method in ("fast", "joseph", "exact"):
        render(tiny, np.eye(4), proj, method=method)
        render(tiny, np.stack([np.eye(4)] * 2), proj, method=method)  # the batched call
    device = load_device("arcadis-varic")
    t = device.fk(device.home)
    device.jacobian(device.home)
    for base in ("fixed", "mobile"):
        ik_beam(device, t[:3, 3], t[:3, 2], base=base, current=device.home)
    ik_pose(device, t, base="fixed", current=device.home)  # the guidance stage reads joints by 6-DoF IK
    from carmnav.xray._kernels import spectral_sum

    spectral_sum(np.zeros((4, 3)), np.ones((3, 5)), np.ones((5, 2)))  # the physics images' spectral sum
    return time.perf_counter() - t0


def run_demo(out_dir, seed: int = 0, quick: bool = False, progress: bool = True, ct=None, roi: str | None = None,
             labels=None) -> dict:
    """Run the demo into ``out_dir``; writes ``report.html`` and ``results.json`` and returns the results.

    ct : a CT file to run on instead of the phantom (labels: its label map, default labels.nii.gz beside it);
    roi : the vertebra to image (default vertebrae_L3). They are checked before anything runs
    (:func:`carmnav.demo._context.demo_context`: an InputError for a missing file, labels of another grid, a ROI
    not in the labels).

    The compiled kernels are warmed up first (:func:`warm_up`, timed separately), so each stage's ``time_s`` is
    its warm run time."""
    out = Path(out_dir)
    ctx = demo_context(out, seed=seed, quick=quick, ct=ct, roi=roi, labels=labels)
    ensure_folder(out, "demo output folder")
    subject = "the synthetic spine phantom" if ct is None else f"the CT {Path(ct).name}, {ctx.roi}"
    report = Report(f"carmnav demo: the pipeline on {subject}")
    results: dict = {"seed": seed, "quick": quick, "warm_up_s": None, "stages": {}}
    if ct is not None:
        results["subject"] = {"ct": str(ct), "labels": None if labels is None else str(labels), "roi": ctx.roi}
    modules = [importlib.import_module(m) for m in DEMO_STAGES]

    def _one(mod):
        t0 = time.perf_counter()
        res = mod.run(ctx)
        res.results["time_s"] = time.perf_counter() - t0
        report.add(res.section)
        results["stages"][mod.NAME] = res.results

    if progress:
        from rich.progress import Progress

        with Progress(transient=False) as bar:
            task = bar.add_task("demo", total=len(modules) + 1)
            bar.update(task, description="warm-up: compiled kernels")
            results["warm_up_s"] = warm_up()
            bar.advance(task)
            for mod in modules:
                bar.update(task, description=f"stage: {mod.NAME}")
                _one(mod)
                bar.advance(task)
    else:
        results["warm_up_s"] = warm_up()
        for mod in modules:
            _one(mod)
    timing = {"warm-up (once per process: JIT compile or numba cache load)": round(results["warm_up_s"], 2)}
    timing.update({f"stage: {k}": round(v["time_s"], 2) for k, v in results["stages"].items()})
    report.add(Section(
        "Timing",
        text=("Wall time of each stage in this run, in seconds, after the warm-up: the compiled kernels (DRR, "
              "kinematics) were compiled, or loaded from numba's on-disk cache, once before the first stage, and "
              "that one-off cost is the warm-up row. A stage's time includes everything it does (volume "
              "preparation, figures, file writing)."),
        tables=[("seconds", timing)]))
    atomic_write(out / "report.html", lambda p: p.write_text(report.html()), suffix=".html")
    write_json(out / "results.json", results)
    return results
