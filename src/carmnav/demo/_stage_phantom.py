"""Demo stage: build the synthetic spine phantom, write it, and show it."""

from __future__ import annotations

import time

import numpy as np

from carmnav.ct import roi
from carmnav.demo._context import DemoContext, StageResult
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.report import Section, phantom_overview

NAME = "phantom"


def run(ctx: DemoContext) -> StageResult:
    t0 = time.perf_counter()
    cfg = PhantomConfig(spacing_mm=2.0) if ctx.quick else PhantomConfig()
    ph = make_phantom(ctx.seed, cfg)
    t_gen = time.perf_counter() - t0
    paths = ph.save(ctx.out_dir / "phantom")
    ctx.state["phantom"] = ph
    rois = {n: roi(ph.labels, n) for n in ph.labels.names.values() if n.startswith("vertebrae_")}
    results = {
        "seed": ctx.seed,
        "shape": list(ph.volume.shape),
        "spacing_mm": ph.volume.spacing.tolist(),
        "generation_s": t_gen,
        "n_markers": len(ph.markers_ct),
        "files": {k: str(v.relative_to(ctx.out_dir)) for k, v in paths.items()},
        "vertebra_centres_mm": {n: r.centre_ct.tolist() for n, r in rois.items()},
    }
    section = Section(
        "Synthetic spine phantom",
        text=(f"Lumbar vertebrae L1-L5 with discs in a soft-tissue block, {len(ph.markers_ct)} spherical fiducials "
              f"of {cfg.marker_diameter_mm:g} mm on the skin. Seed {ctx.seed}, generated in {t_gen:.2f} s. "
              f"Files in phantom/: ct.nii.gz, labels.nii.gz, labels.csv, markers.json, skin.ply."),
        tables=[("phantom", {
            "grid (voxels)": " x ".join(map(str, ph.volume.shape)),
            "spacing (mm)": " x ".join(f"{s:g}" for s in ph.volume.spacing),
            "HU range": f"{ph.volume.hu.min():.0f} .. {ph.volume.hu.max():.0f}",
            **{f"{n} centre (mm, ct)": np.round(r.centre_ct, 1).tolist() for n, r in rois.items()},
        })],
        figures=[("Slices through the centre (label contours of L1-L5) and the marker layout.",
                  phantom_overview(ph.volume, ph.labels, ph.markers_ct, ph.marker_ids))],
    )
    return StageResult(section, results)
