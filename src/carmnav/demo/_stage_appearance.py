"""Demo stage: the appearance model. A simulated gantry-camera sweep of the phantom, reconstructed (SfM, metric
Sim3 onto the tracked camera poses, markers, dense cloud, mesh) and registered to the CT's skin, judged against
the simulation's truth: the paper's Fig. 14 (distances from M1 to the other markers), the cloud against the true
skin, and the initial ``tracker_from_ct`` (left in ``ctx.state["tracker_from_ct_surface"]``)."""

from __future__ import annotations

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, png_bytes, pyplot

NAME = "appearance"


def _fig14(scores) -> bytes:
    plt = pyplot()
    d = scores["markers"]["distance_errors"]
    ids = sorted(d, key=lambda s: int(s[1:]))
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    ax.bar(ids, [d[i]["error_mm"] for i in ids], color="#4a7")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel("distance error (mm)")
    ax.set_title(f"distance from {scores['markers']['distance_reference']}: reconstructed - true")
    fig.tight_layout()
    return png_bytes(fig)


def _views(images, idx) -> bytes:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(idx), figsize=(4.0 * len(idx), 3.2), squeeze=False)
    for ax, i in zip(axes[0], idx, strict=True):
        ax.imshow(images[i])
        ax.set_title(f"view {i}")
        ax.axis("off")
    fig.tight_layout()
    return png_bytes(fig)


def _missing_libraries() -> str | None:
    """Why the reconstruction libraries cannot be used here (None when they can): the stage is then skipped with
    that reason instead of failing the whole demo."""
    try:
        import cv2  # noqa: F401
        import open3d  # noqa: F401
        import pycolmap  # noqa: F401
    except (ImportError, OSError) as e:  # OSError: the Open3D wheel needs the system's libusb-1.0
        return (f"{type(e).__name__}: {e}. Install them with pip install -e '.[reconstruction]' (Open3D also needs "
                "the system library libusb-1.0, Debian package libusb-1.0-0)")
    return None


def run(ctx: DemoContext) -> StageResult:
    from carmnav.phantom import make_phantom

    why = _missing_libraries()
    if why is not None:
        return StageResult(Section("Appearance model (skipped)",
                                   text=f"The appearance model was not built: the reconstruction libraries (pycolmap, "
                                        f"Open3D, OpenCV) cannot be loaded: {why}. The later stages start from the "
                                        "registration's own initial pose."), {"skipped": why})
    from carmnav.demo._subject import CtSubject
    from carmnav.reconstruction import CaptureConfig, evaluate, reconstruct, simulate_capture

    ph = ctx.state.get("phantom") or make_phantom(ctx.seed)
    # quick: 6 views are too few for the wide flank-seeing sweep (19 deg steps); a plain orbital sweep instead on
    # the phantom. On a CT subject 6 (or 10) views triangulated 2 (4) markers and the surface match was off by
    # 366 (23) mm; the wide sweep's 16 views at the quick image size found 6 and 1.0 mm (chest CT, L1)
    if not ctx.quick:
        cfg = CaptureConfig(n_images=16, width=640, height=480, seed=ctx.seed)
    elif isinstance(ph, CtSubject):
        cfg = CaptureConfig(n_images=16, width=320, height=240, seed=ctx.seed)
    else:
        cfg = CaptureConfig(n_images=6, width=320, height=240, orbital_range_deg=(-35.0, 35.0),
                            cart_shift_mm_per_deg=0.0, seed=ctx.seed)
    cap = simulate_capture(ph, cfg)
    # a CT subject's skin is its body's outer surface: a chest CT's -500 HU isosurface (the default) also wraps the
    # lungs, which pulls the surface match inwards
    ct_skin = ph.skin_mesh() if isinstance(ph, CtSubject) else None
    model = reconstruct(cap.images, cap.tracked, cap.intrinsics, marker_set=(cap.marker_ids, cap.markers_tracker),
                        ct=ph.volume, ct_skin=ct_skin)
    scores = evaluate(model, cap)
    ctx.state["tracker_from_ct_surface"] = model.tracker_from_ct
    m, d, s = scores["markers"], scores.get("dense", {}), scores.get("surface_to_ct", {})
    table = {
        "views (registered / taken)": f"{model.report['sfm']['registered']} / {cfg.n_images}",
        "image size (px)": f"{cfg.width} x {cfg.height}",
        "camera centre residual to the tracker (mm rms)": round(model.report["sim3"]["centre_residual_mm"]["rms"], 3),
        "camera centre error vs truth (mm, mean)": round(scores["cameras"]["centre_error_mm_mean"], 3),
        "markers found / on the phantom": f"{m['found']} / {m['of']}",
        f"marker distance error from {m['distance_reference']} (mm, mean / max)":
            "n/a" if m["distance_error_mm_mean"] is None else
            f"{m['distance_error_mm_mean']:.2f} / {m['distance_error_mm_max']:.2f}",
        "dense points on the skin": d.get("skin_points", 0),
        "cloud to true skin (mm, median / p90)":
            f"{d['distance_mm_median']:.2f} / {d['distance_mm_p90']:.2f}" if d.get("distance_mm_median") else "n/a",
        "coverage of the visible skin": f"{100 * d.get('coverage_visible_skin', 0):.0f} %",
        "surface-to-CT initial pose error (mm / deg)":
            f"{s['translation_error_mm']:.2f} / {s['rotation_error_deg']:.2f}" if s else "n/a",
    }
    section = Section(
        "Appearance model (gantry camera: SfM, markers, dense surface, surface to CT)",
        text=(f"{cfg.n_images} simulated colour images from the camera on the detector housing, posed by the "
              f"kinematics for an orbital sweep of {cfg.orbital_range_deg[0]:.0f}..{cfg.orbital_range_deg[1]:.0f} "
              f"deg; the tracker reports each camera pose with {cfg.tracker_sigma_mm} mm / "
              f"{cfg.tracker_sigma_deg} deg noise. pycolmap SfM with the intrinsics fixed, a Sim3 onto the tracked "
              "poses, markers triangulated from the bright discs and matched to the tracker's set without known "
              "correspondence, StereoSGBM on neighbouring pairs, Poisson mesh, and ICP of the cloud onto the CT's "
              "skin from the marker correspondence. The paper (Bundler + PMVS) reported 2.16 mm mean marker "
              "distance error."),
        tables=[("appearance model vs truth", table)],
        figures=[("Three of the camera views.", _views(cap.images, [0, cfg.n_images // 2, cfg.n_images - 1]))]
        + ([("The paper's Fig. 14: distance from the reference marker to each other one, reconstructed minus true.",
             _fig14(scores))] if m["distance_errors"] else []),
    )
    results = {"config": {"n_images": cfg.n_images, "width": cfg.width, "height": cfg.height},
               "report": model.report, "scores": scores,
               "tracker_from_ct_surface": None if model.tracker_from_ct is None else model.tracker_from_ct.tolist()}
    return StageResult(section, results)

