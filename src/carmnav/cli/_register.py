"""``carmnav register CT XRAY.json [XRAY2.json ...]``: the CT's pose in the tracker frame from X-rays.

With ``--cache DIR`` (:mod:`carmnav.registration._cache`) a hit reads neither the CT nor the label map: the
prepared CT, the ``--roi`` box and the renderer's layouts come from DIR, and the layouts a run built are added to
the entry afterwards. The overlays are drawn from the volume level of the registration's finest stage.

Exit codes: 0 converged; 1 the registration ran but did not converge, or (one view) its depth along the beam is
unreliable (result.json is still written, with ``"converged"``, ``"depth_reliable"`` and the reason); 2 bad input
(also an ``--init`` file that is not ``from: ct, to: tracker``).
"""

from __future__ import annotations

from pathlib import Path

import typer


def _read_initial(path: Path):
    """The ``--init`` transform as tracker_from_ct: the file must say ``"from": "ct", "to": "tracker"``."""
    from carmnav.errors import FormatError
    from carmnav.io import read_json, read_transform

    data = read_json(path, "transform file")
    frm, to = data.get("from"), data.get("to")
    if (frm, to) == ("ct", "tracker"):
        return read_transform(path, expect_from="ct", expect_to="tracker")
    if (frm, to) == ("tracker", "ct"):
        raise FormatError(f"{path}: --init holds ct_from_tracker (from tracker to ct); registration needs "
                          "tracker_from_ct: invert the matrix and swap \"from\" and \"to\" (from ct to tracker)")
    raise FormatError(f"{path}: --init must be a transform from ct to tracker (tracker_from_ct), but the file says "
                      f"from {frm!r} to {to!r}; write \"from\": \"ct\", \"to\": \"tracker\" with the CT's pose "
                      "in the tracker frame")


def _cached_volumes(ct: Path, cache: Path, labels: Path | None, names):
    """(the unmasked prepared CT for the overlays, the one to register: masked with ``--only``, the cache's record
    for result.json) through the prepared-volume cache (carmnav.registration._cache); the CT is read at most once."""
    from carmnav.ct import load_volume
    from carmnav.registration._cache import cached_prepared_volume

    loaded = {}

    def load_once(path):
        if "v" not in loaded:
            loaded["v"] = load_volume(path)
        return loaded["v"]

    shown, info = cached_prepared_volume(ct, cache, load_volume=load_once)
    pairs = [(shown, info)]
    reg = shown
    if labels is not None:
        reg, info_m = cached_prepared_volume(ct, cache, load_volume=load_once, labels_path=labels, label_names=names)
        pairs.append((reg, info_m))
    infos = [i for _, i in pairs]
    status = "hit" if all(i.status == "hit" for i in infos) else \
        "rebuilt" if any(i.status == "rebuilt" for i in infos) else "miss"
    record = {"status": status, "entry": ", ".join(str(i.path) for i in infos),
              "reason": "; ".join(i.reason for i in infos if i.reason),
              "times_s": [i.times_s for i in infos], "layouts_in_entry": sum(i.layouts for i in infos)}
    if any(i.notes for i in infos):
        record["layout_notes"] = "; ".join(i.notes for i in infos if i.notes)
    return shown, reg, record, pairs


def _store_layouts(pairs, record) -> None:
    """Keep the layouts the run built in the cache entries (the next hit adopts them); a failure to store them
    (a full disk) is noted in the record, not an error: the result stands."""
    from carmnav.errors import InputError
    from carmnav.registration._cache import store_layouts

    done = []
    for dv, info in pairs:
        try:
            done.append(store_layouts(dv, info))
        except InputError as e:  # e.g. the entry removed meanwhile by another process rebuilding it
            done.append({"stored": [], "bytes": 0, "adopted": 0, "dropped": [], "time_s": 0.0, "error": str(e)})
    record["layouts_used"] = sum(d["adopted"] for d in done)  # stored layouts this run rendered through
    record["layouts_stored"] = sum(len(d["stored"]) for d in done)  # layouts it built, now in the entry
    record["layouts_stored_bytes"] = sum(d["bytes"] for d in done)
    record["layouts_store_s"] = sum(d["time_s"] for d in done)
    dropped = [n for d in done for n in d["dropped"]] + ([record.pop("layout_notes")] if "layout_notes" in record
                                                         else [])
    if dropped:
        record["layouts_dropped"] = "; ".join(dropped)
    if any(d["error"] for d in done):
        record["layouts_error"] = "; ".join(d["error"] for d in done if d["error"])


def register(app: typer.Typer) -> None:
    @app.command("register")
    def register_cmd(
        ct: Path = typer.Argument(..., help="CT volume (NIfTI, NRRD/MHA or a DICOM folder)."),
        xrays: list[Path] = typer.Argument(..., help="X-ray JSON files (image + geometry, docs/conventions.md); "
                                           "two or more register jointly (biplane)."),
        init: Path = typer.Option(None, "--init", help="Initial tracker_from_ct transform file (default identity)."),
        out: Path = typer.Option(Path("registration.json"), "--out", help="Result file (a transform file with "
                                 "registration details); overlay PNGs are written beside it."),
        labels: Path = typer.Option(None, "--labels", help="Label map for --roi / --only (default: labels.nii.gz "
                                    "beside the CT)."),
        roi_name: str = typer.Option(None, "--roi", help="Target label (e.g. vertebrae_L1): rotation centre and "
                                     "detector crop. Needs the label map (--labels)."),
        only: bool = typer.Option(False, "--only", help="Render only the --roi structure (register one vertebra)."),
        metric: str = typer.Option("gc", help="Similarity: ncc, gc, patch_ncc, multiscale_ncc or mi."),
        fine_px: int = typer.Option(128, "--fine-px", help="Long side of the finest pyramid image, pixels."),
        ncc_threshold: float = typer.Option(None, "--ncc-threshold", help="Final NCC each view must reach "
                                            "(default 0.9; 0.7 with --only)."),
        no_global: bool = typer.Option(False, "--no-global", help="Skip the CMA-ES global stage."),
        cache: Path = typer.Option(None, "--cache", help="Cache folder for the prepared CT (e.g. "
                                   "~/.cache/carmnav/prepared): the first run stores it (with the --roi's box and the "
                                   "renderer's layouts the run used), later runs on the same CT and options load it "
                                   "memory-mapped instead of reading and preparing the CT (and the label map). "
                                   "Never the CT's own folder."),
    ) -> None:
        """Register a CT to X-rays (intensity-based 2D/3D); write tracker_from_ct and overlay PNGs."""
        from carmnav.ct import load_labels, load_volume, roi
        from carmnav.errors import InputError
        from carmnav.io import ensure_folder, read_xray, write_transform
        from carmnav.registration import prepared_volume, write_overlay
        from carmnav.registration import register as run_registration

        if roi_name is not None and labels is None:
            labels = ct.parent / "labels.nii.gz"  # as plan, drr and info do
            if not labels.exists():
                raise InputError(f"{labels}: label map not found for --roi; give --labels (the label map the name "
                                 "refers to)")
        if only and roi_name is None:
            raise InputError("--only needs --roi (which structure to keep)")
        ensure_folder(out.parent, "output folder", create=False)  # before the slow part, not after it
        if cache is not None:  # before anything is stored in it
            from carmnav.registration._cache import check_cache_folder

            check_cache_folder(cache, [ct] + ([labels] if labels is not None else []))
        initial = _read_initial(init) if init is not None else None
        xr = [read_xray(p) for p in xrays]
        target = None
        mask = lab_names = None
        roi_status = None
        if roi_name is not None:
            if cache is not None and not only:  # a hit reads neither the label map nor its voxels
                from carmnav.registration._cache import cached_roi

                target, roi_status = cached_roi(labels, roi_name, cache)
            else:
                lab = load_labels(labels)
                target = roi(lab, roi_name)
                if only:
                    mask, lab_names = lab, [roi_name]
        cache_info = None
        if cache is None:
            reg_volume = load_volume(ct)  # prepared inside register() (masked with --only), cached on the Volume
            shown = prepared_volume(reg_volume)
        else:
            shown, reg_volume, cache_info, cache_pairs = _cached_volumes(ct, cache, labels if only else None,
                                                                         lab_names)
            if roi_status is not None:
                cache_info["roi"] = roi_status  # the --roi's box: "hit" or "miss" (computed and stored)
        res = run_registration(reg_volume, xr, initial, metric=metric, roi=target, mask=mask, labels=lab_names,
                               fine_px=fine_px, ncc_threshold=ncc_threshold, global_search=not no_global)
        # The overlays are cast through the volume level the finest stage compared with the X-rays (the model the
        # verdict was judged on; without --only its layouts exist already), not the full-resolution volume.
        overlay_level = min((int(lv["volume_level"]) for lv in res.levels), default=0)
        overlays = []
        for k, x in enumerate(xr):
            png = out.with_name(f"{out.stem}_overlay_{k}.png")
            write_overlay(png, shown, res.tracker_from_ct, x.line_integral(), x.projector, level=overlay_level)
            overlays.append(png.name)
        if cache_info is not None:
            _store_layouts(cache_pairs, cache_info)
        details = res.to_json()
        details.pop("tracker_from_ct")
        extra = {} if cache_info is None else {"cache": cache_info}
        write_transform(out, res.tracker_from_ct, "ct", "tracker", **details, overlays=overlays,
                        ct=str(ct), xrays=[str(p) for p in xrays], **extra)
        if cache_info is not None:
            typer.echo(f"prepared CT: cache {cache_info['status']} ({cache_info['entry']})"
                       + (f"; the old entry was {cache_info['reason']}" if cache_info["reason"] else "")
                       + (f"; ROI: cache {cache_info['roi']}" if "roi" in cache_info else ""))
        typer.echo(f"{res.message}; {res.iterations} iterations, {res.time_s:.2f} s")
        typer.echo("covariance: uncalibrated (a noise-model estimate, not a validated confidence region; "
                   "covariance_calibrated false in the result)" if not res.covariance_calibrated else
                   "covariance: calibrated")
        typer.echo(f"result: {out}")
        if not res.converged:
            typer.echo(f"carmnav: error: registration {res.message}; the result in {out} is not reliable "
                       "(try a closer --init, another --metric, or check the X-ray geometry)", err=True)
            raise typer.Exit(1)
        if not res.depth_reliable:
            typer.echo(f"carmnav: error: registration converged in the image but {res.message}; the result in {out} "
                       "is not reliable along the beam (add a second X-ray from another angle)", err=True)
            raise typer.Exit(1)
