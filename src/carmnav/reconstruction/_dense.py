"""Dense points on the CPU: OpenCV StereoSGBM on rectified pairs of neighbouring views (refined poses, tracker
frame), fused where several pairs agree, cleaned with Open3D; a Poisson mesh; distances to a reference surface."""

from __future__ import annotations

import numpy as np

from carmnav.reconstruction._intrinsics import Intrinsics

__all__ = ["dense_points", "stereo_pairs", "fuse_points", "poisson_mesh", "surface_distances", "visible_coverage"]


def _pair_points(img_a, img_b, intrinsics: Intrinsics, tracker_from_a, tracker_from_b, depth_range_mm,
                 block=5, _swapped=False):
    """(N, 3) tracker-frame points and (N, 3) uint8 colours of one rectified pair by semi-global matching (the
    disparity map of the first view; the pair is swapped when the second camera lies on the wrong side)."""
    import cv2

    k = intrinsics.K
    dist = np.array(intrinsics.distortion, float)
    b_from_a = np.linalg.inv(tracker_from_b) @ tracker_from_a
    size = (intrinsics.width, intrinsics.height)
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(k, dist, k, dist, size, b_from_a[:3, :3].copy(),
                                                b_from_a[:3, 3].reshape(3, 1).copy(),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    vertical = abs(p2[1, 3]) > abs(p2[0, 3])
    if (p2[1, 3] if vertical else p2[0, 3]) > 0 and not _swapped:
        return _pair_points(img_b, img_a, intrinsics, tracker_from_b, tracker_from_a, depth_range_mm, block, True)
    m1 = cv2.initUndistortRectifyMap(k, dist, r1, p1, size, cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(k, dist, r2, p2, size, cv2.CV_32FC1)
    ra = cv2.remap(img_a, *m1, cv2.INTER_LINEAR)
    rb = cv2.remap(img_b, *m2, cv2.INTER_LINEAR)
    ga, gb = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (ra, rb))
    if vertical:  # rectified along columns: transpose so that SGBM searches along image rows
        ga, gb = ga.T.copy(), gb.T.copy()
    f_b = abs(p2[1, 3] if vertical else p2[0, 3])  # rectified focal length times baseline, px mm
    d_lo = int(np.floor(f_b / depth_range_mm[1] / 16) * 16)
    num_disp = int(max(16, np.ceil((f_b / depth_range_mm[0] - d_lo) / 16) * 16))
    span = (size[1] if vertical else size[0]) - block
    num_disp = min(num_disp, (span - d_lo) // 16 * 16)
    if num_disp < 16:  # the pair is too far apart for this image size
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    sgbm = cv2.StereoSGBM_create(minDisparity=d_lo, numDisparities=num_disp, blockSize=block, P1=8 * block * block,
                                 P2=32 * block * block, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(ga, gb).astype(np.float32) / 16.0
    if vertical:
        disp = disp.T.copy()
    valid = cv2.remap(np.full(size[::-1], 255, np.uint8), *m1, cv2.INTER_NEAREST) > 0
    ok = (disp > d_lo + 0.5) & valid
    pts = cv2.reprojectImageTo3D(disp, q)[ok]
    col = ra[ok]
    finite = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0)
    pts, col = pts[finite], col[finite]
    cam = pts @ r1  # p_camera = R1^T p_rectified (R1 = rectified_from_camera)
    return cam @ tracker_from_a[:3, :3].T + tracker_from_a[:3, 3], col


def stereo_pairs(tracker_from_camera: dict, baselines_deg=(5.0, 10.0), max_angle_deg: float = 20.0):
    """Pairs (i, j), i < j along the sweep, two per view: for each angle of ``baselines_deg`` the next view whose
    viewing direction is at least that far away (a short baseline matches more, a long one is more precise), if
    within ``max_angle_deg`` (enough overlap to match)."""
    idx = sorted(tracker_from_camera)
    pairs = []
    for k, i in enumerate(idx):
        zi = tracker_from_camera[i][:3, 2]
        for base in baselines_deg:
            for j in idx[k + 1:]:
                ang = np.degrees(np.arccos(np.clip(zi @ tracker_from_camera[j][:3, 2], -1, 1)))
                if ang >= base:
                    if ang <= max_angle_deg and (i, j) not in pairs:
                        pairs.append((i, j))
                    break
    return pairs


def dense_points(images, intrinsics: Intrinsics, tracker_from_camera: dict, depth_range_mm, pairs=None,
                 max_pairs: int = 80):
    """Per-pair SGBM clouds of ``pairs`` (default :func:`stereo_pairs`; indices of ``tracker_from_camera``), the
    disparity search set by ``depth_range_mm`` (near, far from the cameras, e.g. from the sparse SfM points).
    Returns a list of ((N, 3) points, (N, 3) colours), tracker frame, mm."""
    pairs = stereo_pairs(tracker_from_camera) if pairs is None else pairs
    out = []
    for a, b in pairs[:max_pairs]:
        p, c = _pair_points(images[a], images[b], intrinsics, tracker_from_camera[a], tracker_from_camera[b],
                            depth_range_mm)
        depth = np.linalg.norm(p - tracker_from_camera[a][:3, 3], axis=1)
        keep = (depth > depth_range_mm[0]) & (depth < depth_range_mm[1])
        out.append((p[keep], c[keep]))
    return out


def _group_ids(keys: np.ndarray) -> np.ndarray:
    """Dense ids 0..G-1 of equal ``keys`` (int64), by one sort (np.unique's hash path is slow here)."""
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    grp = np.cumsum(np.r_[True, sk[1:] != sk[:-1]]) - 1
    inv = np.empty(len(keys), np.int64)
    inv[order] = grp
    return inv


def fuse_points(clouds, voxel_mm: float = 1.0, min_pairs: int = 2):
    """Fuse per-pair clouds: keep voxels (``voxel_mm``) that at least ``min_pairs`` pairs hit, their mean point
    and colour; then Open3D statistical outlier removal and normals. Returns (points, colours, normals)."""
    import open3d as o3d

    pts = np.concatenate([c[0] for c in clouds]) if clouds else np.zeros((0, 3))
    cols = np.concatenate([c[1] for c in clouds]).astype(float) if clouds else np.zeros((0, 3))
    pair = np.concatenate([np.full(len(c[0]), i) for i, c in enumerate(clouds)]) if clouds else np.zeros(0, int)
    if len(pts) == 0:
        return pts, cols.astype(np.uint8), pts.copy()
    ijk = np.floor(pts / voxel_mm).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    inv = _group_ids(keys)
    nvox = inv.max() + 1
    # distinct pairs per voxel
    vp = np.sort(inv * (len(clouds) + 1) + pair)
    vp = vp[np.r_[True, vp[1:] != vp[:-1]]]
    support = np.bincount(vp // (len(clouds) + 1), minlength=nvox)
    cnt = np.bincount(inv, minlength=nvox)
    mean = np.column_stack([np.bincount(inv, pts[:, k], nvox) for k in range(3)]) / cnt[:, None]
    mcol = np.column_stack([np.bincount(inv, cols[:, k], nvox) for k in range(3)]) / cnt[:, None]
    keep = support >= min_pairs
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mean[keep]))
    pc.colors = o3d.utility.Vector3dVector(mcol[keep] / 255.0)
    if len(pc.points) > 50:
        pc, _ = pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel_mm, max_nn=30))
    p = np.asarray(pc.points)
    n = np.asarray(pc.normals) if pc.has_normals() else np.zeros_like(p)
    return p, (np.asarray(pc.colors) * 255).round().astype(np.uint8), n


def poisson_mesh(points, normals, cameras_centre, depth: int = 8, density_quantile: float = 0.05):
    """Screened Poisson mesh (Open3D) of an oriented cloud (normals turned towards ``cameras_centre``), trimmed
    where the density is lowest. Returns (vertices (V, 3), faces (F, 3))."""
    import open3d as o3d

    if len(points) < 100:
        return np.zeros((0, 3)), np.zeros((0, 3), int)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    n = np.asarray(normals, float).copy()
    flip = np.sum(n * (np.asarray(cameras_centre) - points), axis=1) < 0
    n[flip] *= -1
    pc.normals = o3d.utility.Vector3dVector(n)
    # One thread: Open3D's multi-threaded Poisson (PoissonRecon's OpenMP loops) crashes the process now and then
    # with a segfault when the CPUs are saturated (isl-org/Open3D#6828, #7229); seen here in libOpen3D under the
    # test suite. One thread is also deterministic.
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, n_threads=1)
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    # drop the Poisson skirt far from any point
    v = np.asarray(mesh.vertices)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(v)
    mesh.remove_vertices_by_mask(d > 3.0)
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def surface_distances(points, vertices, faces) -> np.ndarray:
    """Unsigned distance (mm) of each point to a triangle mesh (Open3D RaycastingScene)."""
    import open3d as o3d

    if len(points) == 0:
        return np.zeros(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(float)


def visible_coverage(points, vertices, faces, camera_centres, tol_mm: float = 1.5, min_views: int = 2,
                     facing: float = 0.3):
    """Fraction of the reference surface's vertices seen unoccluded, facing (cos > ``facing``), by at least
    ``min_views`` cameras that have a cloud point within ``tol_mm``. Returns (coverage, number visible)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, float)
    f = np.asarray(faces)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(v.astype(np.float32), f.astype(np.uint32))
    # vertex normals from the faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    seen = np.zeros(len(v), int)
    for c in camera_centres:
        d = c - v
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        front = np.sum(d * vn, axis=1) > facing
        start = v + d * 0.05
        rays = np.concatenate([start, d], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        seen += front & (t >= dist - 0.1)
    vis = seen >= min_views
    if not vis.any() or len(points) == 0:
        return 0.0, int(vis.sum())
    dd, _ = cKDTree(points).query(v[vis])
    return float(np.mean(dd <= tol_mm)), int(vis.sum())
