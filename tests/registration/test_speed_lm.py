"""The second speed change of issue 10: Levenberg-Marquardt stops after a rejected step that is below the tolerance,
forward-difference Jacobians (an option, measured and not the default), a stage reuses a pose it rendered in its
last batches, and one view's coarse depth profile at the finest Levenberg-Marquardt level."""

import numpy as np

from carmnav.drr import render
from carmnav.registration import as_views, prepared_volume, register
from carmnav.registration._metrics import get_metric
from carmnav.registration._optimise import fd_jacobian, levenberg_marquardt
from carmnav.registration._register import _Stage


def _noisy_problem(seed=0, ripple=0.0):
    """A least-squares problem whose minimum has a nonzero residual (as every image registration's has); ``ripple``
    adds a small fast oscillation in x (a rendered image is not smooth at the finest scale), so that near the
    minimum Gauss-Newton steps get rejected."""
    rng = np.random.default_rng(seed)
    target = np.r_[1.0, -2.0, 0.5, 3.0, 0.0, -1.0]
    t = np.linspace(0, 1, 40)
    noise = 0.05 * rng.standard_normal((6, 40)).ravel()
    calls = []

    def residual(xb):
        xb = np.atleast_2d(xb)
        calls.append(len(xb))
        return np.stack([(np.sin(x * 0.3 + t[:, None]) - np.sin(target * 0.3 + t[:, None])).ravel() + noise
                         + ripple * np.sin(300.0 * x.sum()) for x in xb])

    return residual, calls


def test_forward_jacobian_against_the_analytic_one():
    a = np.array([[1.0, 2.0], [0.5, -1.0], [3.0, 0.0]])

    def lin(xb):
        return np.atleast_2d(xb) @ a.T

    def quad(xb):
        xb = np.atleast_2d(xb)
        return np.stack([xb[:, 0] ** 2, xb[:, 0] * xb[:, 1], xb[:, 1] ** 2], axis=1)

    x, h = np.array([0.7, -0.4]), 1e-3
    r0, j = fd_jacobian(lin, x, h, forward=True)
    assert np.allclose(r0, a @ x) and np.allclose(j, a, atol=1e-9)  # exact for a linear residual
    _, j_given = fd_jacobian(lin, x, h, forward=True, r0=a @ x)
    assert np.allclose(j_given, a, atol=1e-9)
    # a quadratic: the forward difference's error is h/2 times the second derivative, the central one's is zero
    j_true = np.array([[2 * x[0], 0.0], [x[1], x[0]], [0.0, 2 * x[1]]])
    _, jf = fd_jacobian(quad, x, h, forward=True)
    _, jc = fd_jacobian(quad, x, h)
    assert np.allclose(jc, j_true, atol=1e-10)
    assert np.allclose(jf - j_true, [[h, 0.0], [0.0, 0.0], [0.0, h]], atol=1e-10)


def test_stop_on_small_rejected_ends_within_the_tolerance_with_fewer_evaluations():
    kw = {"h": 1e-2, "lower": np.full(6, -10), "upper": np.full(6, 10), "max_iterations": 30, "tol": 1e-2}
    res_a, calls_a = _noisy_problem(ripple=1e-4)
    res_b, calls_b = _noisy_problem(ripple=1e-4)
    xa, ca, _, (ja, ra) = levenberg_marquardt(res_a, np.zeros(6), **kw)
    xb, cb, _, (jb, rb) = levenberg_marquardt(res_b, np.zeros(6), stop_on_small_rejected=True, **kw)
    assert np.linalg.norm(xa - xb) < kw["tol"]
    assert abs(ca - cb) <= 1e-6 * ca
    assert sum(calls_b) < sum(calls_a)
    # what is returned is at the returned x: the residual, and a central Jacobian (an independent call)
    r_ref, j_ref = fd_jacobian(res_b, xb, kw["h"])
    assert np.allclose(rb, r_ref, atol=0) and np.allclose(jb, j_ref, atol=1e-12)


def test_forward_option_returns_a_central_jacobian_for_the_covariance():
    kw = {"h": 1e-4, "lower": np.full(6, -10), "upper": np.full(6, 10), "max_iterations": 30, "tol": 1e-6}
    res, _ = _noisy_problem(1)
    x, c, _, (jac, r) = levenberg_marquardt(res, np.zeros(6), forward=True, **kw)
    r_ref, j_ref = fd_jacobian(res, x, kw["h"])
    assert np.allclose(jac, j_ref, atol=1e-12) and np.allclose(r, r_ref, atol=0)
    x_c, *_ = levenberg_marquardt(res, np.zeros(6), **kw)
    assert np.linalg.norm(x - x_c) < 1e-3  # a smooth, small-step problem: both find the same minimum
    _, _, _, (jac_none, _) = levenberg_marquardt(res, np.zeros(6), forward=True, final_jacobian=False, **kw)
    assert jac_none is None  # a forward Jacobian is never handed out as the final one


def test_stage_reuses_a_pose_of_its_last_batches(scene):
    pdv = prepared_volume(scene.phantom.volume)
    views = as_views(scene.xrays)
    st = _Stage(views, pdv, 1, get_metric("gc"), scene.truth, scene.centre_tracker, 30.0)
    s = np.random.default_rng(0).normal(scale=0.5, size=(4, 6))
    batch = st.drrs(s)
    assert st.renders == 4 * len(views)
    one = st.drrs(s[2:3])
    assert st.renders == 4 * len(views)  # no render: taken from the batch
    for v, d, b in zip(views, one, batch, strict=True):
        fresh = render(pdv.at_level(1), st.poses(s[2:3]), v.projector, method="fast")
        assert np.array_equal(d, fresh) and np.array_equal(d[0], b[2])
    st.drrs(s[2:3] + 1e-9)  # another pose: rendered
    assert st.renders == 5 * len(views)


def test_one_view_depth_profile_at_the_finest_level_finds_the_same_depth(scene):
    xr = [scene.xrays[0]]
    kw = {"roi": scene.roi, "restarts": 0, "global_search": False, "fine_px": 64}  # depth refinement at 128 px
    start = scene.truth.copy()
    start[:3, 3] += 2.0 * np.asarray(scene.projectors[0].beam_direction)  # 2 mm off along the beam
    fine = register(scene.phantom.volume, xr, start, depth_profile_finer=True, **kw)
    coarse = register(scene.phantom.volume, xr, start, **kw)
    assert coarse.depth_search["profile_detector_levels"] != fine.depth_search["profile_detector_levels"]
    for r in (fine, coarse):  # both back to the true depth (the simulation's ground truth)
        err = np.linalg.norm(r.tracker_from_ct[:3, 3] - scene.truth[:3, 3])
        assert err < 0.5, err
    assert abs(coarse.depth_search["offset_mm"] - fine.depth_search["offset_mm"]) < 0.25


def test_reuse_jacobian_at_tol_same_path_and_a_nearby_central_jacobian():
    kw = {"h": 1e-4, "lower": np.full(6, -10), "upper": np.full(6, 10), "max_iterations": 30, "tol": 1e-3}
    res_a, calls_a = _noisy_problem(2)
    res_b, calls_b = _noisy_problem(2)
    xa, ca, ita, (ja, ra) = levenberg_marquardt(res_a, np.zeros(6), **kw)
    xb, cb, itb, (jb, rb) = levenberg_marquardt(res_b, np.zeros(6), reuse_jacobian_at_tol=True, **kw)
    assert np.array_equal(xa, xb) and ita == itb and ca == cb and np.array_equal(ra, rb)  # the same path and x
    assert sum(calls_a) - sum(calls_b) == 13  # the last stencil saved (this problem ends on a small accepted step)
    # the Jacobian returned is a central one within tol of x: close to the one at x, relative to its size
    assert np.abs(jb - ja).max() < 1e-2 * np.abs(ja).max()
    assert not np.array_equal(jb, ja)


def test_jac0_starts_from_a_given_jacobian_and_never_returns_it():
    kw = {"h": 1e-4, "lower": np.full(6, -10), "upper": np.full(6, 10), "max_iterations": 30, "tol": 1e-6}
    res, _ = _noisy_problem(3)
    x_ref, c_ref, _, _ = levenberg_marquardt(res, np.zeros(6), **kw)
    x1 = x_ref + 0.05  # a start near the minimum, with the exact Jacobian there
    _, j1 = fd_jacobian(res, x1, kw["h"])
    res_a, calls_a = _noisy_problem(3)
    res_b, calls_b = _noisy_problem(3)
    xa, ca, _, (ja, _) = levenberg_marquardt(res_a, x1, **kw)
    xb, cb, _, (jb, rb) = levenberg_marquardt(res_b, x1, jac0=j1, **kw)
    assert np.linalg.norm(xb - xa) < 1e-4 and abs(cb - ca) < 1e-9 and np.linalg.norm(xb - x_ref) < 1e-4
    assert sum(calls_b) == sum(calls_a) - 12  # the first stencil is not rendered (its centre still is)
    assert np.allclose(jb, fd_jacobian(res, xb, kw["h"])[1], atol=1e-12)  # the final Jacobian is a new one at x
    # a useless jac0 (zero: no descent direction) is replaced at the first rejected step; same minimum
    xz, cz, _, (jz, _) = levenberg_marquardt(res, x1, jac0=np.zeros_like(j1), **kw)
    assert np.linalg.norm(xz - x_ref) < 1e-4 and jz is not None and np.abs(jz).max() > 0
