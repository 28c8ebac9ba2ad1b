"""Demo stage: the subject. By default build the synthetic spine phantom, write it, and show it; with a user's CT
(``ctx.subject``, a :class:`carmnav.demo._subject.CtSubject` checked before the demo started) write and show
that instead. Either is left in ``ctx.state["phantom"]`` with the same attributes."""

from __future__ import annotations

import time

import numpy as np

from carmnav.ct import roi
from carmnav.demo._context import DemoContext, StageResult
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.report import Section, phantom_overview

NAME = "phantom"


def _ct_subject(ctx: DemoContext) -> StageResult:
    sub = ctx.subject
    t0 = time.perf_counter()
    paths = sub.save(ctx.out_dir / "subject")
    t_save = time.perf_counter() - t0
    ctx.state["phantom"] = sub
    r = roi(sub.labels, ctx.roi)
    from carmnav.demo._subject import vertebrae

    vs = vertebrae(sub.labels)
    results = {
        "subject": "ct", "source": str(sub.source), "roi": ctx.roi, "seed": ctx.seed,
        "shape": list(sub.volume.shape), "spacing_mm": sub.volume.spacing.tolist(),
        "body_size_mm": list(sub.config.body_size_mm), "n_markers": len(sub.markers_ct),
        "vertebrae_present": vs, "save_s": t_save,
        "files": {k: str(v.relative_to(ctx.out_dir)) for k, v in paths.items()},
        "roi_centre_mm": r.centre_ct.tolist(), "table_point_ct_mm": np.asarray(sub.table_point_ct).tolist(),
    }
    section = Section(
        "Subject: the user's CT",
        text=(f"{sub.source.name}: the body is the largest connected region above -500 HU, everything outside it "
              "(the scanner couch, the field-of-view padding) set to air; "
              f"{len(sub.markers_ct)} spherical fiducials of {sub.config.marker_diameter_mm:g} mm placed on the "
              f"posterior skin and the flanks by a seeded rule (seed {ctx.seed}) and written into the CT at 1500 "
              "HU, as the paper's markers were on the patient in the scan. The patient lies prone in the demo "
              f"room, the anterior skin on the table top, {ctx.roi} over the table's centre. Files in subject/: "
              "ct.nii.gz (the CT as the demo used it), labels.nii.gz, labels.csv, markers.json, skin.ply."),
        tables=[("subject", {
            "grid (voxels)": " x ".join(map(str, sub.volume.shape)),
            "spacing (mm)": " x ".join(f"{s:.3g}" for s in sub.volume.spacing),
            "body size LR x AP x SI (mm)": " x ".join(f"{s:.0f}" for s in sub.config.body_size_mm),
            "vertebrae present": ", ".join(v.removeprefix("vertebrae_") for v in vs),
            f"ROI {ctx.roi} centre (mm, ct)": np.round(r.centre_ct, 1).tolist(),
        })],
        figures=[("Slices through the centre (label contours) and the marker layout.",
                  phantom_overview(sub.volume, sub.labels, sub.markers_ct, sub.marker_ids))],
    )
    return StageResult(section, results)


def run(ctx: DemoContext) -> StageResult:
    if ctx.subject is not None:
        return _ct_subject(ctx)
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
