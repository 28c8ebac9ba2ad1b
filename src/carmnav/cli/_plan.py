"""``carmnav plan``: the reference source pose for an ROI, with joint targets, a figure and a DRR preview."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from carmnav.cli._parse import size_px
from carmnav.errors import InputError


def _parse_xyz(text: str, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not np.all(np.isfinite(vals)):
        raise InputError(f"{what} must be x,y,z in mm (tracker frame), got {text!r}")
    return vals


def _check_choice(value: str, choices, option: str) -> str:
    if value not in choices:
        raise InputError(f"{option} must be one of {', '.join(choices)}, got {value!r}")
    return value


def _figure_format(path: Path) -> str:
    """The format ``--figure`` writes, from its suffix; an unknown suffix is refused before planning."""
    from carmnav.planning import FIGURE_FORMATS

    fmt = FIGURE_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(f"{path}: --figure must end in one of {', '.join(FIGURE_FORMATS)}, got "
                         f"{path.suffix or 'no suffix'!r}")
    return fmt


def _parse_hand(text: str, i: int):
    """``x,y,z`` (a point), ``x,y,z,r`` (a sphere) or ``x0,y0,z0,x1,y1,z1,r`` (a forearm capsule), mm."""
    from carmnav.planning import Hand

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) == 3:
        return Hand(v, name=f"hand {i}")
    if len(v) == 4:
        return Hand(v[:3], radius_mm=v[3], name=f"hand {i}")
    if len(v) == 7:
        return Hand(v[:3], v[3:6], radius_mm=v[6], name=f"hand {i}")
    raise InputError(f"--hand must be x,y,z or x,y,z,radius or x0,y0,z0,x1,y1,z1,radius (mm), got {text!r}")


def register(app: typer.Typer) -> None:
    @app.command()
    def plan(
        ct: Path = typer.Argument(..., help="CT volume (its labels.nii.gz beside it, or --labels)."),
        roi: str = typer.Option(..., help="ROI label name, e.g. vertebrae_L3."),
        tracker_from_ct: Path = typer.Option(None, "--tracker-from-ct", help="Transform file ct -> tracker "
                                             "(default: identity, plan in the CT frame)."),
        hand: list[str] = typer.Option([], help="Hand: x,y,z[,radius] or x0,y0,z0,x1,y1,z1,radius (mm, "
                                       "tracker frame); repeat for several."),
        labels: Path = typer.Option(None, help="Label map (default: labels.nii.gz beside the CT)."),
        view: str = typer.Option("ap", help="normal, ap, lateral, oblique, bullseye, needle_progression."),
        angle_deg: float = typer.Option(0.0, help="Oblique angle about the ROI's superior axis."),
        axis: str = typer.Option(None, help="x,y,z axis in the CT frame for bullseye / needle_progression."),
        near_mm: float = typer.Option(300.0, help="Nearest allowed source-to-ROI distance."),
        far_mm: float = typer.Option(450.0, help="Farthest allowed source-to-ROI distance."),
        margin_mm: float = typer.Option(20.0, help="Hands must stay this far outside the X-ray cone."),
        max_shift_deg: float = typer.Option(10.0, help="Largest tilt of the beam off the wanted direction."),
        method: str = typer.Option("optimal", help="optimal (default) or paper (Algorithm 1)."),
        cone: str = typer.Option("rectangular", help="X-ray cone: rectangular (flat panel) or circular "
                                 "(image intensifier)."),
        image_up: str = typer.Option("superior", help="Anatomical direction at the top of the image."),
        device: str = typer.Option(None, help="Device profile name or TOML path, e.g. arcadis-varic."),
        tracker_from_base: Path = typer.Option(None, "--tracker-from-base", help="Transform file base -> "
                                               "tracker: where the C-arm's base frame 0 stands (with --device)."),
        current: str = typer.Option(None, help="The C-arm's joints now: a joint configuration file or 8 numbers "
                                    "(mm, deg), as ik --current; default home."),
        reach: str = typer.Option("mobile", help="mobile, fixed or none: which kinematics must reach the pose."),
        surface: Path = typer.Option(None, help="Patient surface mesh (PLY), e.g. the appearance model's mesh.ply."),
        surface_frame: str = typer.Option("tracker", help="Frame of --surface: tracker or ct."),
        table: str = typer.Option(None, help="Table box xmin,ymin,zmin,xmax,ymax,zmax (mm, tracker frame)."),
        sdd_mm: float = typer.Option(1000.0, "--sdd-mm", help="Source-to-detector distance, mm, without --device."),
        size: str = typer.Option("256", "--size", help="Detector size in pixels without --device: N or ROWSxCOLS."),
        spacing_mm: float = typer.Option(1.0, "--spacing-mm", help="Detector pixel spacing, mm, without --device."),
        out: Path = typer.Option(..., help="Plan file to write (JSON)."),
        figure: Path = typer.Option(None, help="Figure of the planning plane (cone, hands, candidates): .png, "
                                    ".jpg, .pdf or .svg (the suffix names the format)."),
        preview: Path = typer.Option(None, help="DRR at the planned pose (.png or .npy)."),
    ) -> None:
        """Plan the X-ray source pose for an ROI: beam through its centre, ALARA, hands out of the cone."""
        from carmnav.ct import load_labels, load_volume
        from carmnav.geometry import Projector
        from carmnav.io import read_transform
        from carmnav.planning import CONE_SHAPES, METHODS, request_for_roi, write_plan
        from carmnav.planning import plan_view as run_plan

        # every choice is checked before the CT is read, whether or not it would be used
        _check_choice(method, METHODS, "--method")
        _check_choice(cone, CONE_SHAPES, "--cone")
        _check_choice(reach, ("mobile", "fixed", "none"), "--reach")
        _check_choice(surface_frame, ("tracker", "ct"), "--surface-frame")
        fig_format = _figure_format(figure) if figure else None
        rows_cols = size_px(size)
        ct_path = Path(ct)
        lab_path = labels or ct_path.parent / "labels.nii.gz"
        if not lab_path.exists():
            raise InputError(f"{lab_path}: label map not found; give --labels")
        lm = load_labels(lab_path)
        t_ct = read_transform(tracker_from_ct, "ct", "tracker") if tracker_from_ct else np.eye(4)
        dev = q_now = t_base = None
        if device:
            from carmnav.kinematics import load_device, parse_joints

            dev = load_device(device)
            projector = dev.projector(np.eye(4))
            if tracker_from_base is None:
                raise InputError("--device needs --tracker-from-base (where the C-arm base stands, base -> tracker)")
            t_base = read_transform(tracker_from_base, "base", "tracker")
            q_now = parse_joints(current, dev, "--current") if current else dev.home
        else:
            projector = Projector(sdd_mm, rows_cols, (spacing_mm, spacing_mm))
        view_kw = {"angle_deg": angle_deg}
        if axis:
            view_kw["axis_ct"] = _parse_xyz(axis, "--axis")
        extra = {}
        if surface:
            from carmnav.ct import read_ply
            from carmnav.planning import surface_from_mesh

            pts, nrm = surface_from_mesh(read_ply(surface), t_ct if surface_frame == "ct" else None)
            extra.update(surface_points_mm=pts, surface_normals=nrm)
        if table:
            from carmnav.planning import Table

            try:
                tb = [float(x) for x in table.split(",")]
            except ValueError:
                tb = []
            if len(tb) != 6:
                raise InputError(f"--table must be xmin,ymin,zmin,xmax,ymax,zmax in mm, got {table!r}")
            extra["table"] = Table(tb[:3], tb[3:])
        req = request_for_roi(
            lm, roi, t_ct, projector, view=view, image_up=image_up,
            hands=[_parse_hand(h, i) for i, h in enumerate(hand)],
            near_mm=near_mm, far_mm=far_mm, margin_mm=margin_mm, max_shift_rad=np.deg2rad(max_shift_deg),
            device=dev, current_q=q_now, tracker_from_base=t_base, reach=reach if dev else "none", **view_kw, **extra,
        )
        result = run_plan(req, method=method, cone=cone)
        inputs = {"ct": str(ct_path), "labels": str(lab_path), "roi": roi, "view": view, "image_up": image_up,
                  "angle_deg": angle_deg, "axis_ct": view_kw.get("axis_ct"),
                  "tracker_from_ct": None if tracker_from_ct is None else str(tracker_from_ct),
                  "tracker_from_base": None if tracker_from_base is None else str(tracker_from_base),
                  "surface": None if surface is None else str(surface),
                  "surface_frame": surface_frame if surface else None}
        write_plan(out, result, inputs=inputs)
        typer.echo(f"{result.method} plan ({result.mode}): source at distance {result.distance_mm:.1f} mm, tilt "
                   f"{np.degrees(result.tilt_rad):.2f} deg, cost {result.cost['total']:.4f} -> {out}")
        if figure:
            from carmnav.io import atomic_write
            from carmnav.planning import plan_figure

            data = plan_figure(result, req, cone=cone, format=fig_format)
            atomic_write(figure, lambda p: p.write_bytes(data), suffix=figure.suffix)
        if preview:
            from carmnav.drr import render
            from carmnav.io import write_image

            vol = load_volume(ct_path)
            proj = result.projector
            factor = max(1, int(np.ceil(max(proj.size_px) / 512)))
            from carmnav.planning._clearance import field_mask

            proj = proj.downsampled(factor) if factor > 1 else proj
            image = np.where(field_mask(proj, cone), render(vol, t_ct, proj), 0.0)
            if preview.suffix.lower() == ".png":
                from carmnav.io import png_window

                shown = 1 - np.exp(-image)
                write_image(preview, shown, window=png_window(shown, image > 0))  # windowed on the body
            else:
                write_image(preview, image)
