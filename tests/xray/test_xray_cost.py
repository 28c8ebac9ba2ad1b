"""The faster pieces of the physics image against independent implementations: the compiled spectral sum against
NumPy's exp, the separable upsampling of the coarse scatter against scipy's map_coordinates, the skipped
sub-pixel detector blur against scipy's gaussian_filter."""

import numpy as np
import pytest

pytest.importorskip("spekpy")
pytest.importorskip("xraydb")

from scipy.ndimage import gaussian_filter, map_coordinates  # noqa: E402

from carmnav.xray._kernels import spectral_sum, spectral_sum_reference  # noqa: E402
from carmnav.xray._scatter import _linear_weights  # noqa: E402
from carmnav.xray._simulate import _blur  # noqa: E402


@pytest.mark.parametrize("n_pix", [1, 255, 257, 3000])
def test_spectral_sum_over_the_whole_range_of_attenuation(n_pix):
    """From no attenuation to transmissions of 1e-30 (float32 keeps about 1e-6 relative of the largest terms),
    pixel counts that do not fill the last chunk, four materials."""
    rng = np.random.default_rng(n_pix)
    a = rng.random((n_pix, 4)) * rng.choice([0.0, 0.1, 3.0, 20.0], (n_pix, 1))
    mu = rng.uniform(0.15, 4.0, (4, 70))
    w = rng.random((70, 2))
    got, ref = spectral_sum(a, mu, w), spectral_sum_reference(a, mu, w)
    big = ref > 1e-30 * w.sum(axis=0)
    np.testing.assert_allclose(got[big], ref[big], rtol=2e-5)
    assert np.all(np.abs(got[~big]) <= 1e-29 * w.sum(axis=0).max())


def test_separable_upsampling_is_scipys_linear_interpolation():
    rng = np.random.default_rng(1)
    img = rng.random((19, 23))
    v, u = np.linspace(-1.5, 20.0, 41), np.linspace(-2.0, 25.0, 37)
    i0, i1, w = _linear_weights(v, img.shape[0])
    rows = img[i0] * (1 - w)[:, None] + img[i1] * w[:, None]
    i0, i1, w = _linear_weights(u, img.shape[1])
    got = rows[:, i0] * (1 - w)[None, :] + rows[:, i1] * w[None, :]
    vv, uu = np.meshgrid(v, u, indexing="ij")
    np.testing.assert_allclose(got, map_coordinates(img, [vv, uu], order=1, mode="nearest"), rtol=0, atol=1e-12)


@pytest.mark.parametrize("sigma_mm", [0.05, 0.125, 0.2, 0.6])
def test_detector_blur_equals_gaussian_filter(sigma_mm):
    img = np.random.default_rng(2).random((40, 30)) * 1000.0
    spacing = (1.2, 1.0)
    ref = gaussian_filter(img, (sigma_mm / spacing[0], sigma_mm / spacing[1]), mode="nearest")
    np.testing.assert_array_equal(_blur(img, sigma_mm, spacing), ref)


def test_reading_and_log_equals_numpys_clip_and_log():
    from carmnav.xray._kernels import reading_and_log

    rng = np.random.default_rng(4)
    reading = rng.normal(3000.0, 4000.0, (37, 41))  # some below 0, some above the saturation
    flat = rng.uniform(0.0, 9000.0, reading.shape)
    flat[::5] = 0.0
    scale = rng.uniform(0.0, 1.0, reading.shape)
    scale[:, ::7] = 0.0  # outside an image intensifier's field
    got_r, got_l = reading_and_log(reading, flat, scale, 2.0, 6000.0)
    ref_r = np.clip(reading, 0.0, 6000.0)
    inside = (scale > 0) & (flat > 0)
    ref_l = np.zeros(reading.shape)
    ref_l[inside] = -np.log(np.maximum(ref_r[inside], 2.0) / flat[inside])
    assert got_r.dtype == got_l.dtype == np.float32
    np.testing.assert_array_equal(got_r, ref_r.astype(np.float32))
    np.testing.assert_allclose(got_l, ref_l.astype(np.float32), rtol=1e-6, atol=1e-7)
    assert np.all(got_l[~inside] == 0.0)
