"""The whole stage on a small simulated sweep (16 views at 512x384 of the textured phantom along the default
-45..50 deg sweep with the cart moving sideways): rendered once per module, reconstructed once, judged against
the simulation's ground truth (true camera poses, marker centres, skin surface, the phantom's pose). The
reconstruction sees only the images, the tracker's noisy poses and the intrinsics."""

import json

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.geometry import invert
from carmnav.reconstruction import (
    CaptureConfig,
    ReconstructionError,
    detect_markers,
    evaluate,
    reconstruct,
    simulate_capture,
)

pytest.importorskip("open3d")
pytest.importorskip("pycolmap")
pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def phantom():
    from carmnav.phantom import make_phantom

    return make_phantom(0)


@pytest.fixture(scope="module")
def capture(phantom):
    return simulate_capture(phantom, CaptureConfig(n_images=16, width=512, height=384, seed=3))


@pytest.fixture(scope="module")
def model(capture, phantom):
    return reconstruct(capture.images, capture.tracked, capture.intrinsics,
                       marker_set=(capture.marker_ids, capture.markers_tracker), ct=phantom.volume)


@pytest.fixture(scope="module")
def scores(model, capture):
    return evaluate(model, capture)


def test_rendered_markers_land_on_their_analytic_pixels(capture):
    """The bright discs' centres are where the intrinsics (with distortion) put the true marker centres."""
    k = capture.intrinsics
    errs = []
    for i in (0, 5, 9):
        cam = invert(capture.tracker_from_camera[i])
        p_cam = capture.markers_tracker @ cam[:3, :3].T + cam[:3, 3]
        uv = k.project(p_cam)
        for d in detect_markers(capture.images[i], i):
            j = np.argmin(np.linalg.norm(uv - d.uv, axis=1))
            errs.append(np.linalg.norm(uv[j] - d.uv))
    errs = np.array(errs)
    assert len(errs) >= 12
    # a sphere's silhouette centre sits slightly off its centre's projection; the markers facing the camera agree
    assert np.median(errs) < 0.3 and np.percentile(errs, 75) < 0.6


def test_tracker_noise_is_what_was_asked(capture):
    d = capture.tracked[:, :3, 3] - capture.tracker_from_camera[:, :3, 3]
    assert 0.2 < np.sqrt(np.mean(d**2)) < 0.9  # sigma 0.5 mm per axis, 30 samples
    assert not np.allclose(capture.tracked, capture.tracker_from_camera)


def test_every_view_is_registered_and_the_cameras_are_refined(model, scores):
    assert model.report["sfm"]["registered"] == 16
    # the tracker's own error is 0.87 mm rms (3D). At this small size the wide sweep's SfM bends a little: 0.71 mm
    # and 0.11 deg mean measured here (the plain -35..35 deg sweep: 0.45 mm, 0.07 deg; the benchmark's 24 views at
    # 800x600: about 0.2 mm, 0.03 deg)
    assert scores["cameras"]["centre_error_mm_mean"] < 0.8
    assert scores["cameras"]["angle_error_deg_mean"] < 0.15
    assert 0.3 < model.report["sim3"]["centre_residual_mm"]["rms"] < 1.5
    assert model.report["warnings"] == []  # no drift warning on a good sweep


def test_marker_distances_as_the_papers_fig14(scores):
    m = scores["markers"]
    assert m["found"] == 11  # the flank markers too (the wide sweep with the cart moving sideways)
    assert m["distance_error_mm_mean"] < 0.5 and m["distance_error_mm_max"] < 1.0  # paper: 2.16 mm mean
    assert max(m["position_error_mm"].values()) < 2.5  # every named marker is the right one


def test_dense_cloud_lies_on_the_true_skin(scores):
    d = scores["dense"]
    assert d["skin_points"] > 20000
    assert d["distance_mm_median"] < 0.8 and d["distance_mm_p90"] < 2.0
    assert d["coverage_visible_skin"] > 0.6  # of the skin that >= 2 cameras see unoccluded, within 1.5 mm


def test_surface_to_ct_initial_pose_is_within_the_capture_range(scores, model):
    s = scores["surface_to_ct"]
    assert s["translation_error_mm"] < 5.0 and s["rotation_error_deg"] < 3.0
    assert model.report["surface_to_ct"]["init"] == "markers"


def test_saved_model_folder(model, tmp_path):
    from carmnav.ct import read_ply

    out = model.save(tmp_path / "model")
    for f in ("points.ply", "mesh.ply", "markers.json", "report.json", "cameras.json", "tracker_from_ct.json"):
        assert (out / f).is_file(), f
    pts = read_ply(out / "points.ply")
    assert len(pts.vertices) == len(model.points)
    assert np.allclose(pts.vertices, model.points, atol=1e-3)  # float32 on disk
    markers = json.loads((out / "markers.json").read_text())
    assert markers["frame"] == "tracker" and len(markers["markers"]) == len(model.markers)
    with pytest.raises(InputError, match="not empty"):
        model.save(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]  # no temporary folder left behind


def test_a_failing_write_leaves_no_model_folder(model, tmp_path, monkeypatch):
    import carmnav.io

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(carmnav.io, "write_json", boom)
    with pytest.raises(OSError):
        model.save(tmp_path / "m")
    assert list(tmp_path.iterdir()) == []


def test_bad_input_is_refused_before_any_work(capture):
    ims, poses, k = capture.images, capture.tracked, capture.intrinsics
    with pytest.raises(ReconstructionError, match="at least"):
        reconstruct(ims[:3], poses[:3], k)
    with pytest.raises(InputError, match="poses"):
        reconstruct(ims, poses[:-1], k)
    line = poses.copy()
    line[:, :3, 3] = np.linspace(0, 1, len(poses))[:, None] * [100.0, 0.0, 0.0]
    with pytest.raises(ReconstructionError, match="line"):
        reconstruct(ims, line, k)
    with pytest.raises(InputError, match="intrinsics"):
        reconstruct([im[:, :-1] for im in ims], poses, k)


def test_featureless_images_give_a_clear_error(capture):
    grey = [np.full_like(im, 128) for im in capture.images[:6]]
    with pytest.raises(ReconstructionError, match="texture"):
        reconstruct(grey, capture.tracked[:6], capture.intrinsics, dense=False)
