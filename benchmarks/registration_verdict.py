"""Tune the registration verdict and the covariance calibration on tuning seeds; validate both on disjoint seeds.

Cases: :func:`carmnav.evaluation.physics_registration_case`, judged on data the registration's model did not make:
physics X-rays (carmnav.xray: 80 kVp polychromatic spectrum, CsI panel, scatter and grid, blur, Poisson and
electronic noise) of the phantom's L3, registered on a different planning CT (1.3x the voxel size on a shifted
grid, 15 HU noise). A pose is right when its mTRE <= 2 mm; "called converged" is ``converged`` and, for one view,
``depth_reliable``.

1. Tuning (seeds ``--tune-seeds``; single runs, ``restarts=0``, so the statistics are those of one run): for each
   (similarity threshold, structure threshold) on a grid, the rate of right poses called failures and of wrong
   poses called converged; the pair with the smallest larger rate (ties: the middle of the tied range) is printed.
   Then per view count the covariance factor: the 95th percentile of the squared Mahalanobis distance of the
   target-centre translation error (noise-model covariance) over the right, passing tuning cases, divided by the
   chi-square(3) 95 % quantile 7.81.
2. Validation (seeds ``--val-seeds``, disjoint; the full ``register`` with restarts and the constants now in
   carmnav.registration._register): the same two rates, the 95 % ellipsoid coverage of the target-centre
   translation over the cases called converged, success (mTRE < 1 mm), median mTRE and time.

Each seed draws a start range: the first tuning / validation seed the capture range (``--max-translation-mm``,
``--max-rotation-deg``), the second wide starts (``--wide-translation-mm``, ``--wide-rotation-deg``) so that
wrong optima occur. The constants printed in step 1 go into the code by hand (with this script and the seeds in
their docstrings); step 2 reports the code's constants, and says when they differ from step 1's.

    NUMBA_NUM_THREADS=2 python benchmarks/registration_verdict.py --tune-n 20 8 --val-n 25 8
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

CHI2_3_95 = 7.814727903251178
"""The 95 % quantile of chi-square with 3 degrees of freedom (scipy.stats.chi2.ppf(0.95, 3))."""

RIGHT_MM = 2.0
"""A registered pose is right when its mTRE is at most this (mm)."""


def _cases(ns, seeds, args, views, wide_box=None):
    """The cases of ``seeds`` (capture range, wide starts) with ``ns`` cases each; ``wide_box`` (mm, deg): the
    search box of the wide seed's runs (None: the default 60 mm / 30 deg)."""
    from carmnav.evaluation._registration import physics_registration_cases  # exported by __init__ once added

    out = {}
    for j, (n, seed) in enumerate(zip(ns, seeds, strict=True)):
        wide = j % 2 == 1
        batch = physics_registration_cases(
            n, seed=seed, views=views,
            max_translation_mm=args.wide_translation_mm if wide else args.max_translation_mm,
            max_rotation_deg=args.wide_rotation_deg if wide else args.max_rotation_deg,
            size_px=args.size_px, pixel_spacing_mm=args.pixel_spacing_mm, phantom_spacing_mm=args.phantom_spacing_mm,
            scene=args.scene)
        if wide and wide_box is not None:
            for p in batch.values():
                p["options"] = {"max_translation_mm": wide_box[0], "max_rotation_deg": wide_box[1]}
        out.update(batch)
    return out


def _run(cases, folder, restarts):
    from carmnav.evaluation import run_cases
    from carmnav.evaluation._registration import physics_registration_case

    for p in cases.values():
        p["restarts"] = restarts
    b = run_cases(physics_registration_case, cases, folder, workers=1, progress=False)
    if b.failed:
        print(f"{len(b.failed)} cases failed, e.g. {b.failed[0].case_id}: {b.failed[0].error}", file=sys.stderr)
    return [(r.case_id, r.result) for r in b.ok]


def called(d):
    """Whether the verdict called the pose converged (and, one view, its depth reliable)."""
    return bool(d["converged"] and d["depth_reliable"])


def rates(recs, call):
    """(false failure rate, n right, false success rate, n wrong) for the verdict ``call(d)``."""
    right = [d for d in recs if d["final_mtre_mm"] <= RIGHT_MM]
    wrong = [d for d in recs if d["final_mtre_mm"] > RIGHT_MM]
    ff = float(np.mean([not call(d) for d in right])) if right else float("nan")
    fs = float(np.mean([call(d) for d in wrong])) if wrong else float("nan")
    return ff, len(right), fs, len(wrong)


def _rest_of_verdict(d):
    """The parts of the verdict that the tuning does not set (from ``Result.verdict_stats``): every view's NCC at
    its threshold, not at a bound, finite values, and (one view) a reliable depth."""
    v = d["verdict_stats"]
    return bool(v["ncc_min"] >= v["ncc_threshold"] and not v["at_bound"] and v["finite"] and v["depth_reliable"])


def tune(recs):
    """The (similarity threshold, structure threshold) minimising the larger of the two error rates."""
    if not recs:
        raise SystemExit("no finished tuning case: nothing to tune")
    sims = np.array([d["verdict_stats"]["similarity"] for d in recs])
    strs = np.array([d["verdict_stats"]["structure"] for d in recs])
    rest = np.array([_rest_of_verdict(d) for d in recs])
    ok = np.array([d["final_mtre_mm"] <= RIGHT_MM for d in recs])
    g_grid = np.round(np.arange(0.50, 0.99, 0.01), 2)
    f_grid = np.round(np.arange(2.0, 40.0, 0.5), 1)
    table = np.zeros((len(g_grid), len(f_grid)))
    for a, g in enumerate(g_grid):
        for b, f in enumerate(f_grid):
            c = rest & (sims >= g) & (strs <= f)
            ff = np.mean(~c[ok]) if ok.any() else 0.0
            fs = np.mean(c[~ok]) if (~ok).any() else 0.0
            table[a, b] = max(ff, fs)
    best = table.min()
    ia, ib = np.nonzero(table <= best + 1e-12)
    # The middle of the tied region (in grid steps): the widest margin on both sides.
    k = int(np.argmin((ia - np.median(ia)) ** 2 + (ib - np.median(ib)) ** 2))
    return float(g_grid[ia[k]]), float(f_grid[ib[k]]), float(best)


def mahalanobis_t(d, scale=1.0):
    """Squared Mahalanobis distance of the target-centre translation error under covariance / covariance_scale *
    scale (the noise-model covariance times ``scale``)."""
    c = np.asarray(d["covariance_centre"], dtype=float)[3:, 3:] / d["covariance_scale"] * scale
    e = np.asarray(d["error_centre"], dtype=float)[3:]
    try:
        return float(e @ np.linalg.solve(c, e))
    except np.linalg.LinAlgError:
        return float("inf")


def _binomial_ci(k, n):
    """Wilson 95 % interval of a rate k / n."""
    if n == 0:
        return float("nan"), float("nan")
    z, p = 1.96, k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tune-n", type=int, nargs=2, default=[20, 8],
                    help="cases per view count of the two tuning seeds (capture range, wide starts)")
    ap.add_argument("--val-n", type=int, nargs=2, default=[25, 8],
                    help="cases per view count of the two validation seeds (capture range, wide starts)")
    ap.add_argument("--tune-seeds", type=int, nargs=2, default=[101, 102])
    ap.add_argument("--val-seeds", type=int, nargs=2, default=[201, 202])
    ap.add_argument("--views", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--max-translation-mm", type=float, default=30.0)
    ap.add_argument("--max-rotation-deg", type=float, default=15.0)
    ap.add_argument("--wide-translation-mm", type=float, default=60.0)
    ap.add_argument("--wide-rotation-deg", type=float, default=25.0)
    ap.add_argument("--wide-box", type=float, nargs=2, default=[100.0, 45.0],
                    help="validation: the search box (mm, deg) of the wide seed's runs, so that a right pose from a "
                         "start beyond 80 %% of the default 60 mm / 30 deg box is not failed for reaching it")
    ap.add_argument("--size-px", type=int, default=256)
    ap.add_argument("--pixel-spacing-mm", type=float, default=1.2)
    ap.add_argument("--phantom-spacing-mm", type=float, default=1.0)
    ap.add_argument("--scene", default="phantom", choices=["phantom", "chest"])
    ap.add_argument("--results", type=Path, default=Path("bench-out/registration_verdict"),
                    help="case records (reruns skip finished cases)")
    ap.add_argument("--skip-tuning", action="store_true")
    ap.add_argument("--skip-validation", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if set(args.tune_seeds) & set(args.val_seeds):
        print("carmnav: error: tuning and validation seeds overlap; give disjoint --tune-seeds and --val-seeds",
              file=sys.stderr)
        raise SystemExit(2)
    from carmnav.registration import _register as reg

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from registration import _commit

    commit = os.environ.get("CARMNAV_COMMIT") or _commit()
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {commit}; "
          f"load {os.getloadavg()[0]:.1f}; "
          f"scene {args.scene}, {args.size_px}^2 at {args.pixel_spacing_mm} mm")
    out = {"tuning": {}, "validation": {}}
    tag = f"{args.scene}-{args.size_px}-{args.pixel_spacing_mm}-{args.phantom_spacing_mm}"
    if not args.skip_tuning:
        recs_all = []
        for nv in args.views:
            cases = _cases(args.tune_n, args.tune_seeds, args, nv)
            recs = [d for _, d in _run(cases, args.results / f"tune-{tag}-{nv}v", restarts=0)]
            recs_all += recs
            out["tuning"][nv] = recs
        g, f, worst = tune(recs_all)
        ff, nr, fs, nw = rates(recs_all, lambda d, g=g, f=f: _rest_of_verdict(d) and d["verdict_stats"]["similarity"]
                               >= g and d["verdict_stats"]["structure"] <= f)
        print(f"\ntuning seeds {args.tune_seeds} ({args.tune_n} cases per view count, views {args.views}, "
              f"restarts 0): right {nr}, wrong {nw}")
        print(f"  chosen SIMILARITY_THRESHOLD_GC = {g:.2f}, STRUCTURE_MAX = {f:.1f} "
              f"(false failures {ff:.1%}, false successes {fs:.1%})")
        print(f"  in the code: SIMILARITY_THRESHOLD_GC = {reg.SIMILARITY_THRESHOLD_GC}, "
              f"STRUCTURE_MAX = {reg.STRUCTURE_MAX}" + ("" if (g, f) == (reg.SIMILARITY_THRESHOLD_GC,
                                                                     reg.STRUCTURE_MAX) else "  (DIFFERENT)"))
        # The covariance is calibrated over the cases the verdict passes: on the phantom the thresholds just chosen
        # (the code's, when it is up to date), on another scene the code's own (that scene does not retune them).
        g_cal, f_cal = (g, f) if args.scene == "phantom" else (
            reg.SIMILARITY_THRESHOLD_GC, np.inf if reg.STRUCTURE_MAX is None else reg.STRUCTURE_MAX)
        for nv in args.views:
            recs = out["tuning"][nv]
            good = [d for d in recs if d["final_mtre_mm"] <= RIGHT_MM and _rest_of_verdict(d)
                    and d["verdict_stats"]["similarity"] >= g_cal and d["verdict_stats"]["structure"] <= f_cal
                    and d["covariance_centre"] is not None]
            if len(good) < 5:
                print(f"  {nv} view(s): {len(good)} right passing cases, too few to calibrate the covariance")
                continue
            m2 = np.array([mahalanobis_t(d) for d in good])
            k = float(np.quantile(m2, 0.95) / CHI2_3_95)
            # The phantom calibrates the first tier; the chest CT, whose residuals are more structured, the second.
            k_name, s_name = (("COVARIANCE_SCALE", "COVARIANCE_STRUCTURE_MAX") if args.scene == "phantom" else
                              ("COVARIANCE_SCALE_STRUCTURED", "COVARIANCE_STRUCTURE_MAX_STRUCTURED"))
            print(f"  {nv} view(s): {k_name}[{nv}] = {k:.3g} (std x {np.sqrt(k):.2f}; from {len(good)} "
                  f"cases; median squared distance {np.median(m2):.3g}); in the code: "
                  f"{getattr(reg, k_name, {}).get(nv)}")
            st = np.array([d["verdict_stats"]["structure"] for d in good])
            below = int(np.sum(st <= reg.COVARIANCE_STRUCTURE_MAX.get(nv, -np.inf))) if args.scene != "phantom" else 0
            print(f"  {nv} view(s): residual structure of those cases {st.min():.3g}-{st.max():.3g}: "
                  f"{s_name}[{nv}] = 1.5 x {st.max():.3g} = {1.5 * st.max():.3g} (the calibration's "
                  f"domain); in the code: {getattr(reg, s_name, {}).get(nv)}"
                  + (f"; {below} of them within the first tier's COVARIANCE_STRUCTURE_MAX" if below else ""))
    if not args.skip_validation:
        print(f"\nvalidation seeds {args.val_seeds} ({args.val_n} cases per view count; full register, "
              f"the code's constants: SIMILARITY_THRESHOLD_GC {reg.SIMILARITY_THRESHOLD_GC}, STRUCTURE_MAX "
              f"{reg.STRUCTURE_MAX}, COVARIANCE_SCALE {reg.COVARIANCE_SCALE} up to structure "
              f"{reg.COVARIANCE_STRUCTURE_MAX}, COVARIANCE_SCALE_STRUCTURED {reg.COVARIANCE_SCALE_STRUCTURED} up to "
              f"{reg.COVARIANCE_STRUCTURE_MAX_STRUCTURED}, depth_render_method "
              f"{reg.RegistrationSettings().depth_render_method!r})")
        code = f"g{reg.SIMILARITY_THRESHOLD_GC}-f{reg.STRUCTURE_MAX}-c{reg.COVARIANCE_SCALE.get(1)}-" \
               f"{reg.COVARIANCE_SCALE.get(2)}-smax{reg.COVARIANCE_STRUCTURE_MAX.get(1)}-" \
               f"{reg.COVARIANCE_STRUCTURE_MAX.get(2)}-t{reg.COVARIANCE_SCALE_STRUCTURED.get(1)}-" \
               f"{reg.COVARIANCE_SCALE_STRUCTURED.get(2)}-{reg.COVARIANCE_STRUCTURE_MAX_STRUCTURED.get(1)}-" \
               f"{reg.COVARIANCE_STRUCTURE_MAX_STRUCTURED.get(2)}-" \
               f"s{reg.RegistrationSettings().capture_starts}-d{reg.RegistrationSettings().depth_render_method}"
        print(f"{'views':<8} {'starts':<14} {'n':>3} {'success<1mm':>11} {'median mTRE':>11} {'median t':>8} "
              f"{'attempts':>8} {'right':>5} {'false fail':>10} {'wrong':>5} {'false succ':>10} {'coverage 95%':>13}")
        for nv in args.views:
            cases = _cases(args.val_n, args.val_seeds, args, nv, wide_box=args.wide_box)
            recs = dict(_run(cases, args.results / f"val-{tag}-{nv}v-{code}", restarts=2))
            out["validation"][nv] = recs
            for j, seed in enumerate(args.val_seeds):
                sub = [d for c, d in recs.items() if f"-{seed}-" in c]
                rng = (f"{args.wide_translation_mm:g}/{args.wide_rotation_deg:g}" if j % 2 else
                       f"{args.max_translation_mm:g}/{args.max_rotation_deg:g}") + " mm/deg"
                _row(nv, rng, sub)
            _row(nv, "both", list(recs.values()))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=float))


def _row(nv, rng, sub):
    if not sub:
        return
    ff, nr, fs, nw = rates(sub, called)
    # coverage over the cases whose covariance says it is calibrated (converged, within the calibration's domain)
    conv = [d for d in sub if called(d) and d["covariance_centre"] is not None]
    cal = [d for d in conv if d["covariance_calibrated"]]
    inside = sum(mahalanobis_t(d, d["covariance_scale"]) <= CHI2_3_95 for d in cal)
    lo, hi = _binomial_ci(inside, len(cal))
    mt = np.array([d["final_mtre_mm"] for d in sub])
    cov = (f"{inside}/{len(cal)} {inside / len(cal):.0%} [{lo:.0%},{hi:.0%}]" if cal else "-") + \
        ("" if len(cal) == len(conv) else f" ({len(conv) - len(cal)} converged not calibrated)")
    print(f"{'AP' if nv == 1 else 'biplane':<8} {rng:<14} {len(sub):>3} {np.mean(mt < 1.0):>11.0%} "
          f"{np.median(mt):>8.3f} mm {np.median([d['register_time_s'] for d in sub]):>6.2f} s "
          f"{np.mean([d['attempts'] for d in sub]):>8.2f} {nr:>5} {ff:>10.1%} {nw:>5} {fs:>10.1%} {cov}")


if __name__ == "__main__":
    main()
