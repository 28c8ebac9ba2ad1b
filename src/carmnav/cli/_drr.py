"""``carmnav drr CT``: render a DRR (or a simulated X-ray) of a CT from a source pose."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.errors import GeometryError, InputError


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise GeometryError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise GeometryError(f"{what} must be {n} comma-separated numbers, got {len(vals)} in {text!r}")
    return vals


def _size(text: str) -> tuple[int, int]:
    """``512`` or ``ROWSxCOLS``."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        raise GeometryError(f"--size must be N or ROWSxCOLS (e.g. 512 or 480x640), got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2:
        raise GeometryError(f"--size must be N or ROWSxCOLS, got {text!r}")
    return vals[0], vals[1]


def register(app: typer.Typer) -> None:
    @app.command()
    def drr(
        ct: Path = typer.Argument(..., help="CT volume: .nii/.nii.gz, .nrrd, .mha or a DICOM series folder."),
        source_pose: str = typer.Option(..., "--source-pose", help="x,y,z,alpha_deg,beta_deg,gamma_deg: the "
                                        "focal spot (mm) and the beam's direction angles with the x, y, z axes "
                                        "(degrees), in the CT frame (RAS) unless --tracker-from-ct is given."),
        roll_deg: float = typer.Option(0.0, "--roll-deg", help="Image roll about the beam, degrees (0: see "
                                       "docs/drr.md; for a vertical beam going up, columns run along +x)."),
        sdd: float = typer.Option(1000.0, "--sdd", help="Source-to-detector distance, mm."),
        size: str = typer.Option("512", "--size", help="Detector size in pixels: N or ROWSxCOLS."),
        spacing: float = typer.Option(0.5, "--spacing", help="Detector pixel spacing, mm."),
        out: Path = typer.Option(Path("drr.png"), "--out", help="Image file: .png (8-bit), .npy, .tif (float32) "
                                 "or .dcm; the geometry goes to a JSON sidecar beside it (drr.json)."),
        tracker_from_ct: Path = typer.Option(None, "--tracker-from-ct", help="Transform file placing the CT in "
                                             "the tracker frame; the source pose is then in the tracker frame."),
        method: str = typer.Option("fast", help="fast (exact path, column runs), exact (Siddon) or joseph "
                                   "(bilinear)."),
        labels: Path = typer.Option(None, help="Label map for --label (default: labels.nii.gz beside the CT)."),
        label: list[str] = typer.Option(None, "--label", help="Render only these structures (repeatable), "
                                        "e.g. --label vertebrae_L1."),
        hu_threshold: float = typer.Option(None, "--hu-threshold", help="Voxels below this HU are air (e.g. "
                                           "-800 as Plastimatch, 200 for bone only)."),
        level: int = typer.Option(0, help="Pyramid level: 1 renders half the pixels per axis (2x the spacing)."),
        xray: bool = typer.Option(False, "--xray", help="Write a simulated X-ray (intensity, I = I0 exp(-DRR)) "
                                  "instead of the line integrals."),
        i0: float = typer.Option(1e4, "--i0", help="Photons per pixel without an object (--xray)."),
        noise: bool = typer.Option(True, "--noise/--no-noise", help="Poisson noise (--xray)."),
        scatter_fraction: float = typer.Option(0.0, "--scatter-fraction", help="Scatter as a fraction of the "
                                               "primary (--xray)."),
        scatter_sigma_mm: float = typer.Option(20.0, "--scatter-sigma-mm", help="Scatter blur on the detector."),
        seed: int = typer.Option(0, help="Noise seed (--xray)."),
    ) -> None:
        """Render a DRR (line integrals of attenuation) or a simulated X-ray of CT from a source pose."""
        import numpy as np

        from carmnav.ct import load_labels, load_volume
        from carmnav.drr import intensity_from_line_integral, render
        from carmnav.drr._output import IMAGE_SUFFIXES, sidecar_path, write_rendered
        from carmnav.geometry import Projector, SourcePose, transform_from_source_pose
        from carmnav.io import read_transform

        if out.suffix.lower() not in IMAGE_SUFFIXES:
            raise InputError(f"--out {out}: unknown image format {out.suffix!r}; use {', '.join(IMAGE_SUFFIXES)}")
        if sidecar_path(out).resolve() == ct.resolve():
            raise InputError(f"--out {out}: its sidecar would overwrite the input {ct}")
        x, y, z, a, b, g = _floats(source_pose, 6, "--source-pose")
        pose = SourcePose(x, y, z, *np.radians([a, b, g]), roll=float(np.radians(roll_deg)))
        rows, cols = _size(size)
        projector = Projector(sdd, (rows, cols), (spacing, spacing),
                              tracker_from_source=transform_from_source_pose(pose))
        t_ct = np.eye(4) if tracker_from_ct is None else read_transform(tracker_from_ct, "ct", "tracker")
        vol = load_volume(ct)
        mask = None
        if label:
            lab_path = labels if labels is not None else ct.parent / "labels.nii.gz"
            mask = load_labels(lab_path)
        img = render(vol, t_ct, projector, method=method, level=level, mask=mask, labels=label or None,
                     hu_threshold=hu_threshold)
        if level:
            projector = projector.downsampled(2**level)
        if not np.any(img > 0):
            typer.echo("carmnav: warning: the CT is not in the beam (the image is empty); check the source pose",
                       err=True)
        values = "line_integral"
        extra = {"tracker_from_ct": t_ct, "method": method, "source_pose": pose.to_dict_deg()}
        if xray:
            sim = intensity_from_line_integral(img, i0=i0, noise=noise, scatter_fraction=scatter_fraction,
                                               scatter_sigma_mm=scatter_sigma_mm,
                                               pixel_spacing_mm=projector.pixel_spacing_mm, rng=seed)
            img, values = sim.intensity, "intensity"
            extra.update(i0=i0, i_flat=sim.i_flat, noise=noise, scatter_fraction=scatter_fraction)
        image_path, side = write_rendered(out, img, projector, values, **extra)
        typer.echo(f"{image_path} ({img.shape[0]}x{img.shape[1]}, {values}, max {float(img.max()):.4g})")
        typer.echo(str(side))
