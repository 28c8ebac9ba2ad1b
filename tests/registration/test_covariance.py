"""The covariance scaling by the residual's autocorrelation: analytic cases (white and Gaussian-blurred noise,
the variance of a mean of correlated pixels) and the residual layout of the registration metrics."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from carmnav.registration import Metric
from carmnav.registration._covariance import autocorrelation_factor, residual_autocorrelation_factor


def test_white_noise_has_factor_one():
    x = np.random.default_rng(0).standard_normal((128, 128))
    assert autocorrelation_factor(x, max_lag=8) == pytest.approx(1.0, abs=0.3)


@pytest.mark.parametrize("sigma", [1.0, 2.0])
def test_blurred_noise_factor_is_4_pi_sigma2(sigma):
    # White noise blurred by a Gaussian of sigma px: rho(lag) = exp(-|lag|^2 / (4 sigma^2)), summed: 4 pi sigma^2.
    x = gaussian_filter(np.random.default_rng(1).standard_normal((256, 256)), sigma)
    assert autocorrelation_factor(x, max_lag=4 * int(np.ceil(sigma)) + 4) == pytest.approx(
        4 * np.pi * sigma**2, rel=0.15)


def test_scaled_variance_of_a_mean_matches_monte_carlo():
    # Least squares for a constant (J = ones): the independent-pixel variance s^2 / N times the factor estimated
    # from each draw's own residual must match the spread of the estimate over draws.
    rng = np.random.default_rng(2)
    mask = np.zeros((96, 96), bool)
    mask[8:-8, 12:-4] = True
    est, pred, naive = [], [], []
    for _ in range(300):
        img = 3.0 + gaussian_filter(rng.standard_normal(mask.shape), 1.5)
        mu = img[mask].mean()
        res = img - mu
        s2 = float((res[mask] ** 2).sum()) / (mask.sum() - 1)
        est.append(mu)
        naive.append(s2 / mask.sum())
        pred.append(s2 / mask.sum() * autocorrelation_factor(res, mask, max_lag=8))
    actual = np.var(est)
    assert np.mean(naive) < 0.2 * actual  # independent pixels: far too optimistic
    assert np.mean(pred) == pytest.approx(actual, rel=0.25)


class _View:
    def __init__(self, mask):
        self.mask = mask


def test_residual_layout_matches_the_image_factor():
    rng = np.random.default_rng(3)
    mask = np.ones((80, 90), bool)
    mask[:, :10] = False
    img = gaussian_filter(rng.standard_normal(mask.shape), 2.0)
    r = img[mask]
    f_img = autocorrelation_factor(img, mask)
    assert residual_autocorrelation_factor(Metric("ncc"), [_View(mask)], r) == pytest.approx(f_img)
    # Two views: the length-weighted mean; a residual of the wrong length is left unscaled (1).
    white = rng.standard_normal(mask.sum())
    f2 = residual_autocorrelation_factor(Metric("ncc"), [_View(mask), _View(mask)], np.r_[r, white])
    assert f2 == pytest.approx(0.5 * (f_img + autocorrelation_factor(np.where(mask, 0, 0) + _put(mask, white),
                                                                        mask)))
    assert residual_autocorrelation_factor(Metric("ncc"), [_View(mask)], r[:-1]) == 1.0
    # Gradient correlation: two segments (u and v gradients) over the interior of the mask.
    gc = Metric("gc")
    valid = np.zeros_like(mask)
    valid[1:-1, 1:-1] = mask[1:-1, 1:-1] & mask[2:, 1:-1] & mask[:-2, 1:-1] & mask[1:-1, 2:] & mask[1:-1, :-2]
    f_gc = residual_autocorrelation_factor(gc, [_View(mask)], np.r_[img[valid], img[valid]])
    assert f_gc == pytest.approx(autocorrelation_factor(_put(valid, img[valid]), valid))


def _put(mask, values):
    out = np.zeros(mask.shape)
    out[mask] = values
    return out
