"""The manual operator's first shot follows its documented error model (statistical bounds)."""

import numpy as np

from carmnav.guidance import target_from_plan
from carmnav.sim import manual_first_shot, manual_sigmas
from carmnav.sim._manual import ARM_SIGMA_MM, BASE_SIGMA_MM, BASE_YAW_SIGMA_DEG, SCALE_SIGMA_DEG


def test_sigmas_are_the_documented_ones():
    s = manual_sigmas()
    assert np.allclose(s[[0, 1, 3, 5]], [BASE_SIGMA_MM, BASE_SIGMA_MM, ARM_SIGMA_MM, ARM_SIGMA_MM])
    assert np.allclose(np.degrees(s[[2, 4, 6, 7]]), [BASE_YAW_SIGMA_DEG] + [SCALE_SIGMA_DEG] * 3)


def test_first_shot_errors_match_the_sigmas(sim_setup):
    dev = sim_setup["room"].device
    q_plan = target_from_plan(sim_setup["plan"], "mobile", dev).q
    q_plan[3] = 0.5 * (dev.lower[3] + dev.upper[3])  # the plan's lift sits 52 mm above its limit: mid-range here
    sig = manual_sigmas()
    assert np.all(q_plan - 4 * sig > dev.lower) and np.all(q_plan + 4 * sig < dev.upper)  # no clipping bias
    rng = np.random.default_rng(123)
    n = 600
    e = np.array([manual_first_shot(dev, q_plan, rng) - q_plan for _ in range(n)])
    # mean within 4 standard errors of 0; sd within 4 standard errors (sigma / sqrt(2 n)) of sigma
    assert np.all(np.abs(e.mean(axis=0)) < 4 * sig / np.sqrt(n))
    assert np.all(np.abs(e.std(axis=0, ddof=1) / sig - 1) < 4 / np.sqrt(2 * n))
    # independent joints: no correlation beyond 4 / sqrt(n)
    c = np.corrcoef(e.T)
    assert np.all(np.abs(c[~np.eye(8, dtype=bool)]) < 4 / np.sqrt(n))
