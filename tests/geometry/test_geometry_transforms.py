"""Rigid transforms: constructors against scipy's Rotation and Rodrigues' formula, inverse, interpolation, checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from carmnav.errors import GeometryError, InputError
from carmnav.geometry import (
    apply,
    apply_direction,
    check_rigid,
    from_axis_angle,
    from_euler,
    from_rotvec,
    interpolate,
    invert,
    make_transform,
    rotation_angle,
    translation,
)

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
unit3 = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 1e-3)
    .map(lambda v: v / np.linalg.norm(v))
)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
rotvec = st.tuples(unit3, st.floats(0, np.pi - 1e-6)).map(lambda a: a[0] * a[1])
rigid = st.tuples(rotvec, vec3).map(lambda a: from_rotvec(a[0], a[1]))


def _rodrigues(axis, theta):
    """Rotation matrix from a unit axis and an angle, written out (independent of scipy)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k


@SETTINGS
@given(rotvec, vec3)
def test_from_rotvec_matches_scipy(rv, t):
    a_from_b = from_rotvec(rv, t)
    np.testing.assert_allclose(a_from_b[:3, :3], Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(a_from_b[:3, 3], t)
    np.testing.assert_array_equal(a_from_b[3], [0, 0, 0, 1])
    assert a_from_b.dtype == np.float64


@SETTINGS
@given(unit3, angle)
def test_from_axis_angle_matches_rodrigues(axis, theta):
    # A non-unit axis must be normalised.
    t = from_axis_angle(axis * 7.5, theta)
    np.testing.assert_allclose(t[:3, :3], _rodrigues(axis, theta), atol=1e-12)
    # The axis is fixed by the rotation; a perpendicular vector turns by theta.
    np.testing.assert_allclose(apply_direction(t, axis), axis, atol=1e-12)


def test_axis_angle_right_handed():
    # +90 deg about +z takes +x to +y (right-handed, active).
    t = from_axis_angle([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(apply(t, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)


@SETTINGS
@given(st.sampled_from(["xyz", "zyx", "ZYX", "XYZ", "zxz", "ZXZ"]), angle, angle, angle, vec3)
def test_from_euler_matches_scipy_and_composition(seq, a, b, c, t):
    m = from_euler(seq, [a, b, c], t)
    np.testing.assert_allclose(m[:3, :3], Rotation.from_euler(seq, [a, b, c]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], t)
    # Independent path: extrinsic 'xyz' is Rz @ Ry @ Rx; intrinsic 'XYZ' is Rx @ Ry @ Rz.
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    rs = [_rodrigues(np.array(axes[ch.lower()], float), ang) for ch, ang in zip(seq, (a, b, c), strict=True)]
    expected = rs[2] @ rs[1] @ rs[0] if seq.islower() else rs[0] @ rs[1] @ rs[2]
    np.testing.assert_allclose(m[:3, :3], expected, atol=1e-12)


@SETTINGS
@given(rigid)
def test_invert_round_trip(a_from_b):
    b_from_a = invert(a_from_b)
    np.testing.assert_allclose(a_from_b @ b_from_a, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(b_from_a @ a_from_b, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(b_from_a, np.linalg.inv(a_from_b), atol=1e-9)


@SETTINGS
@given(rigid, st.floats(0.01, 100))
def test_invert_similarity(a_from_b, s):
    sim = a_from_b.copy()
    sim[:3, :3] *= s
    np.testing.assert_allclose(invert(sim) @ sim, np.eye(4), atol=1e-9)


def test_invert_batch_matches_loop():
    rng = np.random.default_rng(0)
    ts = np.stack([from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100) for _ in range(5)])
    batch = invert(ts)
    for t, inv in zip(ts, batch, strict=True):
        np.testing.assert_allclose(inv, np.linalg.inv(t), atol=1e-12)


@SETTINGS
@given(rigid, rigid, st.lists(vec3, min_size=1, max_size=5))
def test_composition_names_cancel(a_from_b, b_from_c, pts):
    p_c = np.array(pts)
    a_from_c = a_from_b @ b_from_c
    np.testing.assert_allclose(apply(a_from_c, p_c), apply(a_from_b, apply(b_from_c, p_c)), atol=1e-8)
    d = p_c / np.maximum(np.linalg.norm(p_c, axis=1, keepdims=True), 1e-9)
    np.testing.assert_allclose(apply_direction(a_from_c, d), apply_direction(a_from_b, apply_direction(b_from_c, d)),
                               atol=1e-12)


def test_apply_points_and_shapes():
    t = from_axis_angle([0, 0, 1], np.pi / 2, [10, 0, 0])
    np.testing.assert_allclose(apply(t, [1.0, 2.0, 3.0]), [8, 1, 3], atol=1e-12)
    grid = np.zeros((2, 3, 3))
    assert apply(t, grid).shape == (2, 3, 3)
    np.testing.assert_allclose(apply_direction(t, [1.0, 0, 0]), [0, 1, 0], atol=1e-12)  # no translation
    np.testing.assert_allclose(translation([1, 2, 3]), make_transform(np.eye(3), [1, 2, 3]))


@SETTINGS
@given(rigid, rigid, st.floats(0, 1))
def test_interpolate_is_geodesic(t0, t1, s):
    mid = interpolate(t0, t1, s)
    check_rigid(mid)
    rel_total = rotation_angle(invert(t0) @ t1)
    np.testing.assert_allclose(rotation_angle(invert(t0) @ mid), s * rel_total, atol=1e-7)
    np.testing.assert_allclose(rotation_angle(invert(mid) @ t1), (1 - s) * rel_total, atol=1e-7)
    np.testing.assert_allclose(mid[:3, 3], (1 - s) * t0[:3, 3] + s * t1[:3, 3], atol=1e-9)


def test_interpolate_endpoints_and_half():
    t0 = from_rotvec([0, 0, 0.2], [0, 0, 0])
    t1 = from_rotvec([0, 0, 1.0], [10, 20, 30])
    np.testing.assert_allclose(interpolate(t0, t1, 0.0), t0, atol=1e-12)
    np.testing.assert_allclose(interpolate(t0, t1, 1.0), t1, atol=1e-12)
    np.testing.assert_allclose(interpolate(t0, t1, 0.5), from_rotvec([0, 0, 0.6], [5, 10, 15]), atol=1e-12)


@pytest.mark.parametrize("s", [-0.1, 1.5, float("nan")])
def test_interpolate_outside_range(s):
    with pytest.raises(GeometryError, match="interpolation"):
        interpolate(np.eye(4), from_rotvec([0, 0, 1]), s)


@SETTINGS
@given(rotvec)
def test_rotation_angle_matches_scipy(rv):
    np.testing.assert_allclose(rotation_angle(from_rotvec(rv)), Rotation.from_rotvec(rv).magnitude(), atol=1e-9)


@pytest.mark.parametrize("theta", [1e-10, 1e-7, 1e-4, np.pi - 1e-7, np.pi])
def test_rotation_angle_precise_near_ends(theta):
    # arccos((tr - 1) / 2) loses all digits near 0; the angle must stay relatively accurate there.
    got = rotation_angle(from_axis_angle([1, 2, 3], theta))
    np.testing.assert_allclose(got, theta, rtol=1e-6, atol=1e-15)


def test_check_rigid_accepts_and_rejects():
    good = from_rotvec([0.1, 0.2, 0.3], [1, 2, 3])
    np.testing.assert_array_equal(check_rigid(good), good)
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    nan = good.copy()
    nan[0, 3] = np.nan
    bottom = good.copy()
    bottom[3, 0] = 1.0
    cases = {"reflection": reflection, "scaled": scaled, "nan": nan, "bottom": bottom, "shape": np.eye(3),
             "text": [["a"] * 4] * 4}
    for label, bad in cases.items():
        with pytest.raises(GeometryError) as err:
            check_rigid(bad, name="ct_from_thing")
        msg = str(err.value)
        assert "ct_from_thing" in msg and "\n" not in msg, label
        assert isinstance(err.value, InputError)


@pytest.mark.parametrize(
    "call",
    [
        lambda: from_axis_angle([0, 0, 0], 1.0),
        lambda: from_axis_angle([np.nan, 0, 1], 1.0),
        lambda: from_rotvec([np.nan, 0, 0]),
        lambda: from_rotvec([0, 0, 1], [np.inf, 0, 0]),
        lambda: from_euler("xyq", [0, 0, 0]),
        lambda: from_euler("xyz", [0, np.nan, 0]),
    ],
)
def test_constructors_reject_bad_input(call):
    with pytest.raises(GeometryError):
        call()
