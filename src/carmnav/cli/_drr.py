"""``carmnav drr CT``: render a DRR (or a simulated X-ray) of a CT from a source pose."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.cli._parse import floats, size_px
from carmnav.errors import InputError

#: The anatomical directions of ``--image-up``, as unit vectors of the CT frame (RAS+).
CT_DIRECTIONS = {"right": (1.0, 0.0, 0.0), "left": (-1.0, 0.0, 0.0), "anterior": (0.0, 1.0, 0.0),
                 "posterior": (0.0, -1.0, 0.0), "superior": (0.0, 0.0, 1.0), "inferior": (0.0, 0.0, -1.0)}


def _roll_for_image_up(image_up: str, beam_tracker, tracker_from_ct) -> tuple[float, str]:
    """(roll in rad, the direction used): ``image_up`` (a CT-frame anatomical direction) at the top of the image,
    as ``carmnav plan --image-up``; a direction along the beam falls back to anterior, then right (as plan)."""
    import numpy as np

    from carmnav.geometry import apply_direction
    from carmnav.planning import roll_for_image_up

    if image_up not in CT_DIRECTIONS:
        raise InputError(f"--image-up must be one of {', '.join(CT_DIRECTIONS)}, got {image_up!r}")
    b = np.asarray(beam_tracker, dtype=float)
    for name in (image_up, "anterior", "right"):
        up = apply_direction(tracker_from_ct, np.array(CT_DIRECTIONS[name]))
        if abs(up @ b) < 0.99:
            return roll_for_image_up(b, up), name
    raise InputError("no anatomical direction is across the beam")  # pragma: no cover - the axes are orthogonal


def source_depth_in_volume_mm(volume, p_ct) -> float | None:
    """How far (mm) the point ``p_ct`` (3,) (CT frame) lies inside the volume's box (voxel edges), measured to the
    nearest face; None when it is outside."""
    import numpy as np

    from carmnav.geometry import apply

    voxel_from_ct = np.linalg.inv(volume.ct_from_voxel)  # an affine with anisotropic spacing: a general inverse
    ijk = apply(voxel_from_ct, p_ct)
    n = np.array(volume.shape, dtype=float)
    to_face = np.minimum(ijk + 0.5, n - 0.5 - ijk)  # voxels to the nearer face of each axis
    if np.any(to_face < 0):
        return None
    # index a changes by |row a of voxel_from_ct| per mm across its faces
    per_mm = np.linalg.norm(voxel_from_ct[:3, :3], axis=1)
    return float(np.min(to_face / per_mm))


def register(app: typer.Typer) -> None:
    @app.command()
    def drr(
        ct: Path = typer.Argument(..., help="CT volume: .nii/.nii.gz, .nrrd, .mha or a DICOM series folder."),
        source_pose: str = typer.Option(..., "--source-pose", help="x,y,z,alpha_deg,beta_deg,gamma_deg: the "
                                        "focal spot (mm) and the beam's direction angles with the x, y, z axes "
                                        "(degrees), in the CT frame (RAS) unless --tracker-from-ct is given."),
        roll_deg: float = typer.Option(None, "--roll-deg", help="Image roll about the beam, degrees (default 0: "
                                       "see docs/drr.md; for a vertical beam going up, columns run along +x)."),
        image_up: str = typer.Option(None, "--image-up", help="Anatomical direction at the top of the image "
                                     "(superior, inferior, anterior, posterior, right, left; CT frame), as in "
                                     "carmnav plan; sets the roll (instead of --roll-deg)."),
        sdd_mm: float = typer.Option(1000.0, "--sdd-mm", help="Source-to-detector distance, mm."),
        sdd_alias: float = typer.Option(None, "--sdd", hidden=True, help="Old spelling of --sdd-mm."),
        size: str = typer.Option("512", "--size", help="Detector size in pixels: N or ROWSxCOLS."),
        spacing_mm: float = typer.Option(0.5, "--spacing-mm", help="Detector pixel spacing, mm."),
        spacing_alias: float = typer.Option(None, "--spacing", hidden=True, help="Old spelling of --spacing-mm."),
        out: Path = typer.Option(Path("drr.png"), "--out", help="Image file: .png (8-bit, windowed on the body), "
                                 ".npy, .tif (float32) or .dcm; the geometry goes to a JSON sidecar beside it "
                                 "(drr.json)."),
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
        seed: int = typer.Option(0, help="Noise seed (--xray, --physics)."),
        physics: bool = typer.Option(False, "--physics", help="Write a physical X-ray (carmnav.xray: materials, "
                                     "spectrum, scatter, detector): the intensity at --out and -log(I / I_flat) "
                                     "beside it as <stem>_log<suffix>; see docs/xray.md."),
        kvp: float = typer.Option(80.0, "--kvp", help="Tube voltage, kV (--physics; 20-300)."),
        filter_mm_al: float = typer.Option(3.0, "--filter-mm-al", help="Total aluminium filtration, mm (--physics)."),
        filter_mm_cu: float = typer.Option(0.0, "--filter-mm-cu", help="Copper filtration, mm (--physics)."),
        anode_angle_deg: float = typer.Option(12.0, "--anode-angle-deg", help="Anode angle, degrees (--physics)."),
        mas: float = typer.Option(1.0, "--mas", help="Tube current-time product, mAs (--physics)."),
        detector: str = typer.Option("csi", "--detector", help="csi (flat panel) or ii (image intensifier) "
                                     "(--physics)."),
        scatter: bool = typer.Option(True, "--scatter/--no-scatter", help="Convolution scatter model (--physics)."),
        grid: bool = typer.Option(True, "--grid/--no-grid", help="Anti-scatter grid (--physics)."),
        heel: bool = typer.Option(False, "--heel/--no-heel", help="Heel effect along the image columns "
                                  "(--physics)."),
        transition_hu: float = typer.Option(0.0, "--transition-hu", help="Soft material transition width, HU "
                                            "(--physics; 0: DeepDRR's hard thresholds)."),
        label_material: list[str] = typer.Option(None, "--label-material", help="LABEL=MATERIAL (repeatable; "
                                                 "--physics): a labelled structure made of a material, e.g. "
                                                 "vertebrae_L3=titanium."),
    ) -> None:
        """Render a DRR (line integrals of attenuation) or a simulated X-ray of CT from a source pose."""
        import numpy as np

        from carmnav.ct import load_labels, load_volume
        from carmnav.drr import intensity_from_line_integral, render
        from carmnav.drr._output import IMAGE_SUFFIXES, sidecar_path, write_rendered
        from carmnav.geometry import Projector, SourcePose, apply, invert, transform_from_source_pose
        from carmnav.io import ensure_folder, read_transform

        sdd_mm = _alias(sdd_mm, 1000.0, sdd_alias, "--sdd-mm", "--sdd")
        spacing_mm = _alias(spacing_mm, 0.5, spacing_alias, "--spacing-mm", "--spacing")
        if out.suffix.lower() not in IMAGE_SUFFIXES:
            raise InputError(f"--out {out}: unknown image format {out.suffix!r}; use {', '.join(IMAGE_SUFFIXES)}")
        if sidecar_path(out).resolve() == ct.resolve():
            raise InputError(f"--out {out}: its sidecar would overwrite the input {ct}")
        ensure_folder(out.parent, "folder of --out", create=False)  # before rendering, not after
        if physics:
            from carmnav.xray._output import log_path, parse_label_materials, physics_model

            if xray or label or level:
                raise InputError("--physics makes its own X-ray: leave out --xray, --label and --level "
                                 "(use --label-material for a labelled material)")
            if sidecar_path(log_path(out)).resolve() == ct.resolve():
                raise InputError(f"--out {out}: the log image's sidecar would overwrite the input {ct}")
            phys_materials = parse_label_materials(label_material)
            phys_model = physics_model(kvp=kvp, filter_mm_al=filter_mm_al, filter_mm_cu=filter_mm_cu,
                                       anode_angle_deg=anode_angle_deg, mas=mas, detector=detector, scatter=scatter,
                                       grid=grid, heel=heel, noise=noise)
        if image_up is not None and roll_deg is not None:
            raise InputError("give --image-up or --roll-deg, not both (both set the image roll)")
        x, y, z, a, b, g = floats(source_pose, 6, "--source-pose")
        t_ct = np.eye(4) if tracker_from_ct is None else read_transform(tracker_from_ct, "ct", "tracker")
        roll = float(np.radians(roll_deg or 0.0))
        if image_up is not None:
            beam = transform_from_source_pose(SourcePose(x, y, z, *np.radians([a, b, g])))[:3, 2]  # checks the pose
            roll, used = _roll_for_image_up(image_up, beam, t_ct)
            if used != image_up:
                typer.echo(f"carmnav: warning: --image-up {image_up} is along the beam; {used} is at the top of "
                           "the image instead", err=True)
        pose = SourcePose(x, y, z, *np.radians([a, b, g]), roll=roll)
        rows, cols = size_px(size)
        projector = Projector(sdd_mm, (rows, cols), (spacing_mm, spacing_mm),
                              tracker_from_source=transform_from_source_pose(pose))
        vol = load_volume(ct)
        depth = source_depth_in_volume_mm(vol, apply(invert(t_ct), pose.position))
        if depth is not None:
            typer.echo(f"carmnav: warning: the X-ray source is inside the CT volume, {depth:.1f} mm from its nearest "
                       "face; the CT behind the source is not imaged (move the source outside the volume)", err=True)
        if physics:
            from carmnav.xray._output import write_physics_xray

            lab = None
            if phys_materials:
                lab = load_labels(labels if labels is not None else ct.parent / "labels.nii.gz")
            extra = {"tracker_from_ct": t_ct, "method": method, "source_pose": pose.to_dict_deg()}
            if image_up is not None:
                extra["image_up"] = used
            _, written = write_physics_xray(out, vol, t_ct, projector, phys_model, labels=lab,
                                            label_materials=phys_materials, transition_hu=transition_hu,
                                            seed=seed, **extra)
            for image_path, side in written:
                typer.echo(f"{image_path} ({rows}x{cols}, physics)")
                typer.echo(str(side))
            return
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
        body = img > 0  # rays that cross attenuating matter: the PNG window comes from these
        values = "line_integral"
        extra = {"tracker_from_ct": t_ct, "method": method, "source_pose": pose.to_dict_deg()}
        if image_up is not None:
            extra["image_up"] = used
        if xray:
            sim = intensity_from_line_integral(img, i0=i0, noise=noise, scatter_fraction=scatter_fraction,
                                               scatter_sigma_mm=scatter_sigma_mm,
                                               pixel_spacing_mm=projector.pixel_spacing_mm, rng=seed)
            img, values = sim.intensity, "intensity"
            extra.update(i0=i0, i_flat=sim.i_flat, noise=noise, scatter_fraction=scatter_fraction)
        image_path, side = write_rendered(out, img, projector, values, body=body if body.any() else None, **extra)
        typer.echo(f"{image_path} ({img.shape[0]}x{img.shape[1]}, {values}, max {float(img.max()):.4g})")
        typer.echo(str(side))


def _alias(value: float, default: float, alias: float | None, name: str, old: str) -> float:
    """The value of an option that has a hidden old spelling: ``old`` if given (and ``name`` left alone)."""
    if alias is None:
        return value
    if value != default:
        raise InputError(f"give {name} only ({old} is its old spelling)")
    return alias
