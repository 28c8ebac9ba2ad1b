"""``carmnav info CT``: size, spacing, orientation, HU range and labels of a volume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from carmnav.ct import load_labels, load_volume


def register(app: typer.Typer) -> None:
    @app.command()
    def info(
        ct: Path = typer.Argument(..., help="CT volume: .nii/.nii.gz, .nrrd, .mha or a DICOM series folder."),
        labels: Path = typer.Option(None, help="Label map (default: labels.nii.gz beside the CT, if present)."),
    ) -> None:
        """Print a volume's size, spacing, orientation, HU range and labels."""
        from rich.console import Console
        from rich.table import Table

        vol = load_volume(ct)
        console = Console()
        t = Table(title=str(ct), show_header=False)
        t.add_row("size (voxels)", " x ".join(map(str, vol.shape)))
        t.add_row("spacing (mm)", " x ".join(f"{s:.4g}" for s in vol.spacing))
        t.add_row("orientation", vol.orientation_code())
        t.add_row("extent (mm)", " x ".join(f"{s:.1f}" for s in np.array(vol.shape) * vol.spacing))
        t.add_row("HU range", f"{vol.hu.min():.0f} .. {vol.hu.max():.0f}")
        t.add_row("centre (mm, ct)", ", ".join(f"{c:.1f}" for c in vol.centre_ct()))
        console.print(t)
        lab_path = labels if labels is not None else ct.parent / "labels.nii.gz"
        if lab_path.exists() and lab_path.resolve() != ct.resolve():
            lm = load_labels(lab_path)
            present = lm.present()
            lt = Table(title=f"labels ({len(present)} present)")
            lt.add_column("id")
            lt.add_column("name")
            lt.add_column("voxels")
            ids, counts = np.unique(lm.labels, return_counts=True)
            count = dict(zip(ids.tolist(), counts.tolist(), strict=True))
            for k, name in sorted(present.items()):
                lt.add_row(str(k), name, str(count[k]))
            console.print(lt)
            missing = getattr(lm, "missing_names_file", None)
            if missing is not None:
                console.print(f"no label names: the label names file {missing} is missing", soft_wrap=True)
