"""``carmnav guide``: guide the C-arm joint by joint (base first) to a plan, from a tracker (docs/guidance.md)."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import typer

from carmnav.errors import InputError


def _state_record(state) -> dict:
    from carmnav.kinematics import joints_to_dict

    return {
        "status": state.status, "message": state.message, "now_s": state.now_s, "timestamp_s": state.timestamp_s,
        "frame_index": state.frame_index, "joints": None if state.q is None else joints_to_dict(state.q),
        "next_move": None if state.next_move is None else {"joint": state.next_move.joint,
                                                           "remaining": state.next_move.remaining,
                                                           "unit": state.next_move.unit},
        "moves": [{"joint": m.joint, "remaining": m.remaining, "unit": m.unit, "within": m.within}
                  for m in (state.moves or ())],
        "source_error_mm": state.source_error_mm, "beam_error_deg": state.beam_error_deg,
        "update_ms": 1000.0 * state.update_s,
    }


def _positive(value: float, option: str) -> float:
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{option} must be > 0, got {value}")
    return value


def register(app: typer.Typer) -> None:
    _register_guide(app)
    register_export(app)


def _register_guide(app: typer.Typer) -> None:
    @app.command()
    def guide(
        plan: Path = typer.Option(..., help="Plan file (carmnav plan --device ...) with joint targets."),
        tracker: str = typer.Option("sim", help="sim (the simulated tracker) or igtl://127.0.0.1:18944 (an "
                                    "OpenIGTLink server carmnav opens; PLUS or Slicer connect and send TRANSFORMs)."),
        base: str = typer.Option("mobile", help="mobile (all 8 joints, base first) or fixed (the base stays)."),
        operator: str = typer.Option("none", help="sim: a simulated operator executes the shown moves; none: a "
                                     "person moves the C-arm."),
        steps: int = typer.Option(0, help="Non-interactive: run this many tracker frames on a simulated clock "
                                  "(needs --tracker sim); 0: live display in real time."),
        start: Path = typer.Option(None, help="Joint configuration file: the simulated C-arm's start (default: "
                                   "home)."),
        seed: int = typer.Option(0, help="Seed of the simulated tracker and operator."),
        rate_hz: float = typer.Option(30.0, help="Simulated tracker frame rate (Hz)."),
        marker_noise_mm: float = typer.Option(0.25, "--marker-noise-mm", help="Simulated marker noise, per axis "
                                              "(mm)."),
        latency_ms: float = typer.Option(30.0, help="Simulated tracker latency (ms)."),
        dropout: float = typer.Option(0.0, help="Probability that a block of 3 simulated frames is lost."),
        max_age_ms: float = typer.Option(200.0, help="Oldest tracking shown as current (ms); older stops guidance."),
        log: Path = typer.Option(None, help="Write every displayed state here (JSON)."),
        timeout_s: float = typer.Option(0.0, help="Live mode: stop after this many seconds (0: until done or "
                                        "Ctrl-C)."),
        preview: Path = typer.Option(None, help="X-ray file (JSON with its geometry, e.g. carmnav drr --out "
                                     "p.npy writes p.json): sent as the PreviewDRR IMAGE with --tracker igtl://."),
        path_check: bool = typer.Option(True, "--path-check/--no-path-check", help="Move the joints in a "
                                        "base-first order that keeps the C-arm clear of the obstacles along the "
                                        "whole path (carmnav.motion; needs python-fcl)."),
        session: Path = typer.Option(None, help="Session folder (carmnav view --session) whose table, skin and "
                                     "hands are the obstacles; default the plan's table and hands."),
        margin_mm: float = typer.Option(20.0, help="Clearance the path keeps (mm), with --path-check."),
    ) -> None:
        """Guide the C-arm to a plan: per joint the remaining move, base first; stops on stale tracking."""
        from carmnav.guidance import Guide, SimulatedOperator, format_state, simulate_guidance, target_from_plan
        from carmnav.io import write_json
        from carmnav.kinematics import load_device, read_joints
        from carmnav.planning import read_plan
        from carmnav.tracking import SimulatedTracker

        if base not in ("mobile", "fixed"):
            raise InputError(f"--base must be mobile or fixed, got {base!r}")
        if operator not in ("sim", "none"):
            raise InputError(f"--operator must be sim or none, got {operator!r}")
        if steps < 0:
            raise InputError(f"--steps must be >= 0, got {steps}")
        if not (tracker == "sim" or tracker.startswith("igtl://")):
            raise InputError(f"--tracker must be sim or igtl://HOST:PORT, got {tracker!r}")
        if steps and tracker != "sim":
            raise InputError("--steps (a simulated clock) needs --tracker sim")
        if operator == "sim" and tracker != "sim":
            raise InputError("--operator sim moves the simulated C-arm; it needs --tracker sim")
        max_age_s = _positive(max_age_ms, "--max-age-ms") / 1000.0
        _positive(rate_hz, "--rate-hz")
        if latency_ms < 0 or marker_noise_mm < 0 or not 0 <= dropout <= 1:
            raise InputError("--latency-ms and --marker-noise-mm must be >= 0 and --dropout in [0, 1]")
        p = read_plan(plan)
        name = (p.get(f"joints_{base}_base") or {}).get("device")
        if not name:
            raise InputError(f"{plan}: the plan has no joint targets for a {base} base (plan with --device)")
        device = load_device(name)
        target = target_from_plan(p, base, device)
        q0 = device.home.copy()
        if start is not None:
            q0, dev_name = read_joints(start, default=device.home)
            if dev_name and dev_name != device.name:
                raise InputError(f"{start}: joints of device {dev_name!r}, the plan is for {device.name!r}")
            if not device.within_limits(q0, 1e-6):
                raise InputError(f"{start}: the start joints lie outside the limits of {device.name}")
        if preview is not None and tracker == "sim":
            raise InputError("--preview is sent over OpenIGTLink; it needs --tracker igtl://HOST:PORT")
        xray = None
        if preview is not None:
            from carmnav.io import read_xray

            xray = read_xray(preview)
        order, order_from_start = _move_order(p, device, target, q0, tracker, path_check, session, margin_mm)
        g = Guide(target, device, max_age_s=max_age_s, order=order)
        records = []
        if tracker == "sim":
            t0 = 0.0 if steps else time.monotonic()
            trk = SimulatedTracker(device, target.tracker_from_base, q0, rate_hz=rate_hz, noise_mm=marker_noise_mm,
                                   latency_s=latency_ms / 1000.0, dropout=dropout, seed=seed, t0_s=t0)
            op = SimulatedOperator(device, seed=seed) if operator == "sim" else None
        else:
            from carmnav.tracking.igtl import IGTLTracker

            trk = IGTLTracker.from_url(tracker)
            op = None
            if xray is not None:
                from carmnav.tracking.igtl import IMAGE_NAME

                try:
                    trk.server.send_image(IMAGE_NAME, xray.image, xray.projector)
                except InputError:
                    trk.close()
                    raise
        try:
            if steps:
                run = simulate_guidance(g, trk, op, steps)
                records = [_state_record(s) for s in run.states]
                final = run.states[-1]
                typer.echo(format_state(final))
                stopped = sum(s.status == "stopped" for s in run.states)
                typer.echo(f"{'done' if run.done else 'not done'} after {run.steps} frames ({run.time_s:.1f} s "
                           f"simulated), {run.moves} moves, {stopped} stopped states")
            else:
                final = _live(g, trk, op, timeout_s, records, order_from_start)
        finally:
            close = getattr(trk, "close", None)
            if close:
                close()
            if log is not None:
                write_json(log, {"plan": str(plan), "base": base, "tracker": tracker, "states": records})
        if final is None or final.status != "done":
            raise typer.Exit(1)


def _plan_environment(plan: dict, tracker_from_base):
    """The obstacles a plan file records (its table box and hands, tracker frame) around its C-arm base."""
    from carmnav.motion import Environment, hand_obstacle, table_obstacle
    from carmnav.planning import Hand, Table

    inputs = plan.get("inputs") or {}
    obs = []
    if inputs.get("table"):
        obs.append(table_obstacle(Table(inputs["table"]["min_mm"], inputs["table"]["max_mm"])))
    for i, h in enumerate(inputs.get("hands") or []):
        obs.append(hand_obstacle(Hand(h["p0_mm"], h.get("p1_mm"), float(h.get("radius_mm", 0.0)),
                                      h.get("name", f"hand {i}")), i))
    return Environment(tracker_from_base, obs)


def _move_order(plan, device, target, q0, tracker, path_check, session, margin_mm):
    """The joint order guidance shows: base first, then the arm in an order whose one-joint-at-a-time path from
    the start keeps ``margin_mm`` (carmnav.motion.plan_order). Returns (order, order_from_start): with the
    simulated tracker the start ``q0`` is known and the order is planned now (order_from_start None); with a live
    tracker the start is the first complete reading, so ``order_from_start(q)`` plans it then (:func:`_live`)."""
    from carmnav.guidance import BASE_FIRST_ORDER
    from carmnav.kinematics import JOINT_NAMES

    if not path_check:
        return BASE_FIRST_ORDER, None
    margin_mm = _positive(margin_mm, "--margin-mm")
    try:
        from carmnav.motion import environment_from_scene, plan_order

        if session is not None:
            from carmnav.scene import load_session

            env = environment_from_scene(load_session(session, device=device))
        else:
            env = _plan_environment(plan, target.tracker_from_base)
    except ImportError:
        m = plan.get("motion") or {}
        if tracker != "sim" and m.get("order") and m.get("base") == target.base:
            typer.echo("order: the plan's collision-free order from the planner's start joints (python-fcl is not "
                       "installed, so the path from the live start is not checked: pip install 'carmnav[motion]')",
                       err=True)
            return tuple(JOINT_NAMES.index(n) for n in m["order"]), None
        typer.echo("order: base first (python-fcl is not installed: pip install 'carmnav[motion]' to check the "
                   "path)", err=True)
        return BASE_FIRST_ORDER, None

    def order_from(q_start):
        found = plan_order(device, q_start, target.q, env, margin_mm=margin_mm)
        if found.order is None:
            typer.echo(f"carmnav: no collision-free path to the plan: {found.reason}; nothing was moved. Move the "
                       "obstacle or the C-arm's start, or lower --margin-mm", err=True)
            raise typer.Exit(1)
        return found.order

    if tracker != "sim":
        typer.echo("order: planned from the first complete tracker reading (the live start)", err=True)
        return BASE_FIRST_ORDER, order_from
    return order_from(q0), None


def _live(g, trk, op, timeout_s, records, order_from_start=None):
    """Real-time loop with a rich live display; returns the last state (Ctrl-C ends it). ``order_from_start(q)``
    (see :func:`_move_order`) sets the move order from the first complete reading, before any move is shown."""
    from rich.live import Live

    from carmnav.guidance import state_table

    period = 1.0 / getattr(trk, "rate_hz", 30.0)
    clock = getattr(trk, "now", time.monotonic)  # the tracker's clock (OpenIGTLink: Unix time)
    server = getattr(trk, "server", None)
    if server is not None:
        server.send_transform("SourcePlanToTracker", g.target.tracker_from_source)
    t_start = clock()
    state = None
    try:
        with Live(refresh_per_second=10, transient=False) as live:
            while True:
                now = clock()
                frame = trk.latest(now)
                state = g.update(frame, now)
                if order_from_start is not None and state.q is not None:
                    g.order = order_from_start(state.q)  # the Guide is this call's own: its order is set once here
                    order_from_start = None
                    state = g.update(frame, now)  # the same frame, its moves listed in that order
                if server is not None and state.status == "stopped" and server.n_clients == 0:
                    state = replace(state, message=state.message + " (no OpenIGTLink client connected: the tracker "
                                    "connection is lost or not made yet)")
                records.append(_state_record(state))
                live.update(state_table(state))
                if server is not None:
                    server.send_string("Guidance", state.message)
                    if state.tracker_from_source is not None:
                        server.send_transform("SourceToTracker", state.tracker_from_source)
                if state.status == "done" or (timeout_s and now - t_start > timeout_s):
                    break
                if op is not None:
                    q = trk.true_joints(now)
                    q_new = op.act(state, q, now, period)
                    if not np.array_equal(q_new, q):
                        trk.set_joints(q_new, now)
                time.sleep(max(0.0, period - (clock() - now)))
    except KeyboardInterrupt:
        pass
    return state


def _find_plan(session: Path) -> Path:
    for cand in (session / "plan.json", session / "planning" / "plan.json"):
        if cand.is_file():
            return cand
    raise InputError(f"{session}: no plan.json (nor planning/plan.json) in the session folder")


def register_export(app: typer.Typer) -> None:
    @app.command("export-slicer")
    def export_slicer_cmd(
        session: Path = typer.Argument(..., help="Session folder: plan.json or planning/plan.json (carmnav plan, "
                                       "carmnav demo)."),
        out: Path = typer.Option(None, help="Folder to write (default: SESSION/slicer)."),
        ct: Path = typer.Option(None, help="The CT (adds CtToTracker.tfm, ct.nrrd and the preview DRR)."),
        tracker_from_ct: Path = typer.Option(None, "--tracker-from-ct", help="Transform file ct -> tracker (with "
                                             "--ct)."),
        skin: Path = typer.Option(None, help="Skin mesh (PLY) in the CT frame, e.g. the phantom's skin.ply."),
    ) -> None:
        """Write the session as files 3D Slicer opens: ITK transforms, VTK/PLY models, NRRD images (LPS)."""
        from carmnav.planning import read_plan
        from carmnav.tracking.slicer import export_slicer

        session = Path(session)
        if not session.is_dir():
            raise InputError(f"{session}: not a folder (give the session folder that holds plan.json)")
        if (ct is None) != (tracker_from_ct is None):
            raise InputError("--ct and --tracker-from-ct go together (the CT and where it lies in the tracker frame)")
        if skin is not None and ct is None:
            raise InputError("--skin needs --ct and --tracker-from-ct (the skin is in the CT frame)")
        plan = read_plan(_find_plan(session))
        vol = t_ct = mesh = None
        if ct is not None:
            from carmnav.ct import load_volume, read_ply
            from carmnav.io import read_transform

            t_ct = read_transform(tracker_from_ct, "ct", "tracker")
            vol = load_volume(ct)
            mesh = read_ply(skin) if skin is not None else None
        folder = out if out is not None else session / "slicer"
        written = export_slicer(folder, plan, vol, t_ct, mesh)
        typer.echo(f"{len(written)} files for 3D Slicer -> {folder}: " + ", ".join(p.name for p in written))
