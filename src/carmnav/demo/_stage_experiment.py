"""Demo stage: the paper's positioning experiment (section 5.3) in the simulated room: manual positioning,
IK guidance with the base fixed, 8-DoF IK guidance, each repeated N times on the batch harness; the CC of the
X-ray at the reached TRUE pose against the planned floating image (Fig. 17), exposures, collisions."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, png_bytes

NAME = "experiment"
N_FULL, N_QUICK = 5, 1  # repetitions per setting
LABELS = {"manual": "1 manual", "fixed": "2 IK, base fixed", "mobile": "3 IK, 8 DoF"}


def _pose_error(t, truth, centre_ct) -> dict:
    """Rotation (deg) and displacement of the ROI centre (mm) of a CT pose against the truth."""
    from carmnav.geometry import apply, rotation_angle

    return {"rotation_deg": float(np.degrees(rotation_angle(np.asarray(t) @ np.linalg.inv(truth)))),
            "roi_centre_mm": float(np.linalg.norm(apply(np.asarray(t), centre_ct) - apply(truth, centre_ct)))}


def _cc_figure(cases, threshold) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.5, 3.8))
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    rng = np.random.default_rng(0)  # horizontal jitter of the strip plot only
    for i, name in enumerate(LABELS):
        runs = [r for r in cases.values() if r["base"] == name and r.get("cc") is not None]
        for k, key, c in ((0, "cc", "tab:blue"), (1, "first", "tab:orange")):
            v = [r["cc"] if key == "cc" else r["ccs"][0] for r in runs]
            x = i + (k - 0.5) * 0.3 + rng.uniform(-0.05, 0.05, len(v))
            ax.scatter(x, v, s=18, c=c, label=("final image" if key == "cc" else "first image") if i == 0 else None)
            if v:
                ax.hlines(np.mean(v), i + (k - 0.5) * 0.3 - 0.1, i + (k - 0.5) * 0.3 + 0.1, colors="k")
        ex = [r["exposures"] for r in runs]
        ax2.bar(i, np.mean(ex) if ex else 0, color="tab:gray")
        ax2.scatter(np.full(len(ex), i) + rng.uniform(-0.1, 0.1, len(ex)), ex, s=14, c="k")
    ax.axhline(threshold, ls="--", c="tab:red", lw=0.8, label=f"acceptance {threshold:.3f}")
    for a, t in ((ax, "CC with the planned image"), (ax2, "exposures (bar: mean)")):
        a.set_xticks(range(len(LABELS)), list(LABELS.values()), fontsize=8)
        a.set_title(t, fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return png_bytes(fig)


def _path_figure(run) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from carmnav.kinematics import IS_ANGLE, JOINT_KEYS

    tr = run["trajectory"]
    t, q = np.asarray(tr["t_s"]), np.asarray(tr["q"])
    user = np.where(IS_ANGLE, np.degrees(q), q)
    fig = Figure(figsize=(9, 3.6))
    FigureCanvasAgg(fig)
    a1, a2 = fig.subplots(1, 2)
    for j, key in enumerate(JOINT_KEYS):
        (a2 if IS_ANGLE[j] else a1).plot(t, user[:, j], label=key)
    for a, u in ((a1, "mm"), (a2, "deg")):
        a.set_xlabel("simulated time (s)")
        a.set_ylabel(u)
        a.legend(fontsize=7)
    fig.suptitle(f"setting 3, seed {run['seed']}: true joints during guidance (order "
                 f"{', '.join(JOINT_KEYS[i].rsplit('_', 1)[0] for i in run['order'])})", fontsize=9)
    fig.tight_layout()
    return png_bytes(fig)


def _fmt(v, nd=3):
    return "-" if v is None else (round(v, nd) if isinstance(v, float) else v)


def run(ctx: DemoContext, *, n: int | None = None, workers: int = 1, processes: bool = False,
        scheduler: str = "local", progress: bool = False, fine: bool = True) -> StageResult:
    """The experiment on the phantom of ``ctx`` and the planning stage's plan (with the registered CT pose when
    registration ran, else the truth). n : repetitions per setting (default :data:`N_FULL`, :data:`N_QUICK` when
    quick); workers, processes, scheduler, progress : :func:`carmnav.evaluation.run_cases` (the demo: one thread)."""
    from carmnav.ct import roi
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.planning import read_plan
    from carmnav.sim import DETECTOR_FACTOR, make_room, room_spec, run_experiment

    ph = ctx.state["phantom"]
    room0 = default_room(ph)
    truth = room0.tracker_from_ct
    t_reg = np.asarray(ctx.state.get("tracker_from_ct", truth), dtype=float)
    plan = read_plan(ctx.out_dir / "planning" / "plan.json")
    factor = 2 * DETECTOR_FACTOR if ctx.quick else DETECTOR_FACTOR
    spec = room_spec(truth, room0.table_min_mm, room0.table_max_mm, demo_base_pose(), phantom_seed=ctx.seed,
                     phantom_spacing_mm=ph.config.spacing_mm, detector_factor=factor)
    centre = roi(ph.labels, ctx.roi).centre_ct
    sections = {"registration": {"registered": "tracker_from_ct" in ctx.state, **_pose_error(t_reg, truth, centre)},
                "plan": {"source_pose": plan["source_pose"], "distance_mm": plan.get("distance_mm")}}
    if "tracker_from_ct_surface" in ctx.state:
        sections["appearance"] = _pose_error(ctx.state["tracker_from_ct_surface"], truth, centre)
    if n is None:
        n = N_QUICK if ctx.quick else N_FULL
    res = run_experiment(spec, plan, t_reg, ctx.out_dir / "experiment", n=n, seed=ctx.seed, workers=workers,
                         processes=processes, scheduler=scheduler, progress=progress, room=make_room(spec, ph),
                         sections=sections,
                         calibration_shots=6 if ctx.quick else None, fine=fine)
    summ, acc = res["summary"], res["acceptance"]
    table = {"repetitions per setting": n, "detector (px)": " x ".join(map(str, res["detector_px"])),
             "acceptance threshold (CC, median on the 5 mm / 0.5 deg boundary)": round(acc["threshold"], 4),
             "CC at the planned pose (physics vs DRR, registered pose)": round(acc["cc_at_plan"], 4)}
    for k, v in sections.items():
        if k != "plan":
            table[f"{k}: CT pose error, rotation (deg) / ROI centre (mm)"] = (
                f"{v['rotation_deg']:.3f} / {v['roi_centre_mm']:.2f}")
    keys = ("cc_mean", "cc_min", "cc_first_mean", "exposures_mean", "exposures_max", "one_exposure_fraction",
            "success_fraction", "unreachable", "blocked", "source_error_mm_mean", "beam_error_deg_mean",
            "roll_error_deg_mean", "collisions", "min_clearance_mm", "simulated_s_mean", "moves_mean",
            "cc_vs_plan_mean", "fine_met_fraction")
    per = {f"{LABELS[s]}: {k}": _fmt(st[k]) for s, st in summ["settings"].items() for k in keys}
    goals = {k: _fmt(v) for k, v in summ["goals"].items()}
    goals["setting 3 succeeds where setting 2 cannot reach (fraction of setting-3 starts)"] = _fmt(
        summ["setting3_success_where_setting2_unreachable"])
    exposures = {LABELS[s]: f"mean {_fmt(st['exposures_mean'], 2)}, max {st['exposures_max']}, one exposure "
                 f"{_fmt(st['one_exposure_fraction'], 2)}" for s, st in summ["settings"].items()}
    figs = [("Fig. 17 of the paper, simulated: CC of each run's final and first X-ray with the planned image "
             "(bar: mean), and the exposures per run.", _cc_figure(res["cases"], acc["threshold"]))]
    guided = [r for r in res["cases"].values() if r["base"] == "mobile" and r.get("trajectory")]
    if guided:
        figs.append(("The motion of one 8-DoF guided run: every true joint against time, base first.",
                     _path_figure(guided[0])))
    if res.get("fine"):
        f = res["fine"]
        table["fine alignment: focal spot x / y / z (mm), tilt about x / y (deg), roll (deg), frames"] = (
            " / ".join(f"{v:.3f}" for v in f["shift_mm"]) + ", " + " / ".join(f"{v:.4f}" for v in f["tilt_deg"])
            + f", {f['roll_deg']:.3f}, {f['frames']}")
    results = {k: res[k] for k in ("sections", "acceptance", "detector_px", "summary", "failed", "sensitivity",
                                   "fine")}
    results["cases"] = {c: {k: v for k, v in r.items() if k != "trajectory"} for c, r in res["cases"].items()}
    results["n"] = n
    section = Section(
        "Positioning experiment (paper section 5.3, Fig. 17)",
        text=(f"{n} run(s) of each setting on the batch harness: (1) manual positioning by a seeded operator who "
              "reads the angle scales to 2 deg and eyeballs distances to 2-3 cm, then fluoro-hunts (corrects 70 % "
              "of the error the image shows, up to 10 exposures); (2) IK guidance with the cart fixed where it was "
              "wheeled in; (3) 8-DoF IK guidance from a cart start anywhere in the tracking volume, base first. "
              "Guidance runs the simulated tracker (noise, dropouts, latency), the joint order of the collision-"
              "free planner, and takes the physical X-ray at the TRUE reached pose; the floating image is the DRR "
              "at the registered CT pose and the planned source pose; CC over the detector on log images. An image "
              "is acceptable at or above the median CC of calibration exposures on the 5 mm / 0.5 deg tolerance "
              "boundary (seeds apart from the runs). Paths are checked by an independent 2.5 mm swept check of the "
              "true trajectory. Goals of issue 12 as computed from the runs (true = met)."),
        tables=[("per setting", per), ("exposures", exposures), ("goals (issue 12)", goals), ("set-up", table)],
        figures=figs,
    )
    return StageResult(section, results)
