"""Projector: pixel-centre convention, projection matrix, back-projected rays, downsampling."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carmnav.errors import GeometryError
from carmnav.geometry import Projector, apply, from_rotvec, invert

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


def _pose(seed=0):
    rng = np.random.default_rng(seed)
    return from_rotvec(rng.normal(size=3), rng.normal(size=3) * 300)


SIZES = [(4, 6), (5, 7), (1, 1), (2, 3), (9, 8)]


@pytest.mark.parametrize("rows, cols", SIZES)
def test_central_beam_hits_principal_point(rows, cols):
    pose = _pose(1)
    p = Projector(1000.0, (rows, cols), (0.3, 0.2), tracker_from_source=pose)
    cu, cv = (cols - 1) / 2, (rows - 1) / 2
    assert p.principal_point_px == (cu, cv)
    for depth in (100.0, 500.0, 1500.0):
        pt = apply(pose, [0.0, 0.0, depth])
        np.testing.assert_allclose(p.project(pt)[0], [cu, cv], atol=1e-9)
    # The detector centre is the geometric centre of the pixel array: half-way between outer edges.
    x0, x1, y0, y1 = p.detector_extent_mm
    np.testing.assert_allclose([x0 + x1, y0 + y1], [0, 0], atol=1e-12)
    np.testing.assert_allclose([x1 - x0, y1 - y0], [cols * 0.2, rows * 0.3])


@pytest.mark.parametrize("rows, cols", SIZES)
def test_known_offset_lands_on_analytic_pixel(rows, cols):
    sdd, sr, sc = 900.0, 0.25, 0.4
    pose = _pose(2)
    p = Projector(sdd, (rows, cols), (sr, sc), tracker_from_source=pose)
    # A point at depth D, offset (dx, dy) from the beam, lands sdd/D * offset away on the detector.
    depth, dx, dy = 600.0, 3.0, -2.0
    uv = p.project(apply(pose, [dx, dy, depth]))[0]
    expected = [(cols - 1) / 2 + dx * sdd / depth / sc, (rows - 1) / 2 + dy * sdd / depth / sr]
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    # The first pixel in memory is at the -x, -y corner; its centre half a pixel inside the edge.
    corner_centre = [(-(cols - 1) / 2) * sc, (-(rows - 1) / 2) * sr, sdd]
    np.testing.assert_allclose(p.project(apply(pose, corner_centre))[0], [0, 0], atol=1e-9)
    last = [((cols - 1) / 2) * sc, ((rows - 1) / 2) * sr, sdd]
    np.testing.assert_allclose(p.project(apply(pose, last))[0], [cols - 1, rows - 1], atol=1e-9)


def test_explicit_principal_point():
    p = Projector(1000.0, (10, 20), (0.5, 0.5), principal_point_px=(3.0, 7.5))
    np.testing.assert_allclose(p.project([0.0, 0.0, 400.0])[0], [3.0, 7.5])
    np.testing.assert_allclose(p.pixel_to_detector_source([[3.0, 7.5]])[0], [0, 0, 1000.0])


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_projection_matrix_agrees_with_project(seed):
    rng = np.random.default_rng(seed)
    pose = _pose(seed)
    p = Projector(rng.uniform(500, 1500), (int(rng.integers(1, 50)), int(rng.integers(1, 50))),
                  tuple(rng.uniform(0.1, 1.0, 2)), principal_point_px=tuple(rng.uniform(0, 50, 2)),
                  tracker_from_source=pose)
    p_src = np.c_[rng.normal(size=(20, 2)) * 50, rng.uniform(50, 1500, 20)]
    p_tr = apply(pose, p_src)
    h = np.c_[p_tr, np.ones(20)] @ p.projection_matrix().T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], p.project(p_tr), rtol=1e-9, atol=1e-9)
    # Independent pinhole: u = cu + f_x x / z in the source frame.
    cu, cv = p.principal_point_px
    sr, sc = p.pixel_spacing_mm
    u = cu + p.sdd_mm * p_src[:, 0] / p_src[:, 2] / sc
    v = cv + p.sdd_mm * p_src[:, 1] / p_src[:, 2] / sr
    np.testing.assert_allclose(p.project(p_tr), np.c_[u, v], rtol=1e-9, atol=1e-8)
    # Depth is the third homogeneous coordinate.
    np.testing.assert_allclose(h[:, 2], p_src[:, 2], rtol=1e-9)


def test_points_behind_source_are_nan():
    pose = _pose(3)
    p = Projector(1000.0, (8, 8), (1.0, 1.0), tracker_from_source=pose)
    uv = p.project(apply(pose, [[0, 0, -10.0], [1, 1, 0.0], [1, 1, 10.0]]))
    assert np.all(np.isnan(uv[:2])) and np.all(np.isfinite(uv[2]))


@pytest.mark.parametrize("rows, cols", [(4, 6), (5, 7)])
def test_rays_reproject_onto_their_pixels(rows, cols):
    pose = _pose(4)
    p = Projector(1100.0, (rows, cols), (0.7, 0.6), principal_point_px=(1.2, 3.4), tracker_from_source=pose)
    origin, d = p.rays()
    np.testing.assert_allclose(origin, pose[:3, 3])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d.shape == (rows * cols, 3)
    uv = p.pixel_grid().reshape(-1, 2)
    # Memory order: v slow, u fast.
    np.testing.assert_array_equal(uv[1], [1, 0])
    for t in (200.0, 900.0, 3000.0):
        np.testing.assert_allclose(p.project(origin + t * d), uv, atol=1e-8)
    # Rays through the detector pixel positions.
    det = p.pixel_to_detector(uv)
    np.testing.assert_allclose(apply(invert(pose), det)[:, 2], 1100.0)
    np.testing.assert_allclose(np.cross(det - origin, d), 0, atol=1e-8)


def test_detector_corners_project_to_outer_pixel_edges():
    p = Projector(1000.0, (4, 6), (0.5, 0.25), tracker_from_source=_pose(5))
    uv = p.project(p.detector_corners())
    np.testing.assert_allclose(uv, [[-0.5, -0.5], [5.5, -0.5], [5.5, 3.5], [-0.5, 3.5]], atol=1e-9)


@pytest.mark.parametrize("rows, cols, factor", [(8, 12, 2), (9, 7, 2), (10, 10, 3), (5, 5, 8), (6, 4, 1)])
def test_downsampled_keeps_field_of_view(rows, cols, factor):
    p = Projector(1000.0, (rows, cols), (0.3, 0.2), principal_point_px=(2.3, 1.7), tracker_from_source=_pose(6))
    q = p.downsampled(factor)
    assert q.size_px == (max(1, rows // factor), max(1, cols // factor))
    np.testing.assert_allclose(q.detector_corners(), p.detector_corners(), atol=1e-9)
    np.testing.assert_allclose(q.detector_extent_mm, p.detector_extent_mm, atol=1e-12)
    # The central beam still lands on the (rescaled) principal point, i.e. the same physical point.
    np.testing.assert_allclose(q.pixel_to_detector([q.principal_point_px]), p.pixel_to_detector([p.principal_point_px]),
                               atol=1e-9)
    if rows % factor == 0 and cols % factor == 0:
        # A coarse pixel centre is the mean of the fine pixel centres it covers.
        fine = p.pixel_to_detector(np.array([[u, v] for v in range(factor) for u in range(factor)], float))
        np.testing.assert_allclose(q.pixel_to_detector([[0.0, 0.0]])[0], fine.mean(axis=0), atol=1e-9)


def test_with_pose_and_magnification():
    p = Projector(1000.0, (4, 4), (1.0, 1.0))
    pose = _pose(7)
    q = p.with_pose(pose)
    np.testing.assert_allclose(q.tracker_from_source, pose)
    assert q.size_px == p.size_px and q.sdd_mm == p.sdd_mm
    np.testing.assert_allclose(q.beam_direction, pose[:3, 2])
    np.testing.assert_allclose(q.magnification_at(apply(pose, [[5, 5, 250.0]])), [4.0])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(sdd_mm=0.0),
        dict(sdd_mm=-5.0),
        dict(sdd_mm=np.nan),
        dict(sdd_mm="far"),
        dict(size_px=(0, 10)),
        dict(size_px=(10,)),
        dict(size_px=7),
        dict(size_px=(100000, 100000)),
        dict(size_px=(10.5, 10)),
        dict(pixel_spacing_mm=(0.0, 1.0)),
        dict(pixel_spacing_mm=(1.0,)),
        dict(pixel_spacing_mm=0.5),
        dict(pixel_spacing_mm=("a", 1.0)),
        dict(principal_point_px=(np.inf, 0.0)),
        dict(principal_point_px=3.0),
        dict(principal_point_px=(1.0, 2.0, 3.0)),
        dict(tracker_from_source=np.diag([1.0, 1, -1, 1])),
    ],
)
def test_bad_projector_rejected(kwargs):
    args = dict(sdd_mm=1000.0, size_px=(10, 10), pixel_spacing_mm=(1.0, 1.0)) | kwargs
    with pytest.raises(GeometryError) as err:
        Projector(**args)
    assert "\n" not in str(err.value)


def test_integral_float_sizes_accepted():
    assert Projector(1000.0, (512.0, 256.0), (0.3, 0.3)).size_px == (512, 256)  # as JSON may give them


def test_bad_downsampling_factor():
    with pytest.raises(GeometryError):
        Projector(1000.0, (4, 4), (1.0, 1.0)).downsampled(0)
