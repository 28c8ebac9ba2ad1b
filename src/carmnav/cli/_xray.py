"""``carmnav ii-grid`` and ``carmnav ii-calibrate``: an image intensifier's dot-grid image and its distortion
correction (carmnav.xray; docs/xray.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.cli._parse import floats
from carmnav.errors import InputError


def register(app: typer.Typer) -> None:
    @app.command("ii-grid")
    def ii_grid(
        out: Path = typer.Argument(..., help="Image file (.npy, .png, .tif, .dcm) of the grid's log image; its "
                                   "JSON sidecar goes beside it."),
        size: int = typer.Option(300, "--size", help="Detector size, pixels (square)."),
        spacing_mm: float = typer.Option(1.0, "--spacing-mm", help="Detector pixel spacing, mm."),
        pitch_mm: float = typer.Option(10.0, "--pitch-mm", help="Dot pitch of the grid plate, mm."),
        k1: float = typer.Option(0.04, "--k1", help="Pincushion coefficient of r^2 (r = 1 at the field radius)."),
        k2: float = typer.Option(0.01, "--k2", help="Pincushion coefficient of r^4."),
        twist_deg: float = typer.Option(0.57, "--twist-deg", help="S-distortion: rotation at the field radius, "
                                        "degrees."),
        shift_mm: str = typer.Option("0.3,-0.2", "--shift-mm", help="Image shift x,y on the detector, mm."),
        mas: float = typer.Option(0.05, "--mas", help="Tube current-time product, mAs (80 kVp, 3 mm Al)."),
        seed: int = typer.Option(0, help="Noise seed."),
    ) -> None:
        """Simulate an image intensifier's log image of a dot-grid plate (2 mm steel dots) with pincushion and
        S-distortion; the true distortion is recorded in the sidecar."""
        import numpy as np

        from carmnav.drr._output import IMAGE_SUFFIXES, write_rendered
        from carmnav.geometry import Projector
        from carmnav.io import ensure_folder
        from carmnav.xray import IIDistortion, PhysicsModel, distort_image, dot_grid_mass, physics_from_mass

        if out.suffix.lower() not in IMAGE_SUFFIXES:
            raise InputError(f"{out}: unknown image format {out.suffix!r}; use {', '.join(IMAGE_SUFFIXES)}")
        if size < 16 or size > 4096 or not (np.isfinite(spacing_mm) and spacing_mm > 0):
            raise InputError("--size must be 16-4096 pixels and --spacing-mm positive")
        if not (np.isfinite(pitch_mm) and pitch_mm > 0):
            raise InputError(f"--pitch-mm must be positive, got {pitch_mm}")
        ensure_folder(out.parent, "folder of the output", create=False)
        sx, sy = floats(shift_mm, 2, "--shift-mm")
        proj = Projector(1000.0, (size, size), (spacing_mm, spacing_mm), tracker_from_source=np.eye(4))
        radius = 0.5 * size * spacing_mm
        dist = IIDistortion(k1=k1, k2=k2, twist_rad=float(np.radians(twist_deg)), shift_mm=(sx, sy),
                            radius_mm=radius)
        model = PhysicsModel(mas=mas, detector="ii", scatter=None)
        det = model.detector.with_options(field_diameter_mm=2 * radius * 0.99)
        model = PhysicsModel(spectrum=model.spectrum, mas=mas, detector=det, scatter=None)
        mass = dot_grid_mass(proj, pitch_mm=pitch_mm, field_radius_mm=radius * 0.99)
        shot = physics_from_mass({"steel": mass}, proj, model, rng=seed)
        img = distort_image(shot.log, proj, dist)
        truth = {"k1": k1, "k2": k2, "twist_deg": twist_deg, "shift_mm": [sx, sy], "radius_mm": radius}
        image_path, side = write_rendered(out, img, proj, "line_integral", pitch_mm=pitch_mm, ii_distortion=truth,
                                          physics=model.describe(), seed=seed)
        typer.echo(f"{image_path} ({size}x{size}, dot grid, pitch {pitch_mm:g} mm)")
        typer.echo(str(side))

    @app.command("ii-calibrate")
    def ii_calibrate(
        grid: Path = typer.Argument(..., help="X-ray file (JSON sidecar) of the dot-grid image, log values "
                                    "(dots bright), e.g. from carmnav ii-grid."),
        pitch_mm: float = typer.Option(10.0, "--pitch-mm", help="Dot pitch of the grid plate, mm."),
        degree: int = typer.Option(5, "--degree", help="Degree of the correction polynomials (1-9)."),
        out: Path = typer.Option(Path("ii_correction.json"), "--out", help="Correction file (JSON)."),
        dewarp: Path = typer.Option(None, "--dewarp", help="An X-ray file (JSON sidecar) to correct with the fit."),
        dewarped_out: Path = typer.Option(None, "--dewarped-out", help="Image file of the corrected --dewarp "
                                          "image (default: <stem>_dewarped.npy beside --out)."),
    ) -> None:
        """Fit an image intensifier's distortion correction from its image of a dot grid: detect the dots, match
        them to the grid, fit polynomials; print the residual, write the correction (and a dewarped image)."""
        from carmnav.drr._output import write_rendered
        from carmnav.io import ensure_folder, read_xray
        from carmnav.xray import calibrate_dot_grid, dewarp_image, write_correction

        if out.resolve() == grid.resolve() or (dewarp is not None and out.resolve() == dewarp.resolve()):
            raise InputError(f"--out {out} would overwrite an input")
        ensure_folder(out.parent, "folder of --out", create=False)
        xr = read_xray(grid)
        corr = calibrate_dot_grid(xr.line_integral(), xr.projector, pitch_mm=pitch_mm, degree=degree)
        target = None
        if dewarp is not None:
            target = read_xray(dewarp)
        write_correction(out, corr)
        typer.echo(f"{out}: {corr.n_dots} dots, degree {corr.degree}, residual RMS {corr.residual_mm:.3f} mm, "
                   f"max {corr.max_residual_mm:.3f} mm")
        if target is not None:
            img = dewarp_image(target.image, target.projector, corr)
            dst = dewarped_out if dewarped_out is not None else out.with_name(f"{dewarp.stem}_dewarped.npy")
            image_path, side = write_rendered(dst, img, target.projector, target.values, dewarped_with=out.name)
            typer.echo(f"{image_path}")
            typer.echo(str(side))
