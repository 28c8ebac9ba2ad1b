"""``carmnav phantom OUT_DIR``: write the synthetic spine phantom."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def phantom(
        out_dir: Path = typer.Argument(..., help="Folder to write ct.nii.gz, labels.nii.gz, labels.csv, "
                                       "markers.json and skin.ply into."),
        seed: int = typer.Option(0, help="Random seed, a non-negative integer (vertebra sizes, lordosis, "
                                 "texture, marker layout)."),
        spacing_mm: float = typer.Option(1.0, "--spacing-mm", help="Isotropic voxel spacing, mm."),
        n_markers: int = typer.Option(11, help="Number of skin fiducials."),
    ) -> None:
        """Write the synthetic lumbar spine phantom (L1-L5, discs, skin fiducials)."""
        from carmnav.phantom import PhantomConfig, make_phantom

        ph = make_phantom(seed, PhantomConfig(spacing_mm=spacing_mm, n_markers=n_markers))
        paths = ph.save(out_dir)
        for p in paths.values():
            typer.echo(str(p))
