"""``carmnav demo``: the whole pipeline that exists, on the built-in phantom."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.errors import InputError


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        out: Path = typer.Option(Path("demo-out"), "--out", help="Output folder (report.html, results.json)."),
        seed: int = typer.Option(0, help="Phantom seed (a non-negative integer)."),
        quick: bool = typer.Option(False, help="Smaller volumes and images (seconds instead of a minute)."),
    ) -> None:
        """Run every pipeline stage on the synthetic phantom; write DIR/report.html and DIR/results.json."""
        from carmnav.demo import run_demo
        from carmnav.io import ensure_folder

        if seed < 0:
            raise InputError(f"--seed must be a non-negative integer, got {seed}")
        ensure_folder(out, "demo output folder")
        run_demo(out, seed=seed, quick=quick)
        typer.echo(f"report: {out / 'report.html'}")
        typer.echo(f"results: {out / 'results.json'}")
