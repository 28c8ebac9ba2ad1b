"""``run_demo``: every stage that exists, in pipeline order, on the built-in phantom."""

from __future__ import annotations

import importlib
import time
from pathlib import Path

from carmnav.ct import atomic_write
from carmnav.demo._context import DemoContext
from carmnav.io import write_json
from carmnav.report import Report, Section

__all__ = ["DEMO_STAGES", "run_demo"]

# Pipeline order; each module has NAME and run(ctx) -> StageResult.
DEMO_STAGES = (
    "carmnav.demo._stage_phantom",
    "carmnav.demo._stage_drr",
    "carmnav.demo._stage_registration",
    "carmnav.demo._stage_kinematics",
    "carmnav.demo._stage_planning",
)


def run_demo(out_dir, seed: int = 0, quick: bool = False, progress: bool = True) -> dict:
    """Run the demo into ``out_dir``; writes ``report.html`` and ``results.json`` and returns the results."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctx = DemoContext(out, seed=seed, quick=quick)
    report = Report("carmnav demo: the pipeline on the synthetic spine phantom")
    results: dict = {"seed": seed, "quick": quick, "stages": {}}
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
            task = bar.add_task("demo", total=len(modules))
            for mod in modules:
                bar.update(task, description=f"stage: {mod.NAME}")
                _one(mod)
                bar.advance(task)
    else:
        for mod in modules:
            _one(mod)
    report.add(Section("Timing", tables=[("seconds per stage",
                                          {k: round(v["time_s"], 2) for k, v in results["stages"].items()})]))
    atomic_write(out / "report.html", lambda p: p.write_text(report.html()), suffix=".html")
    write_json(out / "results.json", results)
    return results
