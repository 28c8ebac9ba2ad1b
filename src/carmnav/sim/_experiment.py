"""The paper's experiment in its order: appearance model (5.1) and registration, reference pose (5.2), then the
positioning in three settings (5.3), repeated N times each on the batch harness (:mod:`carmnav.evaluation`).

:func:`run_experiment` takes what the earlier sections produced (the registered ``tracker_from_ct``, the plan,
and, when given, the appearance model's and registration's numbers, passed through as they are), calibrates the
acceptance threshold on its own seeds, runs the cases through :func:`carmnav.evaluation.run_cases` and returns
per-setting statistics (:func:`summarise`) and the goals of issue 12 checked against them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["run_experiment", "summarise", "GOAL_MEAN_CC", "GOAL_ONE_EXPOSURE"]

GOAL_MEAN_CC = 0.95
"""Issue 12: settings 2 and 3 mean CC at least this (and above setting 1 in every repetition set)."""
GOAL_ONE_EXPOSURE = 0.95
"""Issue 12: one exposure in at least this fraction of the guided runs."""


def _stats(runs: list[dict]) -> dict:
    from carmnav.sim._budget import summarise_budget

    done = [r for r in runs if r.get("cc") is not None]
    cc = np.array([r["cc"] for r in done], dtype=float)
    ex = np.array([r["exposures"] for r in done], dtype=float)
    paths = [r["path"] for r in done if r.get("path")]
    return {
        "runs": len(runs),
        "imaged": len(done),
        "unreachable": sum(r["status"] == "unreachable" for r in runs),
        "blocked": sum(r["status"] == "blocked" for r in runs),
        "cc_mean": float(cc.mean()) if len(cc) else None,
        "cc_min": float(cc.min()) if len(cc) else None,
        "cc_max": float(cc.max()) if len(cc) else None,
        "cc_first_mean": float(np.mean([r["ccs"][0] for r in done])) if done else None,
        "exposures_mean": float(ex.mean()) if len(ex) else None,
        "exposures_max": int(ex.max()) if len(ex) else None,
        "one_exposure_fraction": float(np.mean(ex == 1)) if len(ex) else None,
        "success_fraction": float(np.mean([bool(r.get("accepted")) for r in runs])) if runs else None,
        "source_error_mm_mean": float(np.mean([r["source_error_mm"] for r in done])) if done else None,
        "beam_error_deg_mean": float(np.mean([r["beam_error_deg"] for r in done])) if done else None,
        "roll_error_deg_mean": float(np.mean([r["roll_error_deg"] for r in done])) if done else None,
        "collisions": sum(not p["collision_free"] for p in paths),
        "min_clearance_mm": float(min(p["min_clearance_mm"] for p in paths)) if paths else None,
        "simulated_s_mean": float(np.mean([r["simulated_s"] for r in done])) if done else None,
        "moves_mean": float(np.mean([r["moves"] for r in done])) if done else None,
        "cc_vs_plan_mean": (float(np.mean([r["cc_vs_plan"] for r in done])) if done and all(
            r.get("cc_vs_plan") is not None for r in done) else None),
        "fine_met_fraction": (float(np.mean([bool(r.get("fine_met")) for r in done]))
                              if done and any("fine_met" in r for r in done) else None),
        "budget": summarise_budget([r["budget"] for r in done if r.get("budget")]) or None,
    }


def summarise(records: dict[str, dict]) -> dict:
    """Per-setting statistics of case results ``{case_id: result}`` (:func:`carmnav.evaluation.positioning_case`),
    the repetition-set comparisons and the goals of issue 12, each computed from the results."""
    from carmnav.evaluation._positioning import SETTINGS

    by = {s: [r for r in records.values() if r["setting"] == s] for s in SETTINGS}
    out = {"settings": {SETTINGS[s]: _stats(v) for s, v in by.items() if v}}
    sets = {}
    for r in records.values():
        sets.setdefault(r["seed"], {})[r["setting"]] = (r.get("cc"), r["ccs"][0] if r.get("ccs") else None)
    comp = []
    for seed, ccs in sorted(sets.items()):
        if 1 in ccs and ccs[1][0] is not None:
            row = {"seed": seed, **{SETTINGS[s]: ccs[s][0] for s in SETTINGS if s in ccs},
                   **{f"{SETTINGS[s]}_first": ccs[s][1] for s in SETTINGS if s in ccs}}
            for k, name in ((0, "guided_above_manual"), (1, "guided_above_manual_first_shot")):
                row[name] = all(ccs[s][k] is not None and ccs[s][k] > ccs[1][k] for s in (2, 3) if s in ccs)
            comp.append(row)
    out["repetition_sets"] = comp
    s3 = by.get(3, [])
    gain = [r for r in s3 if r.get("accepted") and not r.get("fixed_base_reachable_at_start", True)]
    out["setting3_success_where_setting2_unreachable"] = (len(gain) / len(s3)) if s3 else None
    guided = [r for s in (2, 3) for r in by.get(s, []) if r.get("cc") is not None]
    g = {}
    for s in (2, 3):
        st = out["settings"].get(SETTINGS[s])
        if st and st["cc_mean"] is not None:
            g[f"{SETTINGS[s]}_mean_cc_ge_{GOAL_MEAN_CC}"] = st["cc_mean"] >= GOAL_MEAN_CC
    g["guided_above_manual_every_set"] = bool(comp) and all(c["guided_above_manual"] for c in comp)
    g["guided_above_manual_first_shot_every_set"] = bool(comp) and all(c["guided_above_manual_first_shot"]
                                                                       for c in comp)
    g["guided_one_exposure_fraction"] = (float(np.mean([r["exposures"] == 1 for r in guided])) if guided else None)
    g[f"guided_one_exposure_ge_{GOAL_ONE_EXPOSURE}"] = (g["guided_one_exposure_fraction"] is not None
                                                        and g["guided_one_exposure_fraction"] >= GOAL_ONE_EXPOSURE)
    g["guided_collisions"] = sum(not r["path"]["collision_free"] for r in guided if r.get("path"))
    g["no_guided_collision"] = g["guided_collisions"] == 0
    out["goals"] = g
    return out


def run_experiment(room_spec: dict, plan: dict, tracker_from_ct_registered, folder, *, n: int = 5, seed: int = 0,
                   workers: int = 1, processes: bool = False, scheduler: str = "local", progress: bool = False,
                   room=None, sections: dict | None = None, calibration_shots: int | None = None,
                   fine: bool = True, settings=(1, 2, 3)) -> dict:
    """Run the experiment; results under ``folder`` (the harness's ``cases/`` and ``results.jsonl``).

    room_spec : :func:`carmnav.sim.room_spec` (the TRUE room); plan : :func:`carmnav.planning.read_plan`'s dict
    (made with the registered pose); tracker_from_ct_registered : (4, 4); n : repetitions per setting;
    seed : the first run seed; workers, processes, scheduler : :func:`carmnav.evaluation.run_cases`;
    room : an already built :class:`carmnav.sim.SimRoom` of the spec, kept for cases run in this process;
    sections : the earlier sections' numbers ({"appearance": {...}, "registration": {...}, "plan": {...}}),
    returned as given; calibration_shots : exposures of the threshold calibration;
    fine : guidance ends with the fine-alignment phase whose tolerances come from the CC sensitivity measured in
    this room (:func:`carmnav.sim.cc_sensitivity`, :func:`carmnav.sim.fine_from_sensitivity`, calibration seeds);
    False: guidance stops at its coarse tolerances (the behaviour before the fine phase); settings : which of the
    three settings to run.

    Returns {"sections": ..., "acceptance": {...}, "sensitivity": {...} | None, "fine": {...} | None,
    "cases": {case_id: result}, "failed": {case_id: error}, "summary": :func:`summarise`, "time_s"}.
    """
    import time

    from carmnav.evaluation import run_cases
    from carmnav.evaluation._positioning import plan_for_cases, positioning_case, positioning_cases
    from carmnav.sim._acceptance import CALIBRATION_SHOTS, acceptance_threshold
    from carmnav.sim._imaging import floating_image, image_cc, xray_at_source
    from carmnav.sim._room import remember_room, room_from_spec

    t0 = time.perf_counter()
    if room is not None:
        remember_room(room_spec, room)
    r = room_from_spec(room_spec)
    p = plan_for_cases(plan)
    t_reg = np.asarray(tracker_from_ct_registered, dtype=float)
    floating = floating_image(r, t_reg, p["tracker_from_source"])
    acc = acceptance_threshold(r, p["tracker_from_source"], floating,
                               n=CALIBRATION_SHOTS if calibration_shots is None else int(calibration_shots))
    ceiling = image_cc(xray_at_source(r, p["tracker_from_source"], seed=acc["seed"] - 1), floating)
    sens = fine_k = None
    if fine:
        from carmnav.sim._guided import TRACKER_SETTINGS
        from carmnav.sim._sensitivity import cc_sensitivity, fine_from_sensitivity

        sens = cc_sensitivity(r, p["tracker_from_source"], floating)
        fine_k = fine_from_sensitivity(sens, GOAL_MEAN_CC, noise_mm=TRACKER_SETTINGS["noise_mm"])
    cases = positioning_cases(n, room_spec, p, t_reg, acc["threshold"], seed=seed, fine=fine_k, settings=settings)
    batch = run_cases(positioning_case, cases, folder, scheduler=scheduler, workers=workers, processes=processes,
                      progress=progress)
    results = batch.results()
    failed = {rec.case_id: rec.error for rec in batch.failed}
    return {"sections": sections or {}, "acceptance": {**acc, "cc_at_plan": ceiling}, "sensitivity": sens,
            "fine": fine_k,
            "detector_px": list(r.projector(np.eye(4)).size_px), "cases": results, "failed": failed,
            "summary": summarise(results), "time_s": time.perf_counter() - t0}
