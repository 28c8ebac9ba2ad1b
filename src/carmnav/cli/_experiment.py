"""``carmnav experiment``: the paper's positioning experiment (section 5.3) on the built-in phantom."""

from __future__ import annotations

from pathlib import Path

import typer

from carmnav.errors import InputError


def register(app: typer.Typer) -> None:
    @app.command()
    def experiment(
        out: Path = typer.Option(Path("experiment-out"), "--out", help="Output folder (experiment.json, cases)."),
        n: int = typer.Option(5, "--n", help="Repetitions of each of the three settings."),
        workers: int = typer.Option(1, help="Worker processes (or threads with --threads) of the local cluster."),
        threads: bool = typer.Option(False, "--threads/--processes",
                                     help="Run the cases in threads of this process (no per-worker room build)."),
        scheduler: str = typer.Option("local", help="'local' or a running dask scheduler, tcp://host:8786."),
        seed: int = typer.Option(0, help="Phantom seed and the first run seed (a non-negative integer)."),
        quick: bool = typer.Option(False, help="Coarser phantom and a 64-pixel detector (for a quick look)."),
        registration: bool = typer.Option(True, "--registration/--no-registration",
                                          help="Register the CT first (else the floating image uses the truth)."),
        fine: bool = typer.Option(True, "--fine-alignment/--no-fine-alignment",
                                  help="Guidance ends with the fine-alignment phase (tolerances from the CC "
                                  "sensitivity, an averaged still reading); --no-fine-alignment: done after the "
                                  "coarse per-joint tolerances."),
    ) -> None:
        """Phantom, registration and plan as in the demo, then manual, fixed-base and 8-DoF guided positioning
        N times each on the batch harness; writes DIR/experiment.json and prints the per-setting table."""
        from carmnav.demo import _stage_experiment, _stage_phantom, _stage_planning, _stage_registration
        from carmnav.demo._context import DemoContext
        from carmnav.io import ensure_folder, write_json

        if seed < 0:
            raise InputError(f"--seed must be a non-negative integer, got {seed}")
        if n < 1:
            raise InputError(f"--n must be at least 1, got {n}")
        if workers < 1:
            raise InputError(f"--workers must be at least 1, got {workers}")
        ensure_folder(out, "experiment output folder")
        ctx = DemoContext(out, seed=seed, quick=quick)
        stages = [_stage_phantom] + ([_stage_registration] if registration else []) + [_stage_planning]
        for st in stages:
            typer.echo(f"section: {st.NAME}", err=True)
            st.run(ctx)
        typer.echo("section: positioning (5.3)", err=True)
        res = _stage_experiment.run(ctx, n=n, workers=workers, processes=not threads, scheduler=scheduler,
                                    progress=True, fine=fine)
        write_json(out / "experiment.json", res.results)
        for name, table in res.section.tables:
            typer.echo(f"{name}:")
            for k, v in table.items():
                typer.echo(f"  {k}: {v}")
        typer.echo(f"results: {out / 'experiment.json'}")
