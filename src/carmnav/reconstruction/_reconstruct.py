"""``reconstruct``: gantry-camera images + tracked camera poses + intrinsics -> :class:`AppearanceModel`, metric,
in the tracker frame (mm); and its output folder (points.ply, mesh.ply, markers.json, report.json)."""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav.errors import InputError
from carmnav.reconstruction._intrinsics import Intrinsics
from carmnav.reconstruction._sfm import ReconstructionError, run_sfm, similarity_from_poses

__all__ = ["AppearanceModel", "reconstruct", "MIN_IMAGES", "load_images", "STEPS", "DRIFT_CENTRE_RMS_MM",
           "DRIFT_ANGLE_DEG", "drift_warning"]

MIN_IMAGES = 5
#: SfM drift bounds: above either, the report warns that the model bends away from the tracked path. A tracker of
#: 0.5 mm / 0.1 deg per axis gives about 0.9 mm rms at the camera centres and 0.16 deg mean angle residual.
DRIFT_CENTRE_RMS_MM = 2.0
DRIFT_ANGLE_DEG = 0.3
STEPS = ("features and SfM", "metric scale (Sim3)", "markers", "dense points", "mesh", "surface to CT")


@dataclass(eq=False)
class AppearanceModel:
    """The reconstruction, tracker frame, mm.

    tracker_from_model : (4, 4) similarity (s R, t) from the SfM model frame; scale : s (mm per model unit);
    tracker_from_camera : {image index: (4, 4)} refined camera poses; centre_residuals_mm : {image index: mm}
    distance of each refined camera centre to its tracked one; sparse_points : (N, 3) SfM points;
    markers : (K, 3) triangulated marker centres; marker_ids : (K,) ids from the tracker's marker set ('' when
    unmatched, or 'R<k>' without a set); marker_views : (K,) images each was triangulated from;
    points, colors, normals : the dense cloud; mesh_vertices, mesh_faces : the mesh; report : JSON numbers.
    """

    names: list
    tracker_from_model: np.ndarray
    scale: float
    tracker_from_camera: dict
    centre_residuals_mm: dict
    sparse_points: np.ndarray
    markers: np.ndarray
    marker_ids: list
    marker_views: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    normals: np.ndarray
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    tracker_from_ct: np.ndarray | None = None
    report: dict = field(default_factory=dict)

    def markers_json(self) -> dict:
        return {"frame": "tracker", "markers": [
            {"id": m, "position_mm": p, "views": int(v)} for m, p, v in
            zip(self.marker_ids, self.markers.tolist(), self.marker_views.tolist(), strict=True)]}

    def save(self, out_dir) -> Path:
        """Write points.ply, mesh.ply, markers.json, report.json, cameras.json (refined poses) and, with a CT,
        tracker_from_ct.json into ``out_dir``, all or nothing: the files are written into a temporary sibling
        folder that then takes the place of ``out_dir`` (which must not exist or be empty)."""
        from carmnav.ct import Mesh, write_ply
        from carmnav.io import ensure_folder, write_json, write_transform
        from carmnav.reconstruction._intrinsics import write_camera_poses

        out = Path(out_dir)
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise InputError(f"{out}: the model folder exists and is not empty; choose a new folder")
        ensure_folder(out.parent, "model folder's parent")
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
        try:
            write_ply(Mesh(self.points, np.zeros((0, 3), int), self.colors, "tracker"), tmp / "points.ply")
            write_ply(Mesh(self.mesh_vertices, self.mesh_faces, None, "tracker"), tmp / "mesh.ply")
            write_json(tmp / "markers.json", self.markers_json())
            idx = sorted(self.tracker_from_camera)
            write_camera_poses(tmp / "cameras.json", [self.names[i] for i in idx],
                               [self.tracker_from_camera[i] for i in idx])
            if self.tracker_from_ct is not None:
                write_transform(tmp / "tracker_from_ct.json", self.tracker_from_ct, "ct", "tracker")
            write_json(tmp / "report.json", self.report)
            os.chmod(tmp, 0o777 & ~_umask())
            if out.exists():
                out.rmdir()
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return out


def drift_warning(centre_rms_mm: float, angle_mean_deg: float) -> str | None:
    """The warning (None when fine) for an SfM model that bends away from the tracked camera path: the Sim3's
    residual at the camera centres (rms, mm) above :data:`DRIFT_CENTRE_RMS_MM` or the mean angle between the
    refined and the tracked camera orientations (deg) above :data:`DRIFT_ANGLE_DEG`."""
    if centre_rms_mm <= DRIFT_CENTRE_RMS_MM and angle_mean_deg <= DRIFT_ANGLE_DEG:
        return None
    return (f"structure from motion drifted: the camera centres are {centre_rms_mm:.2f} mm rms (bound "
            f"{DRIFT_CENTRE_RMS_MM} mm) and the camera angles {angle_mean_deg:.2f} deg mean (bound {DRIFT_ANGLE_DEG} "
            "deg) from the tracked ones, more than the tracker's noise; the model may be bent: capture more views "
            "(smaller steps), at a higher resolution, or of a better textured surface (drape texture, skin marker "
            "pen), and check the tracker's calibration")


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def load_images(paths) -> list[np.ndarray]:
    """(H, W, 3) uint8 RGB arrays of image files (PNG, JPEG, TIFF ...)."""
    from PIL import Image, UnidentifiedImageError

    out = []
    for p in paths:
        try:
            with Image.open(p) as im:
                out.append(np.asarray(im.convert("RGB")))
        except FileNotFoundError:
            raise InputError(f"{p}: no such image file") from None
        except (UnidentifiedImageError, OSError) as e:
            raise InputError(f"{p}: not a readable image ({e})") from None
    return out


def _check_inputs(images, poses, intrinsics: Intrinsics):
    n = len(images)
    if n < MIN_IMAGES:
        raise ReconstructionError(f"{n} images given; the reconstruction needs at least {MIN_IMAGES} overlapping "
                                  "views (12-24 along an orbital sweep, <= 8 deg apart, work well)")
    if len(poses) != n:
        raise InputError(f"{n} images but {len(poses)} tracked camera poses; give one tracker_from_camera per image")
    for i, im in enumerate(images):
        if im.ndim != 3 or im.shape[2] != 3 or im.shape[:2] != (intrinsics.height, intrinsics.width):
            raise InputError(f"image {i} is {im.shape}, the intrinsics say {intrinsics.height}x{intrinsics.width}x3"
                             "; give the intrinsics of this camera at this resolution")
    c = poses[:, :3, 3]
    sv = np.linalg.svd(c - c.mean(axis=0), compute_uv=False)
    if sv[0] < 1.0:
        raise ReconstructionError("the tracked camera centres do not move (all within 1 mm); move the camera "
                                  "along an arc around the patient")
    if sv[1] < 1e-2 * sv[0]:
        raise ReconstructionError("the tracked camera centres lie on a line, so the scale and the rotation about "
                                  "that line are ill-posed; capture along an arc (orbital or angular sweep)")


def reconstruct(images, tracked_camera_poses, intrinsics: Intrinsics, *, names=None, marker_set=None,
                dense: bool = True, ct=None, ct_skin=None, markers_ct=None,
                progress=None, seed: int = 0) -> AppearanceModel:
    """The appearance model from a sweep of the gantry camera.

    images : list of (H, W, 3) uint8 RGB arrays or image file paths; tracked_camera_poses : (N, 4, 4)
    ``tracker_from_camera`` as the tracker reported them (camera axes OpenCV, mm); intrinsics : the camera's
    :class:`Intrinsics` (OpenCV pixel convention). marker_set : optional (ids, (M, 3) positions, tracker frame)
    of the markers as the tracker knows them, to name the reconstructed ones. dense : compute the dense cloud and
    mesh. ct : optional :class:`carmnav.ct.Volume` (or ct_skin, a Mesh, and markers_ct (K, 3), CT frame) for the
    initial ``tracker_from_ct``. progress : optional callable(step name) called before each step.

    Raises :class:`InputError` (or its subclass ReconstructionError) for unusable input: fewer than
    :data:`MIN_IMAGES` images, a pose count that differs from the images, collinear camera centres, no initial
    pair for SfM.
    """
    from carmnav.reconstruction._markers import detect_markers, match_markers, triangulate_markers

    if images and isinstance(images[0], str | os.PathLike):
        names = names or [Path(p).name for p in images]
        images = load_images(images)
    images = [np.asarray(im) for im in images]
    poses = np.asarray(tracked_camera_poses, float).reshape(-1, 4, 4)
    _check_inputs(images, poses, intrinsics)
    n = len(images)
    names = list(names) if names is not None else [f"img_{i:03d}.png" for i in range(n)]
    report: dict = {"n_images": n, "width": intrinsics.width, "height": intrinsics.height, "warnings": []}

    def step(name):
        if progress is not None:
            progress(name)

    step(STEPS[0])
    with tempfile.TemporaryDirectory(prefix="carmnav-sfm-") as wd:
        from PIL import Image

        wd = Path(wd)
        (wd / "images").mkdir()
        paths = []
        for i, im in enumerate(images):
            p = wd / "images" / f"{i:04d}.png"
            Image.fromarray(im.astype(np.uint8)).save(p)
            paths.append(p)
        sfm = run_sfm(paths, intrinsics, wd, seed=seed)
    idx = sorted(sfm.model_from_camera)
    report["sfm"] = {"registered": len(idx), "sparse_points": len(sfm.points_model),
                     "reprojection_error_px": sfm.reprojection_error_px, "times_s": sfm.times_s}
    if len(idx) < max(3, n // 2):
        raise ReconstructionError(f"structure from motion registered only {len(idx)} of {n} images; the views "
                                  "overlap too little or show too little texture: take more views, closer together")

    step(STEPS[1])
    model_from_camera = np.array([sfm.model_from_camera[i] for i in idx])
    t_model, s, inl, res = similarity_from_poses(poses[idx], model_from_camera, seed=seed)
    rot = t_model[:3, :3] / s
    refined = {}
    for k, i in enumerate(idx):
        p = np.eye(4)
        p[:3, :3] = rot @ model_from_camera[k, :3, :3]
        p[:3, 3] = t_model[:3, :3] @ model_from_camera[k, :3, 3] + t_model[:3, 3]
        refined[i] = p
    resid = {i: float(r) for i, r in zip(idx, res, strict=True)}
    sparse = sfm.points_model @ t_model[:3, :3].T + t_model[:3, 3]
    from carmnav.geometry import rotation_angle

    ang = np.degrees([rotation_angle(refined[i][:3, :3].T @ poses[i][:3, :3]) for i in idx])
    report["sim3"] = {"scale_mm_per_unit": s, "inliers": int(inl.sum()),
                      "centre_residual_mm": {"mean": float(res.mean()), "max": float(res.max()),
                                             "rms": float(np.sqrt(np.mean(res**2)))},
                      "rotation_residual_deg": {"mean": float(ang.mean()), "max": float(ang.max())}}
    warn = drift_warning(report["sim3"]["centre_residual_mm"]["rms"], float(ang.mean()))
    if warn:
        report["warnings"].append(warn)

    step(STEPS[2])
    dets = [d for i in idx for d in detect_markers(images[i], i)]
    mk, views, rms = triangulate_markers(dets, intrinsics, refined)
    ids = [f"R{k + 1}" for k in range(len(mk))]
    report["markers"] = {"detections": len(dets), "triangulated": len(mk)}
    if marker_set is not None and len(mk) >= 3:
        set_ids, set_p = marker_set
        m = match_markers(mk, np.asarray(set_p, float))
        ids = [set_ids[j] if j >= 0 else "" for j in m.index]
        report["markers"].update({"matched": int((m.index >= 0).sum()), "match_rms_mm": m.rms_mm})
    elif len(mk) < 3:
        report["markers"]["warning"] = ("fewer than 3 markers triangulated from >= 3 views: keep the markers in "
                                        "view of more images (or use more, larger retro-reflective markers)")
        report["warnings"].append(report["markers"]["warning"])

    pts = np.zeros((0, 3))
    cols = np.zeros((0, 3), np.uint8)
    nrm = np.zeros((0, 3))
    mv, mf = np.zeros((0, 3)), np.zeros((0, 3), int)
    if dense:
        from carmnav.reconstruction._dense import dense_points, fuse_points, poisson_mesh

        step(STEPS[3])
        depth = np.concatenate([np.linalg.norm(sparse - refined[i][:3, 3], axis=1) for i in idx])
        lo, hi = np.percentile(depth, [2, 98]) if len(depth) else (100.0, 1500.0)
        clouds = dense_points(images, intrinsics, refined, (0.8 * lo, 1.2 * hi))
        pts, cols, nrm = fuse_points(clouds)
        report["dense"] = {"pairs": len(clouds), "points": len(pts)}
        step(STEPS[4])
        cams = np.array([refined[i][:3, 3] for i in idx])
        # orient normals towards the nearest camera of each point
        nearest = cams[np.argmin(np.linalg.norm(pts[:, None] - cams[None], axis=2), axis=1)] if len(pts) else cams
        mv, mf = poisson_mesh(pts, nrm, nearest)
        report["mesh"] = {"vertices": len(mv), "faces": len(mf)}

    tracker_from_ct = None
    if ct is not None or ct_skin is not None:
        from carmnav.reconstruction._surface_ct import ct_fiducials, register_surface_to_ct

        step(STEPS[5])
        if ct_skin is None:
            from carmnav.ct import isosurface

            ct_skin = isosurface(ct, -500.0, step=2)
        if markers_ct is None and ct is not None:
            markers_ct = ct_fiducials(ct)
        surf = pts if len(pts) >= 100 else sparse
        reg = register_surface_to_ct(surf, ct_skin, mk if len(mk) >= 3 else None, markers_ct)
        tracker_from_ct = reg.tracker_from_ct
        report["surface_to_ct"] = {"init": reg.init, "fitness": reg.fitness, "rmse_mm": reg.rmse_mm,
                                   "marker_rms_mm": reg.marker_rms_mm}
    return AppearanceModel(names, t_model, s, refined, resid, sparse, mk, ids, views, pts, cols, nrm, mv, mf,
                           tracker_from_ct, report)
