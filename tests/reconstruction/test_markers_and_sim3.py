"""Markers (detection, triangulation, matching without correspondence) and the robust Sim3, on synthetic data
made independently of the methods (drawn discs, analytic projections, random rigid motions)."""

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.geometry import from_rotvec
from carmnav.reconstruction import (
    Detection,
    Intrinsics,
    ReconstructionError,
    detect_markers,
    match_markers,
    robust_similarity,
    similarity_from_poses,
    triangulate_markers,
)


def _disc_image(centres, radius, shape=(240, 320), supersample=8):
    """Anti-aliased bright discs on a mid-grey background, by supersampling the exact disc."""
    h, w = shape
    s = supersample
    vv, uu = np.mgrid[0:h * s, 0:w * s]
    u = (uu + 0.5) / s - 0.5
    v = (vv + 0.5) / s - 0.5
    cover = np.zeros((h * s, w * s))
    for cu, cv in centres:
        cover = np.maximum(cover, ((u - cu) ** 2 + (v - cv) ** 2 <= radius**2).astype(float))
    cover = cover.reshape(h, s, w, s).mean(axis=(1, 3))
    img = 90 + cover * (250 - 90)
    return np.repeat(img[..., None], 3, axis=2).astype(np.uint8)


def test_detected_disc_centres_are_the_drawn_ones_in_opencv_pixel_convention():
    centres = [(50.3, 60.7), (200.0, 100.25), (150.6, 190.1)]
    dets = detect_markers(_disc_image(centres, 7.0), 0)
    got = np.array(sorted([d.uv for d in dets], key=lambda x: x[0]))
    assert len(got) == 3
    assert np.max(np.abs(got - np.array(sorted(centres)))) < 0.1
    assert all(d.circularity > 0.8 for d in dets)


def test_an_elongated_blob_is_not_a_marker():
    img = np.full((100, 100, 3), 80, np.uint8)
    img[40:44, 10:90] = 252  # a specular streak
    assert detect_markers(img) == []


def _cameras(n=8):
    """Cameras on an arc, 350 mm from the origin, looking at it (camera frame OpenCV)."""
    poses = {}
    for i, a in enumerate(np.linspace(-0.6, 0.6, n)):
        c = np.array([0.0, 350 * np.sin(a), 350 * np.cos(a)])
        z = -c / np.linalg.norm(c)
        x = np.array([1.0, 0.0, 0.0])
        y = np.cross(z, x)
        t = np.eye(4)
        t[:3, :3] = np.column_stack([x, y, z])
        t[:3, 3] = c
        poses[i] = t
    return poses


def test_triangulation_recovers_points_from_analytic_projections_with_unknown_association():
    k = Intrinsics(640, 480, 560.0, 560.0, 322.5, 237.5, (-0.08, 0.02, 4e-4, -3e-4))
    rng = np.random.default_rng(3)
    pts = rng.uniform([-80, -60, -20], [80, 60, 40], (7, 3))
    poses = _cameras()
    dets = []
    for i, t in poses.items():
        cam = np.linalg.inv(t)
        uv = k.project(pts @ cam[:3, :3].T + cam[:3, 3]) + rng.normal(0, 0.05, (len(pts), 2))
        order = rng.permutation(len(pts))  # the detector does not know which marker is which
        dets += [Detection(i, uv[j], 100.0, 1.0) for j in order]
    got, views, rms = triangulate_markers(dets, k, poses)
    assert len(got) == len(pts) and np.all(views == len(poses)) and np.all(rms < 0.2)
    d = np.linalg.norm(got[:, None] - pts[None], axis=2)
    assert np.max(d.min(axis=1)) < 0.1


def test_matching_finds_the_correspondence_of_a_moved_noisy_subset():
    rng = np.random.default_rng(4)
    ref = rng.uniform(-100, 100, (11, 3))
    sub = np.array([0, 2, 3, 5, 7, 8, 10])
    perm = rng.permutation(len(sub))
    motion = from_rotvec([0.3, -1.2, 2.0], [500.0, -20.0, 900.0])
    rec = ref[sub][perm] @ motion[:3, :3].T + motion[:3, 3] + rng.normal(0, 0.2, (len(sub), 3))
    rec = np.vstack([rec, [10000.0, 0.0, 0.0]])  # a spurious point far from everything
    m = match_markers(rec, ref)
    assert list(m.index[:-1]) == list(sub[perm]) and m.index[-1] == -1
    assert np.allclose(m.reference_from_reconstructed[:3, :3], motion[:3, :3].T, atol=5e-3)
    assert m.rms_mm < 0.5


def test_matching_needs_three_markers():
    with pytest.raises(InputError, match="at least 3"):
        match_markers(np.zeros((2, 3)), np.eye(3))


def test_robust_similarity_recovers_scale_and_pose_despite_an_outlier():
    rng = np.random.default_rng(5)
    poses = _cameras(12)
    c_t = np.array([p[:3, 3] for p in poses.values()]) + rng.normal(0, 0.3, (12, 3))
    c_t[4] += [0.0, 40.0, 0.0]  # one bad tracker reading
    true = from_rotvec([0.2, 0.4, -0.3], [5.0, 6.0, 7.0])
    s = 37.5
    model_from_tracker = np.linalg.inv(true)
    c_m = (np.array([p[:3, 3] for p in poses.values()]) @ model_from_tracker[:3, :3].T + model_from_tracker[:3, 3]) / s
    t, scale, inl, res = robust_similarity(c_t, c_m)
    assert abs(scale / s - 1) < 2e-3 and not inl[4] and inl.sum() == 11 and res[4] > 30


def test_similarity_from_poses_uses_the_tracked_orientations():
    rng = np.random.default_rng(6)
    poses = np.array(list(_cameras(12).values()))
    true_model_from_tracker = from_rotvec([0.5, -0.1, 0.9], [1.0, 2.0, 3.0])
    s = 0.02
    model = np.einsum("ij,njk->nik", true_model_from_tracker, poses)
    model[:, :3, 3] *= s
    tracked = poses.copy()
    for p in tracked:
        p[:3, :3] = from_rotvec(rng.normal(0, 1.7e-3, 3))[:3, :3] @ p[:3, :3]
        p[:3, 3] += rng.normal(0, 0.5, 3)
    t, scale, inl, res = similarity_from_poses(tracked, model)
    rot_err = np.linalg.norm(t[:3, :3] / scale - np.linalg.inv(true_model_from_tracker)[:3, :3])
    assert abs(scale * s - 1) < 3e-3 and rot_err < 2e-3 and inl.all() and res.mean() < 1.5


def test_collinear_camera_centres_are_refused():
    c = np.column_stack([np.linspace(0, 100, 6), np.zeros(6), np.zeros(6)])
    with pytest.raises(ReconstructionError, match="collinear"):
        robust_similarity(c, c / 10)


def test_views_of_a_partly_hidden_disc_are_dropped_from_the_triangulation():
    """Oblique views where the skin hides part of the disc pull its centroid off by pixels (measured on the
    rendered flanks: 1-5 px); those views are dropped and the point comes from the others."""
    k = Intrinsics(640, 480, 560.0, 560.0, 322.5, 237.5, (-0.08, 0.02, 4e-4, -3e-4))
    rng = np.random.default_rng(8)
    p = np.array([12.0, -30.0, 15.0])
    poses = _cameras(8)
    dets = []
    for i, t in poses.items():
        cam = np.linalg.inv(t)
        uv = k.project((cam[:3, :3] @ p + cam[:3, 3])[None])[0] + rng.normal(0, 0.05, 2)
        if i in (0, 1):
            uv = uv + [0.0, 2.5]  # the lower edge of the disc hidden
        dets.append(Detection(i, uv, 100.0, 1.0))
    got, views, rms = triangulate_markers(dets, k, poses)
    naive, _, _ = triangulate_markers(dets, k, poses, reject_px=np.inf)
    assert len(got) == 1 and views[0] == 6 and rms[0] < 0.2
    assert np.linalg.norm(got[0] - p) < 0.1 < np.linalg.norm(naive[0] - p)


def _drifted(poses, deg_per_view):
    """The tracked poses as an SfM model (scale 1/50, another frame) that bends: every further camera is turned
    by ``deg_per_view`` more about the first camera's x axis."""
    frame = from_rotvec([0.3, 0.2, -0.5], [4.0, -2.0, 9.0])
    out = []
    for n, p in enumerate(poses):
        bend = from_rotvec([np.radians(deg_per_view * n), 0.0, 0.0])
        q = frame @ bend @ p
        q[:3, 3] /= 50.0
        out.append(q)
    return np.array(out)


def _angle_residual_deg(tracked, model):
    from carmnav.geometry import rotation_angle

    t, s, _, res = similarity_from_poses(tracked, model)
    rot = t[:3, :3] / s
    ang = [np.degrees(rotation_angle((rot @ m[:3, :3]).T @ p[:3, :3])) for m, p in zip(model, tracked, strict=True)]
    return float(np.sqrt(np.mean(res**2))), float(np.mean(ang))


def test_drift_warning_fires_for_a_bent_model_and_not_for_tracker_noise():
    from carmnav.reconstruction._reconstruct import drift_warning

    rng = np.random.default_rng(9)
    poses = np.array(list(_cameras(16).values()))
    tracked = poses.copy()
    for p in tracked:  # the tracker: 0.5 mm / 0.1 deg per axis
        p[:3, :3] = from_rotvec(rng.normal(0, np.radians(0.1), 3))[:3, :3] @ p[:3, :3]
        p[:3, 3] += rng.normal(0, 0.5, 3)
    assert drift_warning(*_angle_residual_deg(tracked, _drifted(poses, 0.0))) is None
    warn = drift_warning(*_angle_residual_deg(tracked, _drifted(poses, 0.1)))  # 1.5 deg over the sweep
    assert warn is not None and "capture more views" in warn
