"""Demo stage: guide the simulated C-arm to the planning stage's plan, from the simulated tracker (marker noise,
dropouts, latency), with the simulated operator executing the shown moves; fixed base and mobile base."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, png_bytes

NAME = "guidance"

_START_BASE_OFFSET = np.array([-400.0, 300.0, np.radians(8.0)])  # the mobile case's cart start, from home


def _true_errors(device, t_base, q_true, t_plan):
    """Ground-truth source position (mm) and beam (deg) errors of each true configuration (N, 8)."""
    t = t_base @ device.fk(np.asarray(q_true))
    e_mm = np.linalg.norm(t[:, :3, 3] - t_plan[:3, 3], axis=1)
    e_deg = np.degrees(np.arccos(np.clip(t[:, :3, 2] @ t_plan[:3, 2], -1.0, 1.0)))
    return e_mm, e_deg


def _figure(runs, dt) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.6))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(runs))
    for ax, (name, (run, e_mm)) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        t = dt * np.arange(1, len(e_mm) + 1)
        ax.semilogy(t, np.maximum(e_mm, 1e-2), c="tab:blue", label="true source error (mm)")
        stopped = np.array([s.status == "stopped" for s in run.states])
        for k in np.flatnonzero(stopped):
            ax.axvspan(t[k] - dt, t[k], color="tab:red", alpha=0.25, lw=0)
        ax.axhline(5.0, c="k", ls="--", lw=0.8, label="source tolerance (5 mm)")
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel("mm")
        ax.set_title(f"{name} base: {'done' if run.done else 'not done'} after {t[-1]:.1f} s, {run.moves} moves",
                     fontsize=10)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return png_bytes(fig)


def run(ctx: DemoContext) -> StageResult:
    from carmnav.guidance import Guide, SimulatedOperator, Tolerances, simulate_guidance, target_from_plan
    from carmnav.kinematics import load_device
    from carmnav.planning import read_plan
    from carmnav.tracking import SimulatedTracker

    plan = read_plan(ctx.out_dir / "planning" / "plan.json")
    device = load_device("arcadis-varic")
    tol = Tolerances()
    results, runs, table = {"tolerances": vars(tol)}, {}, {}
    for base in ("fixed", "mobile"):
        target = target_from_plan(plan, base, device)
        q0 = device.home.copy()
        if base == "mobile":
            q0[:3] += _START_BASE_OFFSET
        sim = SimulatedTracker(device, target.tracker_from_base, q0, rate_hz=30.0, noise_mm=0.25, latency_s=0.03,
                               dropout=0.05, dropout_burst=8, seed=ctx.seed)
        guide = Guide(target, device, tol, max_age_s=0.2)
        run_ = simulate_guidance(guide, sim, SimulatedOperator(device, seed=ctx.seed), steps=3000)
        e_mm, e_deg = _true_errors(device, target.tracker_from_base, run_.q_true, target.tracker_from_source)
        upd = np.array([s.update_s for s in run_.states if s.shows_pose]) * 1000.0
        first_ms, upd = upd[0], upd[1:]  # the first update may compile kernels (numba), shown apart
        stopped = sum(s.status == "stopped" for s in run_.states)
        stale_shown = sum(s.shows_pose and s.now_s - s.timestamp_s > guide.max_age_s for s in run_.states)
        final = run_.states[-1]
        results[base] = {"done": run_.done, "frames": run_.steps, "simulated_s": run_.time_s, "moves": run_.moves,
                         "stopped_states": stopped, "stale_poses_shown": stale_shown,
                         "true_source_error_mm": float(e_mm[-1]), "true_beam_error_deg": float(e_deg[-1]),
                         "shown_source_error_mm": final.source_error_mm, "update_ms_first": float(first_ms),
                         "update_ms_median": float(np.median(upd)), "update_ms_max": float(np.max(upd))}
        runs[base] = (run_, e_mm)
        table[f"{base} base: done / frames / moves"] = f"{run_.done} / {run_.steps} / {run_.moves}"
        table[f"{base} base: true final error (mm / deg)"] = f"{e_mm[-1]:.2f} / {e_deg[-1]:.2f}"
        table[f"{base} base: stopped states (dropouts) / stale poses shown"] = f"{stopped} / {stale_shown}"
        table[f"{base} base: update time, first / median / max of the rest (ms)"] = (
            f"{first_ms:.2f} / {np.median(upd):.2f} / {np.max(upd):.2f}")
    # the session as files 3D Slicer opens (LPS): plan, cone, housings, the CT where registration put it, the DRR
    from carmnav.demo._room import default_room
    from carmnav.tracking.slicer import export_slicer

    ph = ctx.state.get("phantom")
    if ph is not None:
        t_ct = ctx.state.get("tracker_from_ct", default_room(ph).tracker_from_ct)
        files = export_slicer(ctx.out_dir / "slicer", plan, ph.volume, t_ct, ph.skin_mesh(), device=device,
                              preview_factor=4 if ctx.quick else 2)
        results["slicer_files"] = [f"slicer/{f.name}" for f in files]
        table["3D Slicer files (slicer/, LPS)"] = ", ".join(f.name for f in files)
    section = Section(
        "Guidance to the plan",
        text=("The simulated tracker watches the C-arm (markers on the cart and the source housing, 0.25 mm noise, "
              "30 Hz, 30 ms latency, bursts of 8 frames lost with probability 0.05); guidance reads the joints "
              "(cart pose for the base, source pose and IK for the arm), shows the remaining move of each joint, "
              "base first, and stops whenever the newest frame is older than 200 ms or a body is missing; a seeded "
              "simulated operator executes each shown move with a 5 % gain error. Fixed base: from the home pose. "
              "Mobile base: the cart starts 400 mm / 300 mm / 8 deg away. Errors are the true ones (FK of the "
              "simulated joints), not the readings guidance used. Red: stopped states."),
        tables=[("guidance", table)],
        figures=[("True source error during guidance (red: guidance stopped, no pose shown)",
                  _figure(runs, 1.0 / 30.0))],
    )
    return StageResult(section, results)
