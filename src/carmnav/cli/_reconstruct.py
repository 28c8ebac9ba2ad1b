"""``carmnav capture-sim OUT_DIR``: a simulated gantry-camera sweep of the phantom; ``carmnav reconstruct
IMAGES_DIR --poses poses.json --intrinsics K.json --out MODEL_DIR``: the appearance model (tracker frame, mm)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("capture-sim")
    def capture_sim(
        out_dir: Path = typer.Argument(..., help="Folder to write images/, poses.json (tracked), poses_true.json, "
                                       "intrinsics.json, tracker_markers.json and tracker_from_ct_true.json into."),
        images: int = typer.Option(24, "--images", help="Views along the orbital sweep."),
        width: int = typer.Option(800, "--width", help="Image width, px."),
        height: int = typer.Option(600, "--height", help="Image height, px."),
        orbital_deg: tuple[float, float] = typer.Option((-45.0, 50.0), "--orbital-deg",
                                                        help="Orbital joint sweep, first and last view, deg."),
        cart_shift: float = typer.Option(6.0, "--cart-shift-mm-per-deg", help="The cart moves sideways by this "
                                         "many mm per degree of orbital angle, so the sweep's ends see the flanks "
                                         "(0: a plain orbital sweep)."),
        texture: str = typer.Option("textured", "--texture", help="Skin: textured, or weak (low contrast, "
                                    "slightly specular)."),
        tracker_sigma_mm: float = typer.Option(0.5, "--tracker-sigma-mm", help="Tracker position noise, mm."),
        tracker_sigma_deg: float = typer.Option(0.1, "--tracker-sigma-deg", help="Tracker angle noise, deg."),
        seed: int = typer.Option(0, "--seed", help="Noise seed (sensor and tracker)."),
        phantom_seed: int = typer.Option(0, "--phantom-seed", help="Seed of the phantom (as carmnav phantom)."),
    ) -> None:
        """Simulate the C-arm's gantry camera sweeping round the phantom in the demo room."""
        from rich.progress import Progress

        from carmnav.io import ensure_folder
        from carmnav.phantom import make_phantom
        from carmnav.reconstruction import CaptureConfig, simulate_capture

        cfg = CaptureConfig(n_images=images, orbital_range_deg=tuple(orbital_deg), cart_shift_mm_per_deg=cart_shift,
                            width=width, height=height,
                            texture=texture, tracker_sigma_mm=tracker_sigma_mm, tracker_sigma_deg=tracker_sigma_deg,
                            seed=seed)
        cfg.validate()
        ensure_folder(out_dir, "capture folder", create=False)
        ph = make_phantom(phantom_seed)
        with Progress(transient=True) as bar:
            task = bar.add_task("rendering", total=images)
            cap = simulate_capture(ph, cfg, progress=lambda i, n: bar.update(task, completed=i))
        for p in cap.save(out_dir).values():
            typer.echo(str(p))

    @app.command("reconstruct")
    def reconstruct_cmd(
        images_dir: Path = typer.Argument(..., help="Folder of the camera images named in --poses."),
        poses: Path = typer.Option(..., "--poses", help="Tracked camera poses file (tracker_from_camera per "
                                   "image, docs/conventions.md)."),
        intrinsics: Path = typer.Option(..., "--intrinsics", help="Camera intrinsics file (OpenCV convention)."),
        out: Path = typer.Option(..., "--out", help="New model folder: points.ply, mesh.ply, markers.json, "
                                 "cameras.json, report.json (and tracker_from_ct.json with --ct)."),
        markers: Path = typer.Option(None, "--markers", help="The tracker's marker set (markers file, frame "
                                     "tracker) to name the reconstructed markers."),
        ct: Path = typer.Option(None, "--ct", help="CT volume: also estimate an initial tracker_from_ct from the "
                                "surface (and the fiducials the CT shows)."),
        no_dense: bool = typer.Option(False, "--no-dense", help="Skip the dense cloud and the mesh."),
        seed: int = typer.Option(0, "--seed", help="Seed of the random steps (SfM, RANSAC)."),
    ) -> None:
        """Reconstruct the patient's surface and markers, metric, in the tracker frame."""
        from rich.progress import Progress

        from carmnav.errors import FormatError, InputError
        from carmnav.io import read_json
        from carmnav.reconstruction import read_camera_poses, read_intrinsics, reconstruct
        from carmnav.reconstruction._reconstruct import STEPS, load_images

        if not images_dir.is_dir():
            raise InputError(f"{images_dir}: not a folder of images")
        names, tracked = read_camera_poses(poses)
        k = read_intrinsics(intrinsics)
        marker_set = None
        if markers is not None:
            data = read_json(markers, "markers file")
            if data.get("frame") != "tracker":
                raise FormatError(f"{markers}: --markers must be the tracker's marker set (\"frame\": \"tracker\"), "
                                  f"got frame {data.get('frame')!r}")
            try:
                marker_set = ([m["id"] for m in data["markers"]], [m["position_mm"] for m in data["markers"]])
            except (KeyError, TypeError):
                raise FormatError(f"{markers}: markers must be a list of {{'id', 'position_mm'}}") from None
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise InputError(f"{out}: the model folder exists and is not empty; choose a new folder")
        volume = None
        if ct is not None:
            from carmnav.ct import load_volume

            volume = load_volume(ct)
        imgs = load_images([images_dir / n for n in names])
        steps = list(STEPS[:1]) + list(STEPS[1:3]) + ([] if no_dense else list(STEPS[3:5])) + \
            ([STEPS[5]] if ct is not None else [])
        with Progress(transient=True) as bar:
            task = bar.add_task("reconstruct", total=len(steps))

            def progress(name):
                done = steps.index(name) if name in steps else 0
                bar.update(task, completed=done, description=name)

            model = reconstruct(imgs, tracked, k, names=names, marker_set=marker_set, dense=not no_dense,
                                ct=volume, progress=progress, seed=seed)
            bar.update(task, completed=len(steps))
        model.save(out)
        r = model.report
        typer.echo(f"{out}: {r['sfm']['registered']}/{r['n_images']} images registered, camera centre residual "
                   f"{r['sim3']['centre_residual_mm']['rms']:.2f} mm rms, {len(model.markers)} markers"
                   + (f", {len(model.points)} dense points" if not no_dense else ""))
        for w in r.get("warnings", []):
            typer.echo(f"carmnav: warning: {w}", err=True)
