"""Kabsch / Umeyama fitting: exact recovery, weights, noise against scipy's align_vectors, degenerate input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from carmnav.errors import GeometryError
from carmnav.geometry import apply, check_rigid, fit_rigid, fit_similarity, from_rotvec

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


def _random_rigid(rng):
    return from_rotvec(rng.normal(size=3), rng.normal(size=3) * 200)


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.integers(3, 40))
def test_fit_rigid_recovers_exact_transform(seed, n):
    rng = np.random.default_rng(seed)
    a_from_b = _random_rigid(rng)
    p_b = rng.normal(size=(n, 3)) * 50
    p_a = apply(a_from_b, p_b)
    np.testing.assert_allclose(fit_rigid(p_a, p_b), a_from_b, atol=1e-8)


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 20))
def test_fit_similarity_recovers_scale(seed, scale):
    rng = np.random.default_rng(seed)
    a_from_b = _random_rigid(rng)
    p_b = rng.normal(size=(10, 3)) * 30
    p_a = scale * (p_b @ a_from_b[:3, :3].T) + a_from_b[:3, 3]
    t, s = fit_similarity(p_a, p_b)
    np.testing.assert_allclose(s, scale, rtol=1e-9)
    np.testing.assert_allclose(t[:3, :3] / s, a_from_b[:3, :3], atol=1e-9)
    np.testing.assert_allclose(apply(t, p_b), p_a, atol=1e-7)


def test_fit_rigid_noisy_matches_scipy_align_vectors():
    # Independent path: scipy's align_vectors solves the same weighted Wahba problem on centred points.
    rng = np.random.default_rng(1)
    a_from_b = _random_rigid(rng)
    p_b = rng.normal(size=(30, 3)) * 40
    w = rng.uniform(0.1, 3.0, size=30)
    p_a = apply(a_from_b, p_b) + rng.normal(size=(30, 3)) * 0.5
    t = fit_rigid(p_a, p_b, weights=w)
    check_rigid(t)
    mu_a = w @ p_a / w.sum()
    mu_b = w @ p_b / w.sum()
    rot, _ = Rotation.align_vectors(p_a - mu_a, p_b - mu_b, weights=w)
    np.testing.assert_allclose(t[:3, :3], rot.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(t[:3, 3], mu_a - rot.as_matrix() @ mu_b, atol=1e-7)
    # Least squares: the fitted residual is no worse than the true transform's.
    def cost(m):
        return np.sum(w * np.sum((apply(m, p_b) - p_a) ** 2, axis=1))

    assert cost(t) <= cost(a_from_b) + 1e-9


def test_weights_exclude_outliers():
    rng = np.random.default_rng(2)
    a_from_b = _random_rigid(rng)
    p_b = rng.normal(size=(12, 3)) * 40
    p_a = apply(a_from_b, p_b)
    p_a[:3] += rng.normal(size=(3, 3)) * 100  # gross outliers
    w = np.ones(12)
    w[:3] = 0
    np.testing.assert_allclose(fit_rigid(p_a, p_b, weights=w), a_from_b, atol=1e-8)
    assert not np.allclose(fit_rigid(p_a, p_b), a_from_b, atol=1e-3)  # the weights matter
    # Integer weights equal repeated points.
    w2 = np.array([2, 1, 1, 3, 1, 1, 1, 1, 1, 1, 1, 1])
    rep = np.repeat(np.arange(12), w2)
    np.testing.assert_allclose(fit_rigid(p_a, p_b, weights=w2), fit_rigid(p_a[rep], p_b[rep]), atol=1e-9)


def test_planar_points_give_a_rotation_not_a_reflection():
    rng = np.random.default_rng(3)
    a_from_b = _random_rigid(rng)
    p_b = np.c_[rng.normal(size=(8, 2)) * 30, np.zeros(8)]  # coplanar
    t = fit_rigid(apply(a_from_b, p_b), p_b)
    np.testing.assert_allclose(t, a_from_b, atol=1e-8)
    # Mirrored data: the best proper rotation, never det -1.
    mirrored = p_b * [1, 1, -1] + [0, 0, 5]
    t2 = fit_rigid(mirrored + rng.normal(size=(8, 3)), rng.normal(size=(8, 3)) * 10)
    assert np.linalg.det(t2[:3, :3]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "p_a, p_b, w",
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), None),  # too few points
        (np.zeros((4, 3)), np.zeros((5, 3)), None),  # mismatched
        (np.zeros((4, 2)), np.zeros((4, 2)), None),  # 2D
        (np.full((4, 3), np.nan), np.zeros((4, 3)), None),
        (np.ones((4, 3)), np.ones((4, 3)), [-1, 1, 1, 1]),
        (np.ones((4, 3)), np.ones((4, 3)), [0, 0, 0, 0]),
    ],
)
def test_fit_rejects_bad_input(p_a, p_b, w):
    with pytest.raises(GeometryError):
        fit_rigid(p_a, p_b, weights=w)


def test_similarity_of_identical_points_rejected():
    with pytest.raises(GeometryError, match="identical"):
        fit_similarity(np.random.default_rng(0).normal(size=(4, 3)), np.ones((4, 3)))
