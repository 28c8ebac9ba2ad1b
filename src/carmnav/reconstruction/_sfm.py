"""Structure from motion with pycolmap (SIFT on the CPU, matching, incremental mapping with the known intrinsics
held fixed) and the robust similarity that takes its arbitrary model frame onto the tracker frame (mm) from the
tracked camera centres."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import fit_similarity
from carmnav.reconstruction._intrinsics import Intrinsics

__all__ = ["SfmResult", "run_sfm", "robust_similarity", "similarity_from_poses", "ReconstructionError"]


class ReconstructionError(InputError):
    """The images do not allow a reconstruction (too few, no overlap or texture, degenerate camera path)."""


@dataclass(frozen=True, eq=False)
class SfmResult:
    """model_from_camera : {image index: (4, 4) rigid}, model frame (arbitrary scale); points_model : (N, 3);
    colors : (N, 3) uint8; track_lengths : (N,); reprojection_error_px : mean over the model; times_s : wall
    seconds of feature extraction, matching and mapping."""

    model_from_camera: dict
    points_model: np.ndarray
    colors: np.ndarray
    track_lengths: np.ndarray
    reprojection_error_px: float
    n_registered: int
    reconstruction: object = None
    times_s: dict | None = None


def run_sfm(image_paths: list[Path], intrinsics: Intrinsics, workdir: Path, exhaustive_max: int = 12,
            max_features: int = 2000, peak_threshold: float = 0.002, dsp: bool = False,
            seed: int = 0, sequential_overlap: int = 6) -> SfmResult:
    """SIFT features, matching (exhaustive up to ``exhaustive_max`` images, else sequential with
    ``sequential_overlap`` neighbours) and
    incremental mapping with the intrinsics fixed (OpenCV model, COLMAP's +0.5 px principal-point shift)."""
    import time

    import pycolmap

    times = {}
    t0 = time.perf_counter()
    pycolmap.logging.minloglevel = 2  # warnings and errors only (COLMAP logs every step at INFO)
    workdir = Path(workdir)
    db = workdir / "database.db"
    image_dir = Path(image_paths[0]).parent
    names = [Path(p).name for p in image_paths]
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV"
    reader.camera_params = ",".join(f"{v:.10g}" for v in intrinsics.colmap_params())
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = max_features
    extraction.sift.peak_threshold = peak_threshold  # COLMAP: 0.0067; lower finds low-contrast skin features
    extraction.sift.domain_size_pooling = dsp
    extraction.num_threads = 2
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    times["features"] = time.perf_counter() - t0
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 2
    if len(names) <= exhaustive_max:
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = sequential_overlap
        pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    times["matching"] = time.perf_counter() - t0 - times["features"]
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.mapper.abs_pose_refine_focal_length = False
    opts.mapper.abs_pose_refine_extra_params = False
    opts.multiple_models = False
    opts.min_model_size = 3
    opts.num_threads = 2
    opts.random_seed = seed
    out = workdir / "sparse"
    out.mkdir(exist_ok=True)
    models = pycolmap.incremental_mapping(db, image_dir, out, options=opts)
    times["mapping"] = time.perf_counter() - t0 - times["features"] - times["matching"]
    if not models:
        raise ReconstructionError("structure from motion found no initial image pair: the images overlap too "
                                  "little or show too little texture; capture more views with smaller steps "
                                  "(<= 5 deg apart) of a textured surface")
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    index = {n: i for i, n in enumerate(names)}
    model_from_camera = {}
    for image in rec.images.values():
        if not image.has_pose:
            continue
        cam_from_model = np.eye(4)
        cam_from_model[:3, :] = image.cam_from_world().matrix()
        model_from_camera[index[image.name]] = np.linalg.inv(cam_from_model)
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    cols = np.array([p.color for p in rec.points3D.values()], dtype=np.uint8).reshape(-1, 3)
    tl = np.array([p.track.length() for p in rec.points3D.values()], dtype=int)
    return SfmResult(model_from_camera, pts, cols, tl, float(rec.compute_mean_reprojection_error()),
                     len(model_from_camera), rec, times)


def _rotation_mean(rots: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotation matrices (N, 3, 3): the rotation nearest to their sum."""
    u, _, vt = np.linalg.svd(rots.sum(axis=0))
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def similarity_from_poses(tracker_from_camera: np.ndarray, model_from_camera: np.ndarray, threshold_mm: float = 3.0,
                          seed: int = 0):
    """``tracker_from_model`` (4x4 with s R), s, inliers, centre residuals (mm) from whole tracked poses: the
    inliers of :func:`robust_similarity` on the centres, then the rotation as the chordal mean of
    ``R_tracker_i R_model_i^T`` over them (the tracker's orientations fix the rotation about the camera path,
    which an arc of centres alone leaves weak), then scale and translation in closed form with that rotation.

    tracker_from_camera, model_from_camera : (N, 4, 4) the same cameras in both frames (model rigid, any scale).
    """
    c_t = tracker_from_camera[:, :3, 3]
    c_m = model_from_camera[:, :3, 3]
    _, _, inl, _ = robust_similarity(c_t, c_m, threshold_mm=threshold_mm, seed=seed)
    rot = _rotation_mean(np.einsum("nij,nkj->nik", tracker_from_camera[inl, :3, :3], model_from_camera[inl, :3, :3]))
    qm = c_m[inl] - c_m[inl].mean(axis=0)
    qt = c_t[inl] - c_t[inl].mean(axis=0)
    s = float(np.sum((qm @ rot.T) * qt) / np.sum(qm * qm))
    t = np.eye(4)
    t[:3, :3] = s * rot
    t[:3, 3] = c_t[inl].mean(axis=0) - s * rot @ c_m[inl].mean(axis=0)
    res = np.linalg.norm(c_m @ t[:3, :3].T + t[:3, 3] - c_t, axis=1)
    return t, s, inl, res


def robust_similarity(c_tracker: np.ndarray, c_model: np.ndarray, threshold_mm: float = 3.0,
                      iterations: int = 300, seed: int = 0):
    """``tracker_from_model`` (4x4 with s R) and s from corresponding camera centres: RANSAC over 3-point
    Umeyama fits (inliers within ``threshold_mm`` in the tracker frame), then a least-squares refit on the
    inliers. Returns (tracker_from_model, scale, inlier mask, residuals_mm (N,) of every centre).

    c_tracker : (N, 3) tracked camera centres, mm; c_model : (N, 3) the same centres in the SfM model frame.
    Raises :class:`ReconstructionError` when the centres are fewer than 3 or nearly collinear.
    """
    c_tracker = np.asarray(c_tracker, float)
    c_model = np.asarray(c_model, float)
    n = len(c_tracker)
    if n < 3:
        raise ReconstructionError(f"only {n} cameras registered; the metric scale needs at least 3 with "
                                  "tracked poses")
    sv = np.linalg.svd(c_tracker - c_tracker.mean(axis=0), compute_uv=False)
    if sv[1] < 1e-3 * max(sv[0], 1e-12) or sv[1] < 1.0:
        raise ReconstructionError("the tracked camera centres are (nearly) collinear, so the rotation about their "
                                  "line is not determined; capture along an arc (orbital or angular sweep)")
    rng = np.random.default_rng(seed)
    best, best_res = None, np.inf
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        try:
            t, _s = fit_similarity(c_tracker[idx], c_model[idx])
        except InputError:
            continue
        res = np.linalg.norm(c_model @ t[:3, :3].T + t[:3, 3] - c_tracker, axis=1)
        inl = res < threshold_mm
        if best is None or inl.sum() > best.sum() or (inl.sum() == best.sum() and res[inl].sum() < best_res):
            best, best_res = inl, res[inl].sum()
    if best is None or best.sum() < 3:
        best = np.ones(n, bool)
    t, s = fit_similarity(c_tracker[best], c_model[best])
    res = np.linalg.norm(c_model @ t[:3, :3].T + t[:3, 3] - c_tracker, axis=1)
    inl = res < threshold_mm
    if inl.sum() >= 3 and not np.array_equal(inl, best):
        t, s = fit_similarity(c_tracker[inl], c_model[inl])
        res = np.linalg.norm(c_model @ t[:3, :3].T + t[:3, 3] - c_tracker, axis=1)
    return t, float(s), inl, res
