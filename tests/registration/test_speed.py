"""The speed work of issue 10: Levenberg-Marquardt computes no Jacobian it does not need (same path either way),
restarts follow the verdict's reason, and the step times add up to the run's time."""

import numpy as np

from carmnav.registration import register
from carmnav.registration._optimise import fd_jacobian, levenberg_marquardt


def _problem():
    target = np.r_[1.0, -2.0, 0.5, 3.0, 0.0, -1.0]
    t = np.linspace(0, 1, 30)
    calls = []

    def residual(xb):
        xb = np.atleast_2d(xb)
        calls.append(len(xb))
        return np.stack([(np.sin(x * 0.3 + t[:, None]) - np.sin(target * 0.3 + t[:, None])).ravel() for x in xb])

    return residual, calls


def test_levenberg_marquardt_final_jacobian_only_when_asked():
    kw = {"h": 1e-4, "lower": np.full(6, -10), "upper": np.full(6, 10), "max_iterations": 4, "tol": 1e-9}
    res_a, calls_a = _problem()
    res_b, calls_b = _problem()
    xa, ca, ita, (ja, ra) = levenberg_marquardt(res_a, np.zeros(6), **kw)
    xb, cb, itb, (jb, rb) = levenberg_marquardt(res_b, np.zeros(6), final_jacobian=False, **kw)
    n_a, n_b = sum(calls_a), sum(calls_b)
    assert np.array_equal(xa, xb) and ita == itb == 4  # the same path: the flag changes only the last step
    assert jb is None and np.allclose(rb, res_b(xb[None])[0], atol=0) and np.isclose(ca, 0.5 * rb @ rb)
    # the Jacobian returned is the one at the final x (an independent central-difference call)
    r_ref, j_ref = fd_jacobian(res_a, xa, 1e-4)
    assert np.allclose(ja, j_ref, atol=0) and np.allclose(ra, r_ref, atol=0)
    assert n_a - n_b == 13  # one stencil saved (the loop ended on an accepted step)


def test_structure_only_failure_is_not_restarted_unless_asked(scene):
    xr, init = scene.xrays, scene.truth  # biplane from the true pose: a right pose
    kw = {"roi": scene.roi, "restarts": 1, "global_generations": 3, "ncc_threshold": 0.5, "fine_px": 64,
          "capture_starts": 0}
    strict = register(scene.phantom.volume, xr, init, structure_max=0.5, similarity_threshold=0.5, **kw)
    # (structure_max 0.5: every residual is "structured"; the other thresholds low, so that only this test fails)
    assert not strict.converged and strict.structure_only and "structured" in strict.message
    assert strict.attempts == 1 and len(strict.attempt_times_s) == 1
    asked = register(scene.phantom.volume, xr, init, structure_max=0.5, similarity_threshold=0.5,
                     restart_on_structure=True, **kw)
    assert asked.attempts == 3 and not asked.converged  # 1 + the local-only run + 1 restart
    low = register(scene.phantom.volume, xr, init, similarity_threshold=0.9999, **kw)
    assert low.attempts == 3 and not low.structure_only and "below the threshold" in low.message
    # with the capture range's candidate starts: they come first, each a run, before the other two
    cap = register(scene.phantom.volume, xr, init, similarity_threshold=0.9999, **{**kw, "capture_starts": 2})
    assert cap.attempts == 5 and len(cap.attempt_times_s) == 5 and not cap.converged
    for r in (strict, asked, low):
        st = r.step_times_s
        assert {"views", "global", "level_0_local", "covariance", "verdict"} <= set(st)
        assert 0 < sum(st.values()) <= max(r.attempt_times_s) + 1e-6
        assert abs(sum(r.attempt_times_s) - r.time_s) < 0.05 * r.time_s + 0.05
