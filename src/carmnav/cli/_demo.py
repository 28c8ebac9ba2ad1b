"""``carmnav demo``: the whole pipeline that exists, on the built-in phantom or on a user's CT (``--ct``)."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.errors import InputError


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        out: Path = typer.Option(Path("demo-out"), "--out", help="Output folder (report.html, results.json)."),
        seed: int = typer.Option(0, help="Phantom seed (a non-negative integer); with --ct the markers' layout."),
        quick: bool = typer.Option(False, help="Smaller volumes and images (seconds instead of a minute)."),
        ct: Path = typer.Option(None, "--ct", help="Run on this CT (NIfTI, NRRD, MHA, DICOM folder) instead of "
                                "the phantom."),
        roi: str = typer.Option(None, "--roi", help="The vertebra to plan for, e.g. vertebrae_L1 (default "
                                "vertebrae_L3)."),
        labels: Path = typer.Option(None, "--labels", help="The CT's label map (default: labels.nii.gz beside the "
                                    "CT, names from labels.csv beside it)."),
    ) -> None:
        """Run every pipeline stage on the synthetic phantom (or on --ct); write DIR/report.html and
        DIR/results.json."""
        from carmnav.demo import run_demo

        if seed < 0:
            raise InputError(f"--seed must be a non-negative integer, got {seed}")
        # run_demo checks the CT, labels and ROI (one line, exit 2) before any stage runs or any file is written
        run_demo(out, seed=seed, quick=quick, ct=ct, roi=roi, labels=labels)
        typer.echo(f"report: {out / 'report.html'}")
        typer.echo(f"results: {out / 'results.json'}")
