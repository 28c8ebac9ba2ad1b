"""``register``: the rigid pose of a CT in the tracker frame from X-rays with known geometry.

Pipeline (docs/registration.md), one function per step of :func:`register_once`:
1. Views (:func:`_views_step`): each X-ray is log-converted, checked, cropped to where the target region projects
   at the initial pose (plus a margin) and block-averaged into a pyramid (coarse about 32 px, fine about 128 px
   along the long side); the volume is prepared once (mask / label subset for one vertebra) and, per level,
   pooled to the pyramid level whose voxels match the pixel footprint at the target (:func:`_level`).
2. Global stage (:func:`_global_stage`, coarsest level): CMA-ES over the pose parameters, one batched render per
   generation.
3. Local stages (:func:`_local_stage`, coarse to fine): Levenberg-Marquardt (Gauss-Newton with damping) on the
   metric's residual with central-difference Jacobians, each stencil one batched render; L-BFGS for mutual
   information.
4. Depth refinement (:func:`_depth_refinement`, one view only): a 1-D search along the beam one level finer.
5. Covariance (:func:`_covariance_step`): from the Gauss-Newton Hessian, scaled by the residual autocorrelation.
6. Verdict (:func:`_verdict`): NCC per view, similarity, the residual's structure, bounds, and (one view) the
   depth flag; the covariance calibrated (:data:`COVARIANCE_SCALE`) where that applies.

DRRs are rendered with ``method="fast"``: the exact radiological path summed in voxel-column runs, the same line
integrals as the ``"exact"`` Siddon renderer the simulated X-rays use (they agree to float32 rounding), not an
independent (e.g. Joseph-interpolated) model. Pose update: left perturbation in the tracker frame about the
target centre (see ``_pose``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from carmnav.ct import Volume
from carmnav.drr import MAX_LEVEL, DRRVolume, prepare, render
from carmnav.drr._ncc import ncc_batch
from carmnav.errors import GeometryError, InputError
from carmnav.geometry import apply, check_rigid
from carmnav.registration._covariance import residual_autocorrelation_factor
from carmnav.registration._metrics import Metric, get_metric
from carmnav.registration._optimise import cma_es, fd_jacobian, lbfgs, levenberg_marquardt
from carmnav.registration._pose import cov_about_origin, offset_params, perturb_batch
from carmnav.registration._views import as_views, crop_view, quantisation, view_level

__all__ = ["Result", "RegistrationSettings", "register", "register_once", "target_points", "prepared_volume",
           "SIMILARITY_THRESHOLD_GC", "DEPTH_STD_MAX_MM", "AT_BOUND_FRACTION", "NCC_THRESHOLD",
           "NCC_THRESHOLD_MASKED", "STRUCTURE_MAX", "COVARIANCE_SCALE", "COVARIANCE_STRUCTURE_MAX"]

# --- thresholds (issue 10 re-validates them on held-out cases) --------------------------------------------------
SIMILARITY_THRESHOLD_GC = 0.83
"""Default ``similarity_threshold`` of the verdict for gradient correlation without a mask. Chosen by
benchmarks/registration_verdict.py (at commit 766029c plus this change) on its tuning seeds 101 (20 cases per view
count, starts within 30 mm / 15 deg) and 102 (8 cases, starts within 60 mm / 25 deg): physics X-rays of the
phantom's L3 (256^2 at 1.2 mm) registered on a different planning CT (1.3x voxels, 15 HU noise), single runs. There
right poses (mTRE <= 2 mm) ended at GC 0.921-0.958 and wrong ones at 0.19-0.74; 0.83 is the middle of the range
that separates them. Validated on the disjoint seeds 201 and 202 (benchmarks/README_registration.md). Not a
universal value: on the 2 mm phantom at 128^2 / 2.4 mm right poses end at GC about 0.80."""

DEPTH_STD_MAX_MM = 0.2
"""Default ``depth_std_max_mm``: one view's depth along the beam is flagged unreliable above this 1-sigma (mm).
Chosen at commit d0ae94b on 5 of the 50 chest-CT benchmark cases (one AP view, 512^2 detector at 0.6 mm, source
600 mm from the target): good results had a depth std of 0.05-0.09 mm, the wrong optimum (case 8) 0.37 mm. Tuned,
not validated; the std it is compared with comes from the uncalibrated covariance (``Result.covariance_calibrated``
is False)."""

AT_BOUND_FRACTION = 0.8
"""A result whose offset from the initial pose exceeds this fraction of the search box (``max_translation_mm``,
``max_rotation_deg``) in some component is reported as at a bound (not converged). Set at commit 8901e00 with the
phantom test ``test_pose_at_bound_is_reported`` (a 6 mm in-plane pull against a 3 mm box); no benchmark case ends
near the default 60 mm / 30 deg box, so the value is a choice, not a measurement."""

STRUCTURE_MAX = None
"""Default ``structure_max`` of the verdict (gradient correlation without a mask): None, no limit on the final
residual's autocorrelation sum F (``Result.verdict_stats["structure"]``; 1 for a white residual); a number given as
``structure_max`` makes a larger F a failure. Chosen by benchmarks/registration_verdict.py on the tuning seeds 101
and 102 (at commit 766029c plus that change: 56 cases; right poses F 3.4-5.2 one view and 13.1-14.9 biplane, wrong
ones 1.7-91), where the F test decided no tuning case (every wrong pose was already below
:data:`SIMILARITY_THRESHOLD_GC`; 27, the middle of that tied range, was the value until commit e2ea3c4), and
validated at commit e2ea3c4 on the held-out seeds 201 and 202 with no limit: the same verdict on all 66 phantom
cases (0 of 50 right poses called failures, 0 of 16 wrong ones converged). On the chest CT (``--scene chest``, 6
cases per view count of seed 201) right poses have F 10-56: with 27 half of the one-view and all of the biplane
ones were called failures, so the test only ever failed right poses there."""

COVARIANCE_SCALE = {1: 60.5, 2: 3.13}
"""Calibration of the covariance per number of views: the factor on the noise-model covariance (Gauss-Newton times
F) whose 95 % ellipsoid of the target-centre translation held on 95 % of the right, passing tuning cases of
benchmarks/registration_verdict.py (tuning seeds 101 and 102, the cases of :data:`SIMILARITY_THRESHOLD_GC`): the
95th percentile of the squared Mahalanobis distance over the chi-square(3) quantile 7.81. One view: 60.5 (std x
7.8) from 37 cases (``--views 1 --tune-n 40 16`` at commit ddbeee9): from the 19 cases of ``--tune-n 20 8`` the
95th percentile gave 47.0, whose ellipsoid covered only 25 of 29 cases of validation seeds 201 and 202, so the
tuning sample was doubled and the new factor judged on fresh seeds 203 and 204 (30 of 31). It is large because the
single view's error is a systematic depth offset (-0.5 to -1.5 mm on the tuning cases) that the noise model does
not contain. Biplane: 3.13 (std x 1.77) from 16 cases (``--tune-n 20 8`` at commit 36cc999). 53.5 and 3.01 at
commit 766029c, before the depth profile's and the structure test's changes. Applied only where it was calibrated
(:func:`_covariance_scale`, with :data:`COVARIANCE_STRUCTURE_MAX`)."""

COVARIANCE_STRUCTURE_MAX = {1: 7.9, 2: 22.4}
"""The calibration's domain: 1.5 x the largest residual structure (``Result.verdict_stats["structure"]``, the sum
of the final residual's autocorrelation coefficients at the verdict's level, as for :data:`STRUCTURE_MAX`) of the
cases :data:`COVARIANCE_SCALE` was computed from (5.25 for one view, 14.9 for biplane; the same tuning run of
benchmarks/registration_verdict.py, seeds 101 and 102, which prints them). A run whose residual is more structured
than that (other anatomy, another detector, a planning CT further from the patient) is not called calibrated: on
the chest CT (structure 9.8-34 one view, 31-56 biplane) the phantom's factors covered none of the errors
(benchmarks/README_registration.md). The 1.5 leaves room for the spread between cases of one scene; it was set
knowing the chest CT's range from the previous validation."""

COVARIANCE_SCALE_STRUCTURED = {1: 417.0, 2: 40.8}
"""The second tier of the calibration: the factor for runs whose final residual is more structured than
:data:`COVARIANCE_STRUCTURE_MAX` and at most :data:`COVARIANCE_STRUCTURE_MAX_STRUCTURED`, computed as
:data:`COVARIANCE_SCALE` is but on the chest CT (T12 + L1; benchmarks/registration_verdict.py ``--scene chest``,
tuning seeds 101 and 102, restarts 0, the verdict's thresholds as in the code, at commit 836fe26): one view 417 (std
x 20.4) from the 20 right passing cases of ``--views 1 --tune-n 40 16``, biplane 40.8 (std x 6.4) from the 24 of
``--tune-n 20 8``. Large because on that scene the error is a systematic offset (one view's depth along the beam;
biplane a few tenths of a millimetre) far beyond the noise model (median squared distance 1720 and 282 against
the chi-square(3) median 2.37)."""

COVARIANCE_STRUCTURE_MAX_STRUCTURED = {1: 58.4, 2: 91.0}
"""The second tier's domain: 1.5 x the largest residual structure of the cases
:data:`COVARIANCE_SCALE_STRUCTURED` was computed from (38.9 one view, 60.7 biplane; the same tuning runs of
benchmarks/registration_verdict.py, seeds 101 and 102, which print them). Above it no calibration is claimed."""

NCC_THRESHOLD = 0.9
"""Default ``ncc_threshold`` (every view's final NCC must reach it) without a mask."""

NCC_THRESHOLD_MASKED = 0.7
"""Default ``ncc_threshold`` with a mask: a DRR of one vertebra cannot explain the whole X-ray."""


@dataclass(frozen=True)
class RegistrationSettings:
    """The options of one registration run (:func:`register_once`); every field is also a keyword option there.

    metric : "gc" (gradient correlation, default: the most accurate on scatter-blurred simulated X-rays in our
        benchmark), "ncc" (the paper's correlation coefficient), "patch_ncc", "multiscale_ncc" or "mi"
        (optimised by L-BFGS instead of Gauss-Newton). The verdict always uses NCC.
    hu_threshold : HU below which voxels do not attenuate (air and noise out; -800 as Plastimatch).
    margin_mm : detector margin around the projected target box, mm at the detector.
    coarse_px, fine_px : long side of the coarsest and finest pyramid images, pixels.
    global_search : run CMA-ES on the coarsest level first (capture range); ``global_sigma_mm`` its initial step
        (displacement at the target radius), ``global_generations`` its length (16 poses each).
    max_translation_mm, max_rotation_deg : bounds on the offset from the initial pose (a result beyond
        :data:`AT_BOUND_FRACTION` of them is not converged).
    max_iterations : Levenberg-Marquardt iterations per round (L-BFGS: twice as many).
    ncc_threshold : the verdict: every view's final NCC must reach it. None: :data:`NCC_THRESHOLD`, or
        :data:`NCC_THRESHOLD_MASKED` with a mask.
    similarity_threshold : the verdict on the optimised metric (mean over views). None:
        :data:`SIMILARITY_THRESHOLD_GC` for "gc" without a mask, else no threshold.
    structure_max : the verdict on the final residual's structure (its autocorrelation sum F at the verdict's
        level, 1 for white noise): above it the pose is not converged. None: :data:`STRUCTURE_MAX` for "gc"
        without a mask, else no threshold.
    scatter : model a smooth scatter field per view (``exp(-xray) ~ g (exp(-drr) + S)``), fitted before and after
        each local stage; ``scatter_sigma_mm`` its smoothing at coarse levels, ``scatter_sigma_fine_mm`` at the
        finest (detector mm; 0: no narrow round). ``refine_max_mm``: the narrow round is undone if it moves a
        corner of the target box by more than this.
    depth_search_mm : one view only: after the last level, a 1-D cost profile along the beam over +-this (mm), one
        pyramid level finer, then ``depth_refine_iterations`` Levenberg-Marquardt iterations (6-DOF) at that level
        (0: off). ``depth_std_max_mm``: the threshold of ``Result.depth_reliable`` (:data:`DEPTH_STD_MAX_MM`).
    depth_margin_mm : the detector margin of the depth refinement's window about the target at the refined pose,
        mm (None: the crop of ``margin_mm`` made at the initial pose).
    depth_profile_finer : the coarse depth profile one level finer too, as the rest of the depth refinement (False:
        at the finest Levenberg-Marquardt level, a quarter of the pixels and a coarser volume level).
    depth_render_method : the DRR method of one view's depth refinement (:func:`carmnav.drr.render`): "fast" (the
        exact path through box voxels, as every other stage) or "joseph" (the integral of the trilinearly
        interpolated volume). On a planning CT on another grid, "joseph" makes the depth depend three times less on
        where that grid lies (sd over eight grid shifts 0.18 against 0.57 mm) but biases it by +0.4 to +0.7 mm;
        neither brings one view under 1 mm on every grid (benchmarks/registration_depth_grid.py,
        docs/registration.md "One view's depth and the planning CT's grid").
    depth_profile_step_mm : the step of that coarse depth profile, mm (the fine one is +-1.5 mm in 0.25 mm steps
        about its best point, so any step up to 1.5 mm finds the same minimum).
    tol_px, coarse_tol_px : Levenberg-Marquardt stops when a step moves less than this (pixels at the target of
        that level) at the finest level, and at the coarser levels (where the next level refines anyway).
    coarse_scatter_rounds, fine_scatter_rounds : (scatter fit, optimisation) rounds with the wide field at the
        coarser levels and at the finest (before its narrow round).
    capture_starts : when :func:`register`'s first run fails its verdict, up to this many runs from the candidate
        starts of :func:`carmnav.registration._capture.start_candidates` (the target's DRR searched over the X-rays'
        shifts and five turns; one vertebra off, the usual wrong optimum, is a shift), before the other restarts;
        0: none.
    restart_on_structure : :func:`register` restarts also when the verdict fails on the residual's structure alone
        (similarity, NCC and bounds passing). Off by default: on every benchmark case such a pose was right
        (docs/registration.md, "Speed"), and a restart only found it again, at the cost of a whole run.
    forward_jacobian : the Jacobians of the Levenberg-Marquardt iterations by forward differences (6 renders per
        view, the residual at the point being known, instead of 13 for central ones) where no parameter is one
        view's depth: two or more views, and one view's coarse levels (depth held fixed there); one view's 6-DoF
        stages (finest level, depth refinement) keep central ones, since depth's long step (it shows only as
        magnification) makes a forward difference's O(h) error a depth bias. The Jacobian the covariance takes is
        central either way (docs/registration.md, "Speed").
    reuse_jacobian_at_tol : when a Levenberg-Marquardt run ends on an accepted step below the tolerance, the
        covariance takes the central Jacobian that step was computed with (at a point less than ``tol_px`` pixels
        away) instead of rendering a new one there (13 renders per view); the pose is the same either way.
    reuse_round_jacobian : a second scatter round with the same wide field starts its Levenberg-Marquardt run from
        the previous round's Jacobian at that point instead of 13 new renders per view (a new one is made at its
        first rejected step; the covariance never takes it).
    narrow_before_depth : one view with the depth refinement: run the finest level's narrow scatter round before it
        (default). False skips it (the depth refinement fits its own narrow field one level finer): fewer renders,
        but on the chest CT the depth refinement then ended up to 0.1 mm worse (docs/registration.md, "Speed").
    stop_on_small_rejected : Levenberg-Marquardt also stops when no damped step lowers the cost and the least
        damped one is below the tolerance (instead of trying three more, shorter, batches).
    seed : CMA-ES seed (the result is deterministic for a given seed).
    """

    metric: str | Metric = "gc"
    hu_threshold: float | None = -800.0
    margin_mm: float = 60.0
    coarse_px: int = 32
    fine_px: int = 128
    global_search: bool = True
    global_sigma_mm: float = 6.0
    global_generations: int = 10
    max_translation_mm: float = 60.0
    max_rotation_deg: float = 30.0
    max_iterations: int = 15
    ncc_threshold: float | None = None
    similarity_threshold: float | None = None
    structure_max: float | None = None
    scatter: bool = True
    scatter_sigma_mm: float = 30.0
    scatter_sigma_fine_mm: float = 5.0
    refine_max_mm: float = 3.0
    depth_search_mm: float = 6.0
    depth_std_max_mm: float = DEPTH_STD_MAX_MM
    depth_refine_iterations: int = 6
    depth_profile_step_mm: float = 1.0
    depth_margin_mm: float | None = None
    tol_px: float = 0.05
    coarse_tol_px: float = 0.05
    coarse_scatter_rounds: int = 2
    fine_scatter_rounds: int = 2
    restart_on_structure: bool = False
    capture_starts: int = 3
    forward_jacobian: bool = False
    stop_on_small_rejected: bool = True
    reuse_jacobian_at_tol: bool = True
    reuse_round_jacobian: bool = False
    narrow_before_depth: bool = True
    depth_profile_finer: bool = False
    depth_render_method: str = "fast"
    seed: int = 0


_SETTING_NAMES = frozenset(f.name for f in dataclasses.fields(RegistrationSettings))


def _settings(settings: RegistrationSettings | None, options: dict, caller: str) -> RegistrationSettings:
    """``settings`` (default: the defaults) with the keyword ``options`` replacing its fields."""
    if settings is not None and not isinstance(settings, RegistrationSettings):
        raise InputError(f"settings must be a RegistrationSettings, got {type(settings).__name__}")
    unknown = sorted(set(options) - _SETTING_NAMES)
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    base = settings if settings is not None else RegistrationSettings()
    out = dataclasses.replace(base, **options) if options else base
    if out.depth_render_method not in ("fast", "joseph"):
        raise InputError(f"depth_render_method must be 'fast' or 'joseph', got {out.depth_render_method!r}")
    return out


@dataclass(eq=False)
class Result:
    """Outcome of :func:`register`.

    tracker_from_ct : (4, 4) registered pose of the CT in the tracker frame.
    similarity : final value of the optimised metric (mean over views) at the finest level.
    metric : its name. ncc : (n_views,) NCC of each X-ray with its DRR at the finest level (the verdict's measure).
    converged : False when the final similarity is below ``similarity_threshold``, the final residual is
        structured (F above ``structure_max``), the final NCC of some view is below ``ncc_threshold``, the pose
        reached a bound, or the optimiser produced no finite value; ``message`` says which.
    iterations : Levenberg-Marquardt / L-BFGS iterations, all levels. time_s : wall time, s.
    trace : one dict per iteration (stage, level, iteration, cost, similarity).
    covariance : (6, 6) over [rotvec rad, translation mm] of a left perturbation in the tracker frame about the
        tracker origin: tracker_from_ct_true ~= expm(xi) @ tracker_from_ct, xi ~ N(0, covariance). From the
        Gauss-Newton Hessian scaled by the residual variance (pixels taken as independent: optimistic when
        pixel noise is correlated, pessimistic when the residual is mostly model mismatch).
    covariance_centre : the same about ``centre_tracker`` (the target centre, tracker frame, mm): rotation and
        translation decoupled there.
    covariance_calibrated : True when a calibration holds for this many views and the run is of the kind it was
        calibrated on (gradient correlation, scatter field, no mask, converged, one view's depth reliable) with a
        final residual inside one of its two domains: no more structured than the phantom's calibration cases
        (:data:`COVARIANCE_STRUCTURE_MAX`, factor :data:`COVARIANCE_SCALE`), or than the chest CT's
        (:data:`COVARIANCE_STRUCTURE_MAX_STRUCTURED`, factor :data:`COVARIANCE_SCALE_STRUCTURED`). The
        covariances are then the noise-model estimate times ``covariance_scale``, whose 95 % ellipsoid was checked
        on the validation seeds of benchmarks/registration_verdict.py for each scene. False otherwise
        (``covariance_scale`` 1: the noise-model estimate, not a confidence region). ``depth_std_mm`` is always
        from the noise-model estimate.
    verdict_stats : the verdict's statistics: ``similarity``, ``structure`` (F of the final residual at the
        verdict's level), ``ncc_min``, ``at_bound``, ``finite``, ``depth_reliable`` and the thresholds applied
        (benchmarks/registration_verdict.py tunes the thresholds on them).
    offset_from_initial : (6,) [rotvec rad, translation mm] about the initial target centre.
    covariance_factor : F, the sum of the final residual image's autocorrelation coefficients (lags <= 8 px); the
        covariances are the independent-pixel Gauss-Newton ones times F (N / F effective independent pixels).
    depth_std_mm : one view only: the 1-sigma along the beam through the target centre from ``covariance_centre``.
    depth_reliable : False (one view) when ``depth_std_mm`` exceeds ``depth_std_max_mm`` or the depth profile's
        minimum lies at the edge of its search; ``message`` then says so. Independent of ``converged``.
    depth_search : one view only: the depth profiles and the finer-level refinement (offsets mm, costs, levels).
    structure_only : the verdict failed on the residual's structure alone (every other test passed); such a run
        is not restarted unless ``restart_on_structure``.
    step_times_s : wall time per step of the kept run, s (``views``, ``level_<k>_setup``, ``global``,
        ``level_<k>_local``, ``depth``, ``covariance``, ``verdict``); ``attempt_times_s`` the time of each run.
    """

    tracker_from_ct: np.ndarray
    similarity: float
    metric: str
    ncc: np.ndarray
    converged: bool
    message: str
    iterations: int
    time_s: float
    trace: list = field(default_factory=list)
    covariance: np.ndarray | None = None
    covariance_centre: np.ndarray | None = None
    centre_tracker: np.ndarray | None = None
    initial_tracker_from_ct: np.ndarray | None = None
    offset_from_initial: np.ndarray | None = None
    levels: list = field(default_factory=list)
    low_similarity: bool = False
    structure_only: bool = False
    attempts: int = 1
    covariance_factor: float = 1.0
    depth_std_mm: float | None = None
    depth_reliable: bool = True
    depth_search: dict | None = None
    covariance_calibrated: bool = False
    covariance_scale: float = 1.0
    verdict_stats: dict = field(default_factory=dict)
    step_times_s: dict = field(default_factory=dict)
    attempt_times_s: list = field(default_factory=list)

    def to_json(self) -> dict:
        """JSON-able summary (matrices as nested lists)."""
        return {
            "tracker_from_ct": self.tracker_from_ct.tolist(),
            "similarity": self.similarity,
            "metric": self.metric,
            "ncc": [float(v) for v in self.ncc],
            "converged": bool(self.converged),
            "message": self.message,
            "iterations": self.iterations,
            "time_s": self.time_s,
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "covariance_centre": None if self.covariance_centre is None else self.covariance_centre.tolist(),
            "covariance_parameters": "[rotvec_x, rotvec_y, rotvec_z (rad), t_x, t_y, t_z (mm)], left perturbation "
                                     "in the tracker frame (covariance: about the tracker origin; "
                                     "covariance_centre: about centre_tracker_mm)",
            "covariance_calibrated": bool(self.covariance_calibrated),
            "covariance_scale": float(self.covariance_scale),
            "verdict_stats": self.verdict_stats,
            "centre_tracker_mm": None if self.centre_tracker is None else self.centre_tracker.tolist(),
            "offset_from_initial": None if self.offset_from_initial is None else self.offset_from_initial.tolist(),
            "levels": self.levels,
            "attempts": self.attempts,
            "structure_only": bool(self.structure_only),
            "covariance_factor": self.covariance_factor,
            "depth_std_mm": self.depth_std_mm,
            "depth_reliable": bool(self.depth_reliable),
            "depth_search": self.depth_search,
            "step_times_s": self.step_times_s,
            "attempt_times_s": self.attempt_times_s,
            "trace": self.trace,
        }


def prepared_volume(volume, mask=None, labels=None, hu_threshold: float | None = -800.0) -> DRRVolume:
    """The :class:`DRRVolume` registration renders: ``volume`` itself when prepared, else
    ``carmnav.drr.prepare(volume, ..., cache=True)``, kept in the Volume's own cache under the options' values (a
    LabelMap by its content; a mask array is prepared again each call)."""
    if isinstance(volume, DRRVolume):
        return volume
    if not isinstance(volume, Volume):
        raise InputError(f"register() needs a carmnav.ct.Volume or a prepared DRRVolume, got {type(volume).__name__}")
    return prepare(volume, mask=mask, labels=labels, hu_threshold=hu_threshold, cache=True)


def _box_corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)


def target_points(dv: DRRVolume, roi=None) -> np.ndarray:
    """(N, 3) CT points (mm) of the target region: ``roi`` as a carmnav.ct.ROI (its box corners), an (N, 3) array,
    or None (the corners of the box of voxels that render: the whole prepared volume, or the mask)."""
    if roi is None:
        n = np.array(dv.shape) - 1
        c = _box_corners(np.zeros(3), n)
        return apply(dv.ct_from_voxel, c)
    if hasattr(roi, "bbox_min_ct"):
        return _box_corners(roi.bbox_min_ct, roi.bbox_max_ct)
    p = np.asarray(roi, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise InputError(f"roi must be a carmnav.ct.ROI or finite (N, 3) CT points in mm, got shape {p.shape}")
    return p


class _Stage:
    """One pyramid level: the views at that level, the volume level, and batched objectives."""

    def __init__(self, views, dv, vol_level, metric: Metric, ref, centre, radius, method: str = "fast"):
        self.views = views
        self.method = method
        self.vol = dv.at_level(vol_level)
        self.vol_level = vol_level
        self.metric = metric
        self.ref = ref
        self.centre = centre
        self.scale = np.r_[np.full(3, 1.0 / radius), np.ones(3)]  # x = s * scale
        self.renders = 0
        self.scatter = [None] * len(views)
        self._recent: list = []  # the last batches rendered: (s (B, 6), per view (B, rows, cols) line integrals)

    def fit_scatter(self, s: np.ndarray, sigma_mm: float = 30.0) -> list:
        """Per view, a smooth scatter field S (rows, cols), a fraction of the unattenuated reading, such that the
        X-ray reads ``exp(-image) ~ exp(-drr) + S`` at parameters s: S is the Gaussian blur (sigma in detector mm)
        of the intensity difference, clipped at 0. DRRs are then compared as ``-log(exp(-drr) + S)``."""
        from scipy.ndimage import gaussian_filter

        self.scatter = [None] * len(self.views)
        for j, (v, d) in enumerate(zip(self.views, self.drrs(s), strict=True)):
            sig = sigma_mm / np.array(v.projector.pixel_spacing_mm)
            m = v.mask.astype(np.float64)
            w = np.maximum(gaussian_filter(m, sig, mode="nearest"), 1e-6)

            def smooth(a, sig=sig, m=m, w=w):
                return gaussian_filter(a * m, sig, mode="nearest") / w

            x = np.exp(-v.image)
            p = np.exp(-d[0].astype(np.float64))
            # Gain from the high-pass parts (scatter is smooth), then the smooth remainder is the scatter.
            hx, hp = (x - smooth(x)) * m, (p - smooth(p)) * m
            g = float((hx * hp).sum() / max((hp * hp).sum(), 1e-30))
            if not g > 0:
                continue
            self.scatter[j] = np.maximum(smooth(x - g * p) / g, -0.5 * float(p.min()))
        return self.scatter

    def poses(self, s: np.ndarray) -> np.ndarray:
        return perturb_batch(self.ref, np.atleast_2d(s) * self.scale, self.centre)

    def drrs(self, s: np.ndarray) -> list[np.ndarray]:
        """Per view, the (B, rows, cols) DRRs at parameters s (B, 6) through the scatter field. ``method="fast"``
        (the default) is the exact path in column runs (the simulator's line integrals, to rounding), not an
        interpolating one."""
        out = self._render(np.atleast_2d(np.asarray(s, dtype=float)))
        res = []
        for d, q in zip(out, self.scatter, strict=True):
            if q is None:
                res.append(d)
            else:
                e = np.exp(-d.astype(np.float64))
                res.append(-np.log(np.maximum(e + q[None], 0.5 * e)))
        return res

    def _render(self, s: np.ndarray) -> list[np.ndarray]:
        """Per view, the (B, rows, cols) line integrals at parameters s (B, 6). A single pose rendered in one of the
        last two batches (the accepted step, a Jacobian's centre) is taken from it: the renderer is deterministic,
        so the image is the same, without the render."""
        if len(s) == 1:
            for s_b, out_b in self._recent:
                hit = np.flatnonzero(np.all(s_b == s[0], axis=1))
                if hit.size:
                    return [o[hit[0]:hit[0] + 1] for o in out_b]
        poses = self.poses(s)
        self.renders += len(poses) * len(self.views)
        out = [render(self.vol, poses, v.projector, method=self.method) for v in self.views]
        self._recent = [*self._recent[-1:], (s.copy(), out)]
        return out

    def residual(self, s: np.ndarray) -> np.ndarray:
        w = 1.0 / np.sqrt(len(self.views))
        return np.concatenate([self.metric.residual(v.image, d, v.mask) * w
                               for v, d in zip(self.views, self.drrs(s), strict=True)], axis=1)

    def cost(self, s: np.ndarray) -> np.ndarray:
        """(B,) cost to minimise: mean over views of 1 - metric (or -MI)."""
        vals = np.mean([np.atleast_1d(self.metric.value(v.image, d, v.mask))
                        for v, d in zip(self.views, self.drrs(s), strict=True)], axis=0)
        return 1.0 - vals if self.metric.has_residual else -vals

    def sensitivity(self, p_ct: np.ndarray) -> np.ndarray:
        """(6,) RMS displacement (pixels of this level) of the target points per unit of each scaled parameter,
        the largest over the views (no rendering: projections only)."""
        e = np.eye(6)
        poses = self.poses(np.concatenate([e, -e]))
        out = np.zeros(6)
        for v in self.views:
            uv = np.stack([v.projector.project(apply(t, p_ct)) for t in poses])
            d = (uv[:6] - uv[6:]) / 2.0
            out = np.maximum(out, np.sqrt(np.nanmean((d * d).sum(axis=2), axis=1)))
        return out

    def ncc(self, s: np.ndarray) -> np.ndarray:
        """(n_views,) NCC of each view with its DRR at parameters s (6,): :func:`carmnav.drr.ncc`'s batched form."""
        return np.array([ncc_batch(v.image, d[:1], v.mask)[0] for v, d in zip(self.views, self.drrs(s), strict=True)])


def _levels(size_px: int, coarse_px: int, fine_px: int) -> tuple[int, int]:
    """(coarsest, finest) pyramid level for a crop of ``size_px`` along its long side."""
    fine = 0
    while size_px / 2 ** fine > fine_px and fine < MAX_LEVEL:
        fine += 1
    coarse = fine
    while size_px / 2 ** (coarse + 1) >= coarse_px and coarse < MAX_LEVEL:
        coarse += 1
    return coarse, fine


def register(volume, xrays, initial_tracker_from_ct=None, *, restarts: int = 2, roi=None, mask=None, labels=None,
             settings: RegistrationSettings | None = None, **options) -> Result:
    """Register ``volume`` to ``xrays``: the tracker_from_ct that maximises the similarity of X-rays and DRRs.

    One run of the pipeline (see :func:`register_once` for the arguments and :class:`RegistrationSettings` for
    every option, given as ``settings=`` or keyword options); when its verdict fails on the similarity or the NCC
    (or, with ``restart_on_structure``, on the residual's structure alone) or (one view) its depth is flagged
    unreliable, up to ``capture_starts`` runs from the candidate starts of a search of the target's image over
    shifts and turns (:mod:`carmnav.registration._capture`), then one run without the global stage (local descent
    from the start), then up to ``restarts`` more runs with another CMA-ES seed and a 1.5x wider global step, until
    one passes; the best by similarity is kept
    (``Result.attempts`` counts the runs, ``Result.attempt_times_s`` their times; ``time_s`` is the total).
    """
    t0 = time.perf_counter()
    s = _settings(settings, options, "register")

    times: list = []

    def once(run_settings, start=initial_tracker_from_ct):
        r = register_once(volume, xrays, start, roi=roi, mask=mask, labels=labels, settings=run_settings)
        times.append(r.time_s)
        return r

    def poor(r):
        # A failure on the residual's structure alone (similarity, NCC and bounds passing) is not restarted unless
        # asked: on every measured case such a pose was right (docs/registration.md, Speed), and a restart ends
        # there again at the cost of a whole run.
        if r.structure_only and not s.restart_on_structure:
            return not r.depth_reliable
        return r.low_similarity or not r.depth_reliable

    best = once(s)
    attempts = 1
    if poor(best) and restarts > 0 and s.capture_starts > 0:
        # Starts from a search of the target's image over shifts and turns (the wider capture range): a wrong first
        # run is usually one vertebra off or turned, which no local restart leaves.
        starts, inside_box = _capture_starts(volume, xrays, initial_tracker_from_ct, roi, mask, labels, s)
        for start in starts:
            res = once(s, start)
            attempts += 1
            # a run from a candidate start has its own search box: its result must lie in the one asked for
            if inside_box(res.tracker_from_ct) and res.similarity > best.similarity:
                best = res
            if not poor(best):
                break
    if poor(best) and restarts > 0 and s.global_search:
        # First a local-only run: from a start that is already close the global stage can jump to a wrong optimum.
        res = once(dataclasses.replace(s, global_search=False))
        attempts += 1
        if res.similarity > best.similarity:
            best = res
    k = 1
    while poor(best) and k <= restarts and s.global_search:
        res = once(dataclasses.replace(s, seed=s.seed + k, global_sigma_mm=s.global_sigma_mm * 1.5 ** k))
        attempts += 1
        k += 1
        if res.similarity > best.similarity:
            best = res
    best.attempts = attempts
    best.attempt_times_s = times
    best.time_s = time.perf_counter() - t0
    return best


def _capture_starts(volume, xrays, initial_tracker_from_ct, roi, mask, labels, s: RegistrationSettings):
    """The candidate starts (tracker_from_ct) of :func:`carmnav.registration._capture.start_candidates` about the
    initial pose, searched within :data:`AT_BOUND_FRACTION` of the search box (``max_translation_mm``, and turns
    up to ``max_rotation_deg``), and a test of whether a pose lies there (the bound :func:`register_once` applies,
    about the initial pose). Returns (starts, inside_box)."""
    from carmnav.registration._capture import TURNS_RAD, start_candidates

    pb = _views_step(volume, xrays, initial_tracker_from_ct, roi, mask, labels, s)  # the views, volume and target
    scale = np.r_[np.full(3, 1.0 / pb.radius), np.ones(3)]  # the stages' scaled parameters (see _Stage)

    def inside_box(pose) -> bool:
        return not pb.at_bound(pose, scale)

    max_turn = AT_BOUND_FRACTION * np.deg2rad(s.max_rotation_deg)
    cands = start_candidates(pb.dv, [(v.image, v.projector) for v in pb.views], pb.init, pb.box_ct,
                             n=int(s.capture_starts), max_translation_mm=AT_BOUND_FRACTION * s.max_translation_mm,
                             turns_rad=tuple(t for t in TURNS_RAD if abs(t) <= max_turn))
    return [c for c, _ in cands], inside_box


def register_once(volume, xrays, initial_tracker_from_ct=None, *, roi=None, mask=None, labels=None,
                  settings: RegistrationSettings | None = None, **options) -> Result:
    """One registration run: the tracker_from_ct that maximises the similarity of X-rays and DRRs.

    volume : :class:`carmnav.ct.Volume` (HU) or a prepared :class:`carmnav.drr.DRRVolume` (reuse one across calls).
    xrays : one X-ray or a sequence (biplane: two; any number works): :class:`carmnav.io.XRay` (log-converted
        if stored as intensity), or tuples (image, projector[, mask]) with image (rows, cols) line integrals,
        projector a posed :class:`carmnav.geometry.Projector` (its ``tracker_from_source``), mask (rows, cols)
        bool, False for collimated / overlaid pixels.
    initial_tracker_from_ct : (4, 4) starting pose (default identity).
    roi : target region: a :class:`carmnav.ct.ROI` (e.g. ``roi(labels, "vertebrae_L1")``) or (N, 3) CT points, mm.
        Sets the rotation centre, the detector crop and the parameter scaling. Default: the rendered volume's box.
    mask, labels : restrict the rendered volume (as :func:`carmnav.drr.prepare`): a LabelMap and label names, e.g.
        to register one vertebra; the ROI then defaults to the labelled voxels.
    settings : a :class:`RegistrationSettings`; keyword ``options`` (its field names: ``metric="ncc"``,
        ``global_search=False``, ...) replace its fields.

    The steps, each a function of this module: views and volume (:func:`_views_step`), per pyramid level
    (:func:`_level`) the global stage on the coarsest (:func:`_global_stage`) and the local stage
    (:func:`_local_stage`), the depth refinement of one view (:func:`_depth_refinement`), the covariance
    (:func:`_covariance_step`) and the verdict (:func:`_verdict`).
    """
    t0 = time.perf_counter()
    clock = _StepClock()
    s = _settings(settings, options, "register_once")
    pb = _views_step(volume, xrays, initial_tracker_from_ct, roi, mask, labels, s)
    clock.lap("views")
    trace: list = []
    levels_info: list = []
    pose = pb.init.copy()
    iterations = 0
    out = None
    for k in range(pb.n_stages):
        lvl = _level(pb, k, pose)
        clock.lap(f"level_{k}_setup")
        if k == 0 and s.global_search:
            z = _global_stage(pb, lvl, trace)
            clock.lap("global")
        else:
            z = lvl.zero
        out = _local_stage(pb, lvl, z, trace)
        clock.lap(f"level_{k}_local")
        pose = out.pose
        iterations += out.iterations
        levels_info.append(out.info)
    final = _Final(out.stage, out.s, out.cost, out.last, out.at_bound, None)
    if len(pb.views) == 1 and s.depth_search_mm > 0:
        pose, final = _depth_refinement(pb, pose, final, lvl.h)
        clock.lap("depth")
    ncc_views = final.stage.ncc(final.s)
    sim = float(1.0 - final.cost) if pb.metric.has_residual else float(-final.cost)
    cov_c, cov_o, cov_factor = _covariance_step(pb, pose, final, lvl.h)
    clock.lap("covariance")
    structure = _structure(pb, final)
    v = _verdict(pb, pose, sim, ncc_views, final.at_bound, cov_c, final.depth, structure)
    clock.lap("verdict")
    scale = _covariance_scale(pb, v, mask, structure)
    if scale is not None and cov_c is not None:
        cov_c, cov_o = cov_c * scale, cov_o * scale
    stats = {"similarity": sim, "structure": structure, "ncc_min": float(np.min(ncc_views)),
             "at_bound": bool(final.at_bound), "finite": bool(np.all(np.isfinite(pose)) and np.isfinite(sim)),
             "depth_reliable": bool(v.depth_reliable), "similarity_threshold": pb.similarity_threshold,
             "structure_max": pb.structure_max, "ncc_threshold": pb.ncc_threshold}
    return Result(
        tracker_from_ct=pose,
        similarity=sim,
        metric=pb.metric.name,
        ncc=ncc_views,
        converged=v.converged,
        message=v.message,
        iterations=iterations,
        time_s=time.perf_counter() - t0,
        trace=trace,
        covariance=cov_o,
        covariance_centre=cov_c,
        centre_tracker=final.stage.centre,
        initial_tracker_from_ct=pb.init,
        offset_from_initial=offset_params(pose, pb.init, pb.centre_at(pb.init)),
        levels=levels_info,
        low_similarity=v.low_similarity,
        structure_only=v.structure_only,
        covariance_factor=cov_factor,
        depth_std_mm=v.depth_std_mm,
        depth_reliable=v.depth_reliable,
        depth_search=final.depth,
        covariance_calibrated=scale is not None and cov_c is not None,
        covariance_scale=1.0 if scale is None else float(scale),
        verdict_stats=stats,
        step_times_s=clock.times,
    )


class _StepClock:
    """Wall time per step of one run (s), for ``Result.step_times_s`` (the profile of docs/registration.md)."""

    def __init__(self):
        self.times: dict = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        t = time.perf_counter()
        self.times[name] = self.times.get(name, 0.0) + t - self._t
        self._t = t


# --- step 1: views, volume and the problem every step shares ----------------------------------------------------
@dataclass(eq=False)
class _Problem:
    """What the steps share: the settings with the verdict's thresholds resolved, the checked views and their crops
    (pyramid-aligned), per view the (coarsest, finest) pyramid level, the prepared volume, the metric, the initial
    pose, the target (centre and box corners in the CT frame, mm; RMS radius, mm) and the search box (scaled
    parameters, about the initial pose)."""

    settings: RegistrationSettings
    ncc_threshold: float
    similarity_threshold: float | None
    structure_max: float | None
    views: list
    crops: list
    pyramid: list
    n_stages: int
    dv: DRRVolume
    metric: Metric
    init: np.ndarray
    centre_ct: np.ndarray
    radius: float
    box_ct: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def centre_at(self, pose: np.ndarray) -> np.ndarray:
        """(3,) the target centre in the tracker frame at ``pose`` (tracker_from_ct), mm."""
        return apply(pose, self.centre_ct[None])[0]

    def at_bound(self, pose: np.ndarray, scale: np.ndarray) -> bool:
        """Whether the offset of ``pose`` from the initial pose (about the initial target centre, scaled units)
        lies beyond :data:`AT_BOUND_FRACTION` of the search box's half-width in some component."""
        x_fin = offset_params(pose, self.init, self.centre_at(self.init)) / scale
        return bool(np.any(np.abs(x_fin) > AT_BOUND_FRACTION * self.upper))


def _views_step(volume, xrays, initial_tracker_from_ct, roi, mask, labels, s: RegistrationSettings) -> _Problem:
    """Check the views, prepare the volume, place the target, crop each view where the target projects at the
    initial pose and choose the pyramid (step 1)."""
    ncc_threshold = s.ncc_threshold
    if ncc_threshold is None:
        ncc_threshold = NCC_THRESHOLD if mask is None else NCC_THRESHOLD_MASKED
    metric = get_metric(s.metric)
    similarity_threshold = s.similarity_threshold
    if similarity_threshold is None and metric.name == "gc" and mask is None:
        similarity_threshold = SIMILARITY_THRESHOLD_GC
    structure_max = s.structure_max
    if structure_max is None and metric.name == "gc" and mask is None:
        structure_max = STRUCTURE_MAX
    views = as_views(xrays)
    init = np.eye(4) if initial_tracker_from_ct is None else check_rigid(
        np.asarray(initial_tracker_from_ct, dtype=float), "initial tracker_from_ct")
    dv = prepared_volume(volume, mask, labels, s.hu_threshold)
    # With a mask and no roi, the prepared (masked, cropped) volume's box is the labelled region.
    p_ct = target_points(dv, roi)
    centre_ct = p_ct.mean(axis=0)
    radius = float(max(10.0, np.sqrt(((p_ct - centre_ct) ** 2).sum(axis=1).mean())))
    box_ct = _box_corners(p_ct.min(axis=0), p_ct.max(axis=0))
    box_tr = apply(init, box_ct)
    crops0 = [crop_view(v, box_tr, s.margin_mm, 1) for v in views]
    pyramid = [_levels(max(c.shape), s.coarse_px, s.fine_px) for c in crops0]
    multiple = 2 ** max(c for c, _ in pyramid)
    crops = [crop_view(v, box_tr, s.margin_mm, multiple) for v in views]
    n_stages = max(c - f for c, f in pyramid) + 1
    bound_rot = np.deg2rad(s.max_rotation_deg) * radius
    lower = -np.r_[np.full(3, bound_rot), np.full(3, s.max_translation_mm)]
    return _Problem(s, ncc_threshold, similarity_threshold, structure_max, views, crops, pyramid, n_stages, dv,
                    metric, init, centre_ct, radius, box_ct, lower, -lower)


def _volume_level(dv: DRRVolume, px_mm: float) -> int:
    """The volume pyramid level whose voxels are about ``px_mm`` (a pixel's footprint at the target)."""
    return int(np.clip(np.floor(np.log2(max(px_mm / dv.spacing.min(), 1.0))), 0, MAX_LEVEL))


def _pixel_at_target(views, centre_tr: np.ndarray) -> float:
    """The smallest pixel footprint at the target centre (tracker frame) over the views, mm."""
    return min(v.projector.pixel_spacing_mm[0] / v.projector.magnification_at(centre_tr[None])[0] for v in views)


@dataclass(eq=False)
class _LevelSetup:
    """One pyramid level ready to optimise: the stage, the bounds about its reference, the finite-difference steps
    (scaled units), the search subspace ``basis`` (6, m) and ``lift`` (z in the subspace -> clipped parameters)."""

    k: int
    stage: _Stage
    detector_levels: list
    px: float
    lo: np.ndarray
    hi: np.ndarray
    h: np.ndarray
    basis: np.ndarray
    h_z: np.ndarray
    s_ref: np.ndarray
    scatter_sigma: float | None = None

    @property
    def zero(self) -> np.ndarray:
        return np.zeros(self.basis.shape[1])

    def lift(self, z) -> np.ndarray:
        return np.clip(self.s_ref + np.atleast_2d(z) @ self.basis.T, self.lo, self.hi)


def _level(pb: _Problem, k: int, pose: np.ndarray) -> _LevelSetup:
    """Pyramid stage ``k`` (0 = coarsest) about ``pose``: views and volume at that level, bounds, finite-difference
    steps, the first scatter fit and, for one view below the finest level, the subspace without depth."""
    s = pb.settings
    vls = [max(f, c - k) for c, f in pb.pyramid]
    sv = [view_level(cv, lvl) for cv, lvl in zip(pb.crops, vls, strict=True)]
    # Volume level: voxels about the size of a pixel's footprint at the target (finest view decides).
    centre_tr = pb.centre_at(pose)
    px = _pixel_at_target(sv, centre_tr)
    st = _Stage(sv, pb.dv, _volume_level(pb.dv, px), pb.metric, pose, centre_tr, pb.radius)
    # Bounds relative to the initial pose, expressed about this stage's reference.
    x_off = offset_params(pose, pb.init, pb.centre_at(pb.init)) / st.scale
    lo, hi = pb.lower - x_off, pb.upper - x_off
    if k == 0:
        d0 = st.drrs(np.zeros(6))
        for j, (v, d) in enumerate(zip(sv, d0, strict=True)):
            if not np.any(d[0][v.mask] > 1e-6):
                raise GeometryError(f"X-ray {j}: the detector sees none of the volume at the initial pose; check "
                                    "the X-ray geometry (tracker_from_source) and initial_tracker_from_ct")
    # Finite-difference steps: about half a pixel of target motion per parameter (a depth step is large in
    # a single view, where depth changes only the magnification), within [0.2 mm, 16 px at the target].
    sens = st.sensitivity(pb.box_ct)
    h = np.clip(0.5 / np.maximum(sens, 1e-9), 0.2, 16.0 * px)
    s_ref = np.zeros(6)
    scatter_sigma = None
    if s.scatter:
        scatter_sigma = 30.0
        st.fit_scatter(s_ref, sigma_mm=scatter_sigma)
    # A single view sees depth along its beam only as magnification: keep it fixed except at the finest
    # level, so that the flat direction cannot drift at coarse levels (or under the global search).
    if len(sv) == 1 and k < pb.n_stages - 1:
        b = np.r_[np.zeros(3), sv[0].projector.beam_direction]
        basis = np.linalg.svd(np.eye(6) - np.outer(b, b))[0][:, :5]
    else:
        basis = np.eye(6)
    h_z = np.abs(basis.T) @ h / np.maximum(np.abs(basis.T).sum(axis=1), 1e-12)
    return _LevelSetup(k, st, vls, px, lo, hi, h, basis, h_z, s_ref.copy(), scatter_sigma)


# --- step 2: global stage -----------------------------------------------------------------------------------------
def _global_stage(pb: _Problem, lvl: _LevelSetup, trace: list) -> np.ndarray:
    """CMA-ES on the coarsest level from the initial pose (the capture range): the best z of the subspace."""
    s = pb.settings
    inf = np.full(lvl.basis.shape[1], np.inf)
    z, _ = cma_es(lambda z: lvl.stage.cost(lvl.lift(z)), lvl.zero, sigma0=s.global_sigma_mm, lower=-inf,
                  upper=inf, generations=s.global_generations, rng=s.seed, trace=trace, label="cma-es")
    return z


# --- step 3: local stages -----------------------------------------------------------------------------------------
@dataclass(eq=False)
class _LevelOutcome:
    """A local stage's result: the pose and its parameters s about the stage's reference, the final cost, the last
    Levenberg-Marquardt (Jacobian, residual) (None for L-BFGS or a subspace), the at-bound flag, iterations, the
    ``Result.levels`` entry."""

    stage: _Stage
    pose: np.ndarray
    s: np.ndarray
    cost: float
    last: tuple | None
    at_bound: bool
    iterations: int
    info: dict


def _local_stage(pb: _Problem, lvl: _LevelSetup, z: np.ndarray, trace: list) -> _LevelOutcome:
    """Levenberg-Marquardt (L-BFGS for MI) at one level from z, alternating with the scatter field's fit.

    Alternate: scatter field at the current pose, then the pose for that field. The field is smoothed widely first
    (it must not absorb misregistration); at the finest level a last round with a narrow field removes the depth
    bias a wide one leaves for a single view (about 1.5 mm on the chest CT). That round is kept only if it moves
    the target box by less than ``refine_max_mm``; the verdict's cost is then judged with the wide field."""
    s, st, metric, k = pb.settings, lvl.stage, pb.metric, lvl.k
    m = lvl.basis.shape[1]
    inf = np.full(m, np.inf)
    stage_trace: list = []
    it = 0
    last = None
    finest = k == pb.n_stages - 1
    rounds = max(1, int(s.fine_scatter_rounds if finest else s.coarse_scatter_rounds))
    sigmas = [s.scatter_sigma_mm] * rounds if s.scatter else [None]
    # One view's depth refinement fits its own narrow field one level finer; the narrow round here still helps it.
    depth_follows = len(pb.views) == 1 and s.depth_search_mm > 0 and not s.narrow_before_depth
    narrow = bool(s.scatter and finest and s.scatter_sigma_fine_mm and not depth_follows)
    if narrow:
        sigmas.append(s.scatter_sigma_fine_mm)
    # The last (Jacobian, residual) is needed only where the covariance takes it: the finest level, unless one
    # view's depth refinement makes its own (then no Levenberg-Marquardt run here ends with a spare Jacobian).
    need_last = finest and not (len(pb.views) == 1 and s.depth_search_mm > 0)
    tol = (s.tol_px if finest else s.coarse_tol_px) * lvl.px
    for i, sig in enumerate(sigmas):
        z_before, last_before = z, last
        # A second round with the same (wide) field starts from the last round's Jacobian at this point (the field
        # refitted there changes it little); a new one is made at its first rejected step.
        jac0 = last[0] if (s.reuse_round_jacobian and i > 0 and sig == sigmas[i - 1] and last is not None
                           and last[0] is not None) else None
        if sig is not None and not (i == 0 and sig == lvl.scatter_sigma and not np.any(z)):  # _level fitted it
            st.fit_scatter(lvl.lift(z)[0], sigma_mm=sig)
        if metric.has_residual:
            z, c, n_it, last = levenberg_marquardt(lambda z: st.residual(lvl.lift(z)), z, h=lvl.h_z, lower=-inf,
                                                   upper=inf, max_iterations=s.max_iterations, tol=tol,
                                                   trace=stage_trace, final_jacobian=need_last,
                                                   forward=s.forward_jacobian and (len(pb.views) > 1 or m < 6),
                                                   stop_on_small_rejected=s.stop_on_small_rejected,
                                                   reuse_jacobian_at_tol=s.reuse_jacobian_at_tol, jac0=jac0)
        else:
            z, c, n_it = lbfgs(lambda z: st.cost(lvl.lift(z)), z, h=lvl.h_z, lower=-inf, upper=inf,
                               max_iterations=2 * s.max_iterations, trace=stage_trace)
            last = None
        it += n_it
        if narrow and i == len(sigmas) - 1:
            pa, pb_ = st.poses(np.concatenate([lvl.lift(z_before), lvl.lift(z)]))
            moved = np.linalg.norm(apply(pa, pb.box_ct) - apply(pb_, pb.box_ct), axis=1).max()
            if moved > s.refine_max_mm:
                z, last = z_before, last_before
    if narrow:
        # The verdict is judged with the wide field: a narrow one also explains part of a misregistration.
        st.fit_scatter(lvl.lift(z)[0], sigma_mm=s.scatter_sigma_mm)
        c = float(st.cost(lvl.lift(z))[0])
    if m < 6:
        last = None
    s_fin = lvl.lift(z)[0]
    trace.extend(stage_trace)
    for t in trace:
        t.setdefault("level", k)
        t["similarity"] = (1.0 - t["cost"]) if metric.has_residual else -t["cost"]
    pose = st.poses(s_fin)[0]
    info = {"stage": k, "detector_levels": lvl.detector_levels, "volume_level": st.vol_level,
            "scatter_mean": [None if q is None else float(q.mean()) for q in st.scatter],
            "image_px": [list(v.shape) for v in st.views], "pixel_at_target_mm": lvl.px,
            "iterations": it, "renders": st.renders, "cost": c}
    return _LevelOutcome(st, pose, s_fin, c, last, pb.at_bound(pose, st.scale), it, info)


# --- step 4: depth refinement (one view) --------------------------------------------------------------------------
@dataclass(eq=False)
class _Final:
    """The estimate the verdict and the covariance judge: its stage and parameters there, cost, last (Jacobian,
    residual) or None, at-bound flag, and (one view) the depth search's record."""

    stage: _Stage
    s: np.ndarray
    cost: float
    last: tuple | None
    at_bound: bool
    depth: dict | None


def _depth_refinement(pb: _Problem, pose: np.ndarray, final: _Final, h: np.ndarray) -> tuple[np.ndarray, _Final]:
    """Single view: depth along the beam is the flat direction. Search it in 1-D one pyramid level finer
    (magnification shows in twice as many pixels), then judge the result again at the finest LM level (its
    stage rebuilt about the refined pose, the wide scatter field, the Jacobian by central differences)."""
    s, metric = pb.settings, pb.metric
    vls = [max(0, f - 1) for _, f in pb.pyramid]
    crops = pb.crops
    if s.depth_margin_mm is not None:  # a tighter window about the target at the current pose
        box_tr = apply(pose, pb.box_ct)
        crops = [crop_view(v, box_tr, s.depth_margin_mm, 2 ** max(f for _, f in pb.pyramid)) for v in pb.views]
    pose, depth = _depth_search(crops, vls, pb.dv, metric, pose, pb.centre_ct, pb.radius,
                                s.scatter_sigma_fine_mm if s.scatter else None, s.depth_search_mm,
                                np.maximum(0.5 * h, 0.1), s.depth_refine_iterations, s.depth_profile_step_mm,
                                lm_options={"stop_on_small_rejected": s.stop_on_small_rejected,
                                            "reuse_jacobian_at_tol": s.reuse_jacobian_at_tol},
                                coarse_vls=None if s.depth_profile_finer else [f for _, f in pb.pyramid],
                                method=s.depth_render_method)
    st = _Stage(final.stage.views, pb.dv, final.stage.vol_level, metric, pose, pb.centre_at(pose), pb.radius)
    if s.scatter:
        st.fit_scatter(np.zeros(6), sigma_mm=s.scatter_sigma_mm)
    s0 = np.zeros(6)
    if metric.has_residual and "jac_r" in depth:  # the covariance uses the finer level's Jacobian: r is enough
        r = st.residual(s0[None])[0]
        c, last = 0.5 * float(r @ r), (None, r)
    elif metric.has_residual:
        r, jac = fd_jacobian(st.residual, s0, h)
        c, last = 0.5 * float(r @ r), (jac, r)
    else:
        c, last = float(st.cost(s0[None])[0]), None
    return pose, _Final(st, s0, c, last, pb.at_bound(pose, st.scale), depth)


# --- step 5: covariance -------------------------------------------------------------------------------------------
def _covariance_step(pb: _Problem, pose: np.ndarray, final: _Final, h: np.ndarray):
    """(covariance_centre, covariance about the tracker origin, factor F) at the level of the final estimate:
    ``F s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (N - 6)`` (None, None, F when J^T J is singular). Uncalibrated."""
    depth, last = final.depth, final.last
    cov_stage = final.stage
    if depth is not None and "jac_r" in depth:
        # The covariance at the level of the final estimate (the finer depth-refinement level), about the
        # final pose (the Jacobian there is at the LM's final iterate).
        jac, r = depth.pop("jac_r")
        d_st = depth["stage"]
        cov_stage = _Stage(d_st.views, pb.dv, d_st.vol_level, pb.metric, pose, pb.centre_at(pose), pb.radius)
    elif last is None:  # MI path: the NCC residual's Jacobian gives the covariance
        r, jac = fd_jacobian(_ncc_stage(final.stage).residual, final.s, h)
    else:
        jac, r = last
    if depth is not None:
        depth.pop("stage", None)
        depth.pop("s", None)
    n_res = max(r.size - 6, 1)
    s2 = float(r @ r) / n_res
    hess = jac.T @ jac
    cov_factor = residual_autocorrelation_factor(cov_stage.metric if last is not None else Metric("ncc"),
                                                 cov_stage.views, r)
    try:
        cov_s = cov_factor * s2 * np.linalg.inv(hess)
        sc = np.diag(cov_stage.scale)
        cov_c = sc @ cov_s @ sc
        cov_c = 0.5 * (cov_c + cov_c.T)
        cov_o = cov_about_origin(cov_c, cov_stage.centre)
    except np.linalg.LinAlgError:
        cov_c = cov_o = None
    return cov_c, cov_o, cov_factor


# --- step 6: verdict ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Verdict:
    converged: bool
    message: str
    low_similarity: bool
    depth_std_mm: float | None
    depth_reliable: bool
    structure_only: bool = False


def _verdict(pb: _Problem, pose: np.ndarray, sim: float, ncc_views: np.ndarray, at_bound: bool, cov_c,
             depth: dict | None, structure: float | None = None) -> _Verdict:
    """Converged unless: no finite value, a view's NCC below ``ncc_threshold``, the optimised metric below
    ``similarity_threshold``, the residual's ``structure`` (its autocorrelation sum F) above ``structure_max``, or
    the pose at a bound. One view: the depth flag from the final covariance's 1-sigma
    along the beam (``depth_std_max_mm``), the depth profile (its minimum at the edge of the search), and the
    X-ray's quantisation (:func:`carmnav.registration._views.quantisation`: undithered grey levels, e.g. an 8-bit
    PNG of a noise-free DRR, bias the depth by far more than the std says: 0.42 mm against 0.07 mm on the 1 mm
    phantom at 512^2, see tests/registration/test_depth_quantised.py)."""
    s, views = pb.settings, pb.views
    problems = []
    if not np.all(np.isfinite(pose)) or not np.isfinite(sim):
        problems.append("the optimiser produced no finite similarity")
    low = [j for j, v in enumerate(ncc_views) if not v >= pb.ncc_threshold]
    if low:
        problems.append("final NCC " + ", ".join(f"{ncc_views[j]:.3f} (X-ray {j})" for j in low)
                        + f" below the threshold {pb.ncc_threshold:g}")
    low_sim = pb.similarity_threshold is not None and not sim >= pb.similarity_threshold
    if low_sim:
        problems.append(f"final {pb.metric.name} {sim:.3f} below the threshold {pb.similarity_threshold:g}")
    structured = pb.structure_max is not None and structure is not None and not structure <= pb.structure_max
    if structured:
        problems.append(f"the residual is structured (autocorrelation sum {structure:.1f} above "
                        f"{pb.structure_max:g}: anatomy left unmatched)")
    if at_bound:
        problems.append(f"the pose reached a bound of the search ({AT_BOUND_FRACTION * 100:g} % of "
                        f"{s.max_translation_mm:g} mm or {s.max_rotation_deg:g} deg from the initial pose)")
    # Depth along the beam of a single view: its 1-sigma from the (uncalibrated) covariance at the target centre.
    depth_std = None
    depth_ok = True
    if cov_c is not None and len(views) == 1:
        b = np.asarray(views[0].projector.beam_direction, dtype=float)
        depth_std = float(np.sqrt(max(b @ cov_c[3:, 3:] @ b, 0.0)))
    if len(views) == 1:
        why = []
        if depth_std is None or not depth_std <= s.depth_std_max_mm:
            why.append(f"depth std {depth_std if depth_std is not None else float('nan'):.2f} mm above "
                       f"{s.depth_std_max_mm:g} mm")
        if depth is not None and depth.get("edge"):
            why.append(f"the depth profile's minimum is at the edge of +-{s.depth_search_mm:g} mm")
        q = quantisation(pb.crops[0])
        if depth is not None:
            depth["quantisation"] = q
        if q["undithered"]:
            why.append(f"the X-ray is quantised ({q['levels']} grey levels, pixel noise {q['noise']:.2g} below one "
                       f"level, {q['step']:.2g}): that error is not in the covariance's noise model, so its depth std "
                       "is no bound (use a 16-bit or float image, or a second view)")
        depth_ok = not why
        depth_msg = "; depth along the beam unreliable: " + ", ".join(why) if why else ""
    else:
        depth_msg = ""
    converged = not problems
    msg = ("converged: NCC " + ", ".join(f"{v:.3f}" for v in ncc_views)) if converged else \
        "did not converge: " + "; ".join(problems)
    msg += depth_msg
    structure_only = bool(structured and len(problems) == 1)  # every other test passed
    return _Verdict(converged, msg, bool(low_sim or bool(low) or structured), depth_std, depth_ok, structure_only)


def _structure(pb: _Problem, final: _Final) -> float | None:
    """F (:func:`residual_autocorrelation_factor`) of the final residual at the verdict's level: the finest
    Levenberg-Marquardt level for every view count (for one view, the depth refinement's pose judged there), so
    one threshold serves one and two views, with the wide scatter field the similarity is judged with (one more
    render per view). None for metrics without a residual form (MI)."""
    if not pb.metric.has_residual:
        return None
    r = final.stage.residual(np.asarray(final.s, dtype=float)[None])[0]
    return float(residual_autocorrelation_factor(pb.metric, final.stage.views, r))


def _covariance_scale(pb: _Problem, v: _Verdict, mask, structure: float | None) -> float | None:
    """The calibration factor that applies to this run (the default metric "gc", the scatter field, no mask, a
    converged verdict and, for one view, a reliable depth): :data:`COVARIANCE_SCALE` when the residual's
    ``structure`` is within :data:`COVARIANCE_STRUCTURE_MAX` (the phantom's calibration),
    :data:`COVARIANCE_SCALE_STRUCTURED` when it is above that and within
    :data:`COVARIANCE_STRUCTURE_MAX_STRUCTURED` (the chest CT's); else None."""
    k = COVARIANCE_SCALE.get(len(pb.views))
    s = pb.settings
    if k is None or pb.metric.name != "gc" or not s.scatter or mask is not None or not v.converged:
        return None
    if structure is None or not np.isfinite(structure):
        return None
    if len(pb.views) == 1 and not v.depth_reliable:
        return None
    n = len(pb.views)
    if structure <= COVARIANCE_STRUCTURE_MAX.get(n, -np.inf):
        return float(k)
    k2 = COVARIANCE_SCALE_STRUCTURED.get(n)
    if k2 is not None and structure <= COVARIANCE_STRUCTURE_MAX_STRUCTURED.get(n, -np.inf):
        return float(k2)
    return None


def _parabola(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Vertex and second derivative of the least-squares parabola through (x, y); (nan, nan) if degenerate."""
    try:
        a, b, _ = np.polyfit(x, y, 2)
    except (np.linalg.LinAlgError, ValueError):
        return float("nan"), float("nan")
    if not a > 0:
        return float("nan"), float(2 * a)
    return float(-b / (2 * a)), float(2 * a)


def _depth_search(crops, vls, dv, metric, pose, centre_ct, radius, scatter_sigma, search_mm, h, refine_iterations,
                  step_mm: float = 0.5, lm_options: dict | None = None, coarse_vls=None, method: str = "fast"):
    """1-D search of the cost along the beam through the target centre, at detector levels ``vls``.

    A coarse profile over +-search_mm (``step_mm`` steps) finds the best depth; a fine profile (+-1.5 mm, 0.25 mm steps)
    after refitting the scatter field there gives the vertex and curvature of the cost. Returns (pose, info) with
    info: offset_mm (applied), profile (offsets, costs), curvature (d2 cost / d depth^2, 1/mm^2), n_residuals,
    residual_variance, and the residual images' autocorrelation factor (see :func:`autocorrelation_factor`).
    ``lm_options``: keywords of :func:`levenberg_marquardt` for the 6-DOF refinement. ``coarse_vls``: the detector
    levels of the coarse profile (None: ``vls``; a coarser level costs a fraction of the renders, and the fine
    profile about its best point is at ``vls`` either way). ``method``: the DRR method of its renders."""

    def stage(levels):
        sv = [view_level(cv, lvl) for cv, lvl in zip(crops, levels, strict=True)]
        px = _pixel_at_target(sv, centre_tr)
        vol_level = _volume_level(dv, px)
        return _Stage(sv, dv, vol_level, metric, pose, centre_tr, radius, method), px, vol_level

    centre_tr = apply(pose, centre_ct[None])[0]
    st, px, vol_level = stage(vls)
    st1 = st if coarse_vls is None or list(coarse_vls) == list(vls) else stage(coarse_vls)[0]
    b = np.asarray(st.views[0].projector.beam_direction, dtype=float)

    def params(d):
        s = np.zeros((len(d), 6))
        s[:, 3:] = np.asarray(d, dtype=float)[:, None] * b
        return s

    if scatter_sigma is not None:
        st1.fit_scatter(np.zeros(6), sigma_mm=scatter_sigma)
    d1 = np.arange(-search_mm, search_mm + 1e-9, step_mm)
    c1 = st1.cost(params(d1))
    k = int(np.argmin(c1))
    d0 = float(d1[k])
    if scatter_sigma is not None:
        st.fit_scatter(params([d0])[0], sigma_mm=scatter_sigma)
    d2 = d0 + np.arange(-1.5, 1.5 + 1e-9, 0.25)
    c2 = st.cost(params(d2))
    vertex, curv = _parabola(d2, c2)
    d_best = vertex if np.isfinite(vertex) and abs(vertex - d0) <= 1.5 else float(d2[int(np.argmin(c2))])
    info = {"offset_mm": d_best, "profile_offsets_mm": d1.tolist(), "profile_costs": c1.tolist(),
            "fine_offsets_mm": d2.tolist(), "fine_costs": c2.tolist(), "curvature": curv,
            "detector_levels": list(vls), "volume_level": vol_level, "edge": bool(k in (0, len(d1) - 1)),
            "profile_detector_levels": [int(v) for v in (vls if coarse_vls is None else coarse_vls)]}
    s_best = params([d_best])[0]
    r = None
    if refine_iterations and metric.has_residual:
        # 6-DOF Levenberg-Marquardt at this finer level from the best depth (depth couples with the rotations
        # about the in-plane axes, so the 1-D optimum alone leaves part of the error).
        s_best, _, n_it, info["jac_r"] = levenberg_marquardt(st.residual, s_best, h=h, lower=np.full(6, -np.inf),
                                                 upper=np.full(6, np.inf), max_iterations=refine_iterations,
                                                 tol=0.05 * px, **(lm_options or {}))
        info["iterations"] = n_it
        r = info["jac_r"][1]  # the residual at s_best
        info["offset_mm"] = float(s_best[3:] @ b)
    if metric.has_residual:
        if r is None:
            r = st.residual(s_best[None])[0]
        info["n_residuals"] = int(r.size)
        info["residual_variance"] = float(r @ r) / max(r.size - 6, 1)
        info["autocorrelation_factor"] = residual_autocorrelation_factor(metric, st.views, r)
    info["renders"] = st.renders + (st1.renders if st1 is not st else 0)
    info["stage"] = st
    info["s"] = s_best
    return st.poses(s_best[None])[0], info


def _ncc_stage(st: _Stage) -> _Stage:
    out = _Stage.__new__(_Stage)
    out.__dict__.update(st.__dict__)
    out.metric = Metric("ncc")
    return out
