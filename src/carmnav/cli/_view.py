"""``carmnav view``: the virtual scene in the browser (viser on 127.0.0.1), or its picture (``--snapshot``)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from carmnav.errors import InputError

_SNAPSHOT_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf", ".jpg": "jpeg", ".jpeg": "jpeg"}
# (a picture's suffix is never that of a session input: --snapshot cannot overwrite one)


def register(app: typer.Typer) -> None:
    @app.command()
    def view(
        demo: bool = typer.Option(False, "--demo", help="The demo room: the phantom, the Arcadis Varic, a hand."),
        session: Path = typer.Option(None, "--session", help="A session folder (docs/scene.md lists its files)."),
        port: int = typer.Option(8080, help="Port on 127.0.0.1 (a port in use: the error names the next free one)."),
        plan: str = typer.Option(None, "--plan-view", help="Plan this view (ap, lateral, oblique, bullseye) at "
                                                           "start: the ghost C-arm."),
        bullseye_axis: str = typer.Option(None, "--bullseye-axis", help="The bull's-eye view's axis in the CT "
                                          "frame (RAS), 'x,y,z', e.g. a screw hole's direction (default: the ROI's "
                                          "own AP axis)."),
        snapshot: Path = typer.Option(None, help="Write a picture of the scene (.png, .svg, .pdf, .jpg) and exit; "
                                                 "no server."),
        serve_s: float = typer.Option(0.0, "--serve-s", help="Stop the server after this many seconds (0: run "
                                                             "until Ctrl-C)."),
        seed: int = typer.Option(0, help="Phantom seed of --demo."),
        tracker: str = typer.Option(None, help="'sim': a simulated tracker (carmnav.tracking) reads the C-arm, "
                                               "which follows the sliders; 'igtl://HOST:PORT': connect to an "
                                               "OpenIGTLink server (PLUS, Slicer) streaming the CartToTracker and "
                                               "HousingToTracker TRANSFORMs. Shown as the green tracked C-arm."),
    ) -> None:
        """Show the scene: the C-arm posed by its joints, the X-ray cone, the CT's skin and bone, the ROI, the
        hands, the table, the planned ghost; joint sliders, a DRR preview, ROI and view pickers, a Plan button."""
        from carmnav.scene import SCENE_VIEWS

        if demo == (session is not None):
            raise InputError("give exactly one of --demo or --session DIR")
        if plan is not None and plan not in SCENE_VIEWS:
            raise InputError(f"--plan-view must be one of {', '.join(SCENE_VIEWS)}, got {plan!r}")
        axis = None if bullseye_axis is None else _axis(bullseye_axis)
        live = None
        if tracker is not None and tracker != "sim":
            if not tracker.startswith("igtl://"):
                raise InputError(f"--tracker must be sim or igtl://HOST:PORT (an OpenIGTLink server), got {tracker!r}")
            if snapshot is not None:
                raise InputError("--tracker igtl://... needs the server; it cannot be used with --snapshot")
            from carmnav.tracking.igtl_source import parse_url

            live = parse_url(tracker)  # checked now; connected once the scene is served
        if serve_s < 0:
            raise InputError(f"--serve-s must be >= 0 seconds, got {serve_s}")
        fmt = None
        if snapshot is not None:
            fmt = _SNAPSHOT_FORMATS.get(snapshot.suffix.lower())
            if fmt is None:
                raise InputError(f"{snapshot}: --snapshot must end in one of {', '.join(_SNAPSHOT_FORMATS)}")
            from carmnav.io import ensure_folder

            ensure_folder(snapshot.parent, "snapshot folder", create=False)
        else:
            from carmnav.scene._viser import next_free_port, port_is_free

            if not 0 < port < 65536:
                raise InputError(f"--port must be in 1..65535, got {port}")
            if not port_is_free("127.0.0.1", port):  # before the slow part
                nxt = next_free_port("127.0.0.1", port)
                raise InputError(f"port {port} on 127.0.0.1 is in use" + (f"; try --port {nxt}" if nxt else ""))
        if demo:
            from carmnav.demo._stage_scene import demo_scene

            if seed < 0:
                raise InputError(f"--seed must be a non-negative integer, got {seed}")
            model = demo_scene(seed=seed)
        else:
            from carmnav.scene import load_session

            model = load_session(session)
            for m in model.missing:
                typer.echo(f"missing: {m}")
        model.bullseye_axis_ct = axis
        if plan is not None:
            model.run_plan(plan)
        if snapshot is not None:
            from carmnav.io import atomic_write
            from carmnav.scene import snapshot_figure

            data = snapshot_figure(model, format=fmt)
            atomic_write(snapshot, lambda p: p.write_bytes(data), suffix=snapshot.suffix)
            typer.echo(f"snapshot: {snapshot}")
            return
        from carmnav.scene import serve

        t0 = time.perf_counter()
        server = serve(model, port=port)
        if tracker == "sim":
            from carmnav.tracking import SimulatedTracker

            server.follow(SimulatedTracker(model.device, model.tracker_from_base, model.q, seed=seed), drive=True)
        elif live is not None:
            from carmnav.tracking.igtl_source import IGTLClientTracker

            live = IGTLClientTracker(*live)
            server.follow(live)
            typer.echo(f"following the C-arm from the OpenIGTLink server {tracker} (reconnecting when lost)")
        typer.echo(f"serving the scene at {server.url} (ready in {time.perf_counter() - t0:.1f} s; "
                   + ("Ctrl-C to stop)" if serve_s == 0 else f"for {serve_s:g} s)"))
        try:
            deadline = time.monotonic() + serve_s if serve_s > 0 else None
            while deadline is None or time.monotonic() < deadline:
                time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
            if live is not None:
                live.close()


def _axis(text: str):
    """'x,y,z' as a unit 3-vector (InputError for anything else)."""
    import numpy as np

    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        v = np.array([])
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise InputError(f"--bullseye-axis must be a non-zero direction 'x,y,z' (CT frame), got {text!r}")
    return v / np.linalg.norm(v)
