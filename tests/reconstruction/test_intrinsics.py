"""Intrinsics: projection against OpenCV (a peer library), rays back through the pixels, the JSON format."""

import json

import numpy as np
import pytest

from carmnav.errors import FormatError, InputError
from carmnav.reconstruction import (
    Intrinsics,
    default_intrinsics,
    read_camera_poses,
    read_intrinsics,
    write_camera_poses,
    write_intrinsics,
)

cv2 = pytest.importorskip("cv2")


def test_project_matches_opencv_projectpoints():
    k = default_intrinsics(640, 480)
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-150, 150, 50), rng.uniform(-110, 110, 50), rng.uniform(250, 450, 50)])
    ours = k.project(p)
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k.K, np.array(k.distortion))
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-9


def test_point_on_optical_axis_lands_on_principal_point_and_rays_invert_projection():
    k = Intrinsics(800, 600, 700.0, 710.0, 401.3, 298.2, (-0.1, 0.03, 1e-3, -5e-4))
    assert np.allclose(k.project([[0.0, 0.0, 500.0]]), [[401.3, 298.2]])
    uv = np.array([[0.0, 0.0], [799.0, 599.0], [123.4, 456.7], [401.3, 10.0]])
    d = k.rays(uv)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.max(np.abs(k.project(d * 321.0) - uv)) < 1e-6  # every point on the ray lands on its pixel


def test_colmap_principal_point_is_shifted_half_a_pixel():
    k = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    fx, fy, cx, cy, *dist = k.colmap_params()
    assert (cx, cy) == (320.0, 240.0) and fx == fy == 500.0 and dist == [0.0] * 4


def test_intrinsics_and_poses_files_round_trip(tmp_path):
    k = default_intrinsics(320, 240)
    assert read_intrinsics(write_intrinsics(tmp_path / "K.json", k)) == k
    poses = np.stack([np.eye(4)] * 2)
    poses[1, :3, 3] = [1.0, 2.0, 3.0]
    names, back = read_camera_poses(write_camera_poses(tmp_path / "p.json", ["a.png", "b.png"], poses))
    assert names == ["a.png", "b.png"] and np.allclose(back, poses)


def test_docs_example_intrinsics_parse(tmp_path):
    path = tmp_path / "K.json"
    path.write_text('{"version": 1, "model": "OPENCV", "width": 1280, "height": 720, "fx": 1000.0, "fy": 1000.0,'
                    ' "cx": 639.5, "cy": 359.5, "distortion": [-0.05, 0.01, 0.0, 0.0]}')
    k = read_intrinsics(path)
    assert k.width == 1280 and k.distortion == (-0.05, 0.01, 0.0, 0.0)


@pytest.mark.parametrize("bad", [{"model": "FISHEYE"}, {"fx": -1.0}, {"distortion": [0.1]}, {"width": 4}])
def test_bad_intrinsics_are_refused(tmp_path, bad):
    data = {"version": 1, "model": "OPENCV", "width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5,
            "cy": 23.5, "distortion": [0, 0, 0, 0], **bad}
    (tmp_path / "K.json").write_text(json.dumps(data))
    with pytest.raises(InputError):
        read_intrinsics(tmp_path / "K.json")


def test_poses_file_with_a_non_rigid_matrix_is_refused(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"version": 1, "frame": "tracker", "images": [
        {"file": "a.png", "tracker_from_camera": (2 * np.eye(4)).tolist()}]}))
    with pytest.raises(FormatError):
        read_camera_poses(tmp_path / "p.json")
