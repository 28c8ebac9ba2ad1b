"""Intensity-based 2D/3D registration: the CT's pose in the tracker frame from X-rays with known geometry.

- :func:`register` finds ``tracker_from_ct`` by maximising the similarity of X-rays (log-converted) and DRRs:
  ROI crop, image and volume pyramids, CMA-ES global stage, Levenberg-Marquardt on batched finite differences,
  one or several views (biplane), a mask or label subset (one vertebra); options in one frozen
  :class:`RegistrationSettings` (or as keywords). Returns a :class:`Result` with the pose, similarity, convergence
  verdict (similarity and residual structure, thresholds tuned and validated on held-out physics cases by
  benchmarks/registration_verdict.py), trace and a covariance, calibrated for the kind of run it was validated on
  (``Result.covariance_calibrated``).
- Metrics on log images with masks: :func:`ncc`, :func:`gradient_correlation`, :func:`patch_ncc`,
  :func:`multiscale_ncc`, :func:`mutual_information` (and :class:`Metric` with residual forms).
- :func:`evaluate`: seeded random initial offsets, mTRE over a target region, success rate, capture range, time.
- :func:`cached_prepared_volume`: the prepared CT from a disk cache (memory-mapped ``.npy``, keyed by the CT's
  content and the preparation's parameters, validated on load), as ``carmnav register --cache DIR`` uses it.
See docs/registration.md.
"""

from carmnav.registration._cache import CacheInfo, cached_prepared_volume, user_cache_dir
from carmnav.registration._evaluate import Evaluation, evaluate, mtre, random_offsets
from carmnav.registration._metrics import (
    METRICS,
    Metric,
    gradient_correlation,
    multiscale_ncc,
    mutual_information,
    ncc,
    patch_ncc,
)
from carmnav.registration._overlay import overlay_image, write_overlay
from carmnav.registration._pose import cov_about_origin, offset_params, perturb
from carmnav.registration._register import (
    AT_BOUND_FRACTION,
    COVARIANCE_SCALE,
    COVARIANCE_SCALE_STRUCTURED,
    COVARIANCE_STRUCTURE_MAX,
    COVARIANCE_STRUCTURE_MAX_STRUCTURED,
    DEPTH_STD_MAX_MM,
    NCC_THRESHOLD,
    NCC_THRESHOLD_MASKED,
    SIMILARITY_THRESHOLD_GC,
    STRUCTURE_MAX,
    RegistrationSettings,
    Result,
    prepared_volume,
    register,
    register_once,
    target_points,
)
from carmnav.registration._simulate import carm_view, simulate_views
from carmnav.registration._views import View, as_views

__all__ = [
    "AT_BOUND_FRACTION",
    "COVARIANCE_SCALE",
    "COVARIANCE_SCALE_STRUCTURED",
    "COVARIANCE_STRUCTURE_MAX",
    "COVARIANCE_STRUCTURE_MAX_STRUCTURED",
    "DEPTH_STD_MAX_MM",
    "METRICS",
    "NCC_THRESHOLD",
    "NCC_THRESHOLD_MASKED",
    "SIMILARITY_THRESHOLD_GC",
    "STRUCTURE_MAX",
    "RegistrationSettings",
    "CacheInfo",
    "Evaluation",
    "Metric",
    "Result",
    "View",
    "as_views",
    "cached_prepared_volume",
    "carm_view",
    "simulate_views",
    "cov_about_origin",
    "evaluate",
    "gradient_correlation",
    "mtre",
    "multiscale_ncc",
    "mutual_information",
    "ncc",
    "offset_params",
    "overlay_image",
    "patch_ncc",
    "perturb",
    "prepared_volume",
    "random_offsets",
    "register",
    "register_once",
    "target_points",
    "user_cache_dir",
    "write_overlay",
]
