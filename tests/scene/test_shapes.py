"""The scene's solids are closed, outward-facing meshes with their analytic volumes."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.scene import _shapes as S


def _edges_shared_twice(faces) -> bool:
    """Closed and consistently oriented: every directed edge appears once and its reverse once."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = {tuple(x) for x in e.tolist()}
    return len(directed) == len(e) and all((b, a) in directed for a, b in directed)


def test_box_volume_and_closed():
    v, f = S.box([-1.0, 2.0, 3.0], [4.0, 5.0, 10.0])
    assert S.mesh_volume(v, f) == pytest.approx(5 * 3 * 7)
    assert _edges_shared_twice(f)


@pytest.mark.parametrize("n", [3, 8, 24])
def test_cylinder_is_the_ngon_prism(n):
    r, z0, z1 = 30.0, -5.0, 45.0
    v, f = S.cylinder(r, z0, z1, n=n)
    assert S.mesh_volume(v, f) == pytest.approx(n / 2 * r ** 2 * np.sin(2 * np.pi / n) * (z1 - z0))
    assert _edges_shared_twice(f)


def test_capsule_volume_close_to_analytic_and_below_it():
    r, length = 40.0, 250.0
    v, f = S.capsule([10.0, 20.0, 30.0], [10.0 + length, 20.0, 30.0], r, n=48, n_lat=16)
    exact = np.pi * r ** 2 * length + 4 / 3 * np.pi * r ** 3
    vol = S.mesh_volume(v, f)
    assert 0.98 * exact < vol < exact  # inscribed polygons: a little below
    assert _edges_shared_twice(f)
    # every vertex lies on the capsule surface: distance to the axis segment equals r
    t = np.clip((v[:, 0] - 10.0) / length, 0, 1)
    closest = np.column_stack([10.0 + t * length, np.full(len(v), 20.0), np.full(len(v), 30.0)])
    assert np.allclose(np.linalg.norm(v - closest, axis=1), r, atol=1e-9)


def test_pyramid_volume_is_base_times_height_over_three():
    corners = np.array([[-10.0, -20, 100], [10, -20, 100], [10, 20, 100], [-10, 20, 100]])
    v, f = S.pyramid([0, 0, 0], corners)
    assert S.mesh_volume(v, f) == pytest.approx(20 * 40 * 100 / 3)
    assert _edges_shared_twice(f)


def test_cone_fan_volume():
    n, r, h = 48, 115.0, 968.0
    v, f = S.cone_fan([0, 0, 0], [0, 0, h], r, n=n)
    assert S.mesh_volume(v, f) == pytest.approx(n / 2 * r ** 2 * np.sin(2 * np.pi / n) * h / 3)
    assert _edges_shared_twice(f)


def test_tube_arc_volume_matches_the_swept_section():
    # a rectangular section swept along a circular arc: volume = angle * R * (2 w) * (2 d) (Pappus), up to the
    # chords of the polygonal arc
    R, w, d, a0, a1 = 500.0, 45.0, 60.0, np.pi / 2, 3 * np.pi / 2
    v, f = S.tube_arc([0, 0, 0], R, a0, a1, w, d, n=200)
    assert S.mesh_volume(v, f) == pytest.approx((a1 - a0) * R * 2 * w * 2 * d, rel=1e-3)
    assert _edges_shared_twice(f)


def test_decimate_keeps_the_shape_within_its_cell():
    """Vertex clustering of a finely tessellated sphere: at most max_faces, the volume close to the sphere's
    4/3 pi r^3, every vertex within the cube's diagonal of the sphere, outward winding kept."""
    from scipy.spatial import ConvexHull

    from carmnav.scene import decimate, mesh_volume

    rng = np.random.default_rng(0)
    r = 80.0
    p = rng.normal(size=(6000, 3))
    p = r * p / np.linalg.norm(p, axis=1, keepdims=True)
    hull = ConvexHull(p)
    f = hull.simplices.copy()
    flip = np.einsum("ij,ij->i", np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), p[f].mean(axis=1)) < 0
    f[flip] = f[flip][:, ::-1]
    assert len(f) > 10000
    v2, f2, cell = decimate(p, f, 2000)
    assert 500 < len(f2) <= 2000 and cell > 0 and len(v2) < len(p)
    assert abs(np.linalg.norm(v2, axis=1) - r).max() <= np.sqrt(3) * cell
    sphere = 4 / 3 * np.pi * r**3
    assert abs(mesh_volume(v2, f2) - sphere) < 0.05 * sphere  # positive: still outward
    v3, f3, c3 = decimate(p, f, len(f))  # small enough already: unchanged
    assert c3 == 0 and v3 is not None and np.array_equal(f3, f)
