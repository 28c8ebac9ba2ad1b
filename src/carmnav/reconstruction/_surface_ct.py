"""Surface-to-CT registration: an initial ``tracker_from_ct`` from the reconstructed skin and markers against the
CT's skin isosurface and the fiducials the CT shows, refined by robust point-to-plane ICP (Open3D)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError
from carmnav.reconstruction._markers import match_markers

__all__ = ["SurfaceRegistration", "ct_fiducials", "register_surface_to_ct"]


@dataclass(frozen=True)
class SurfaceRegistration:
    """tracker_from_ct : the initial pose; init : 'markers' (fiducial correspondence) or 'fpfh' (global
    features); fitness : fraction of cloud points with a CT-surface partner within the ICP distance; rmse_mm :
    their point-to-plane RMS; marker_rms_mm : the marker fit's residual (markers init)."""

    tracker_from_ct: np.ndarray
    init: str
    fitness: float
    rmse_mm: float
    marker_rms_mm: float | None


def ct_fiducials(volume, threshold_hu: float = 1300.0, min_volume_mm3: float = 200.0,
                 max_volume_mm3: float = 5000.0) -> np.ndarray:
    """Centres (K, 3), CT frame (mm), of the dense spherical fiducials in a CT: connected components above
    ``threshold_hu`` whose volume fits a skin marker (intensity-weighted centroids)."""
    from scipy import ndimage

    hu = np.asarray(volume.hu)
    mask = hu > threshold_hu
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros((0, 3))
    vox = abs(np.linalg.det(volume.ct_from_voxel[:3, :3]))
    sizes = ndimage.sum(mask, lab, np.arange(1, n + 1)) * vox
    keep = np.nonzero((sizes >= min_volume_mm3) & (sizes <= max_volume_mm3))[0] + 1
    if len(keep) == 0:
        return np.zeros((0, 3))
    ijk = np.array(ndimage.center_of_mass(hu, lab, keep)).reshape(-1, 3)
    return ijk @ volume.ct_from_voxel[:3, :3].T + volume.ct_from_voxel[:3, 3]


def _pcd(points, normals=None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    return pc


def register_surface_to_ct(points_tracker, ct_skin, markers_tracker=None, markers_ct=None, voxel_mm: float = 2.0,
                           max_distance_mm: float = 5.0, seed: int = 0) -> SurfaceRegistration:
    """``tracker_from_ct`` aligning the CT skin surface (a :class:`carmnav.ct.Mesh`, CT frame) onto the
    reconstructed surface points (M, 3), tracker frame, mm. Initialised from the marker correspondence when both
    marker sets (tracker frame and CT frame, >= 3 each) are given, else by FPFH features + RANSAC; refined by
    point-to-plane ICP with a Tukey kernel (two rounds: ``max_distance_mm``, then a third of it)."""
    import open3d as o3d

    pts = np.asarray(points_tracker, float).reshape(-1, 3)
    if len(pts) < 100:
        raise InputError(f"surface-to-CT registration needs the reconstructed surface (>= 100 points), got "
                         f"{len(pts)}")
    # ICP source: the partial reconstructed surface; target: the CT's complete skin (ct_from_tracker)
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(ct_skin.vertices, float)))
    dst = dst.voxel_down_sample(voxel_mm)
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_mm, max_nn=30))
    src = _pcd(pts).voxel_down_sample(voxel_mm)
    src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_mm, max_nn=30))
    marker_rms = None
    reg = o3d.pipelines.registration
    if markers_tracker is not None and markers_ct is not None and len(markers_tracker) >= 3 and len(markers_ct) >= 3:
        m = match_markers(np.asarray(markers_tracker, float), np.asarray(markers_ct, float))
        init = m.reference_from_reconstructed  # ct_from_tracker
        marker_rms = m.rms_mm
        how = "markers"
    else:
        feat = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_mm, max_nn=100)
        fs = reg.compute_fpfh_feature(src, feat)
        fd = reg.compute_fpfh_feature(dst, feat)
        o3d.utility.random.seed(seed)
        res = reg.registration_ransac_based_on_feature_matching(
            src, dst, fs, fd, True, 3 * voxel_mm, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(3 * voxel_mm)],
            reg.RANSACConvergenceCriteria(200000, 0.999))
        init = np.asarray(res.transformation)
        how = "fpfh"
    t = init
    for dmax in (max_distance_mm, max_distance_mm / 3):
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=dmax / 2))
        r = reg.registration_icp(src, dst, dmax, t, est, reg.ICPConvergenceCriteria(max_iteration=60))
        t = np.asarray(r.transformation)
    return SurfaceRegistration(np.linalg.inv(t), how, float(r.fitness), float(r.inlier_rmse), marker_rms)
