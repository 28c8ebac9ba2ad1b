import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from carmnav.registration import cov_about_origin, offset_params, perturb, random_offsets
from carmnav.registration._optimise import cma_es, levenberg_marquardt


def test_perturb_rotates_about_the_centre_and_inverts():
    rng = np.random.default_rng(3)
    ref = np.eye(4)
    ref[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    ref[:3, 3] = rng.normal(size=3) * 50
    c = np.array([10.0, -20.0, 300.0])
    x = np.r_[0.1, -0.05, 0.2, 3.0, -1.0, 2.0]
    pose = perturb(ref, x, c)
    # The point of the CT that sits at c moves by the translation only.
    p_ct = np.linalg.solve(ref, np.r_[c, 1])
    assert np.allclose((pose @ p_ct)[:3], c + x[3:], atol=1e-9)
    assert np.allclose(offset_params(pose, ref, c), x, atol=1e-12)


def test_covariance_about_origin_matches_linearised_map():
    c = np.array([30.0, -40.0, 250.0])
    ref = np.eye(4)
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    cov_c = a @ a.T * 1e-6
    xs = rng.multivariate_normal(np.zeros(6), cov_c, 20000)
    # Independent: the same poses re-expressed about the origin by offset_params, then their sample covariance.
    xo = np.array([offset_params(perturb(ref, x, c), ref, np.zeros(3)) for x in xs])
    want = cov_about_origin(cov_c, c)
    sd = np.sqrt(np.diag(want))
    assert np.allclose(np.cov(xo.T) / np.outer(sd, sd), want / np.outer(sd, sd), atol=0.03)


def test_random_offsets_within_bounds_and_seeded():
    o = random_offsets(200, 20.0, 10.0, seed=5)
    assert np.all(np.linalg.norm(o[:, 3:], axis=1) <= 20.0 + 1e-9)
    assert np.all(np.rad2deg(np.linalg.norm(o[:, :3], axis=1)) <= 10.0 + 1e-9)
    assert np.linalg.norm(o[:, 3:], axis=1).max() > 15.0
    assert np.array_equal(o, random_offsets(200, 20.0, 10.0, seed=5))


def test_levenberg_marquardt_solves_a_nonlinear_least_squares():
    target = np.r_[1.0, -2.0, 0.5, 3.0, 0.0, -1.0]
    t = np.linspace(0, 1, 30)

    def residual(xb):
        xb = np.atleast_2d(xb)
        return np.stack([(np.sin(x * 0.3 + t[:, None]) - np.sin(target * 0.3 + t[:, None])).ravel() for x in xb])

    x, cost, it, (jac, r) = levenberg_marquardt(residual, np.zeros(6), h=1e-4, lower=np.full(6, -10),
                                                upper=np.full(6, 10), max_iterations=50, tol=1e-9)
    assert np.allclose(x, target, atol=1e-5)
    assert cost < 1e-10


def test_cma_es_finds_a_shifted_minimum():
    target = np.r_[3.0, -2.0, 1.0, 0.5, -4.0, 2.0]
    x, c = cma_es(lambda xs: ((xs - target) ** 2).sum(axis=1), np.zeros(6), sigma0=2.0,
                  lower=np.full(6, -10), upper=np.full(6, 10), generations=80, rng=0)
    assert np.allclose(x, target, atol=0.05)
    assert c == pytest.approx(((x - target) ** 2).sum())
