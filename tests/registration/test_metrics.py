import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.registration import (
    Metric,
    gradient_correlation,
    multiscale_ncc,
    mutual_information,
    ncc,
    patch_ncc,
)


@pytest.fixture
def images():
    rng = np.random.default_rng(0)
    from scipy.ndimage import gaussian_filter

    a = gaussian_filter(rng.standard_normal((48, 40)), 2.0)
    b = gaussian_filter(rng.standard_normal((48, 40)), 2.0)
    return a, b


def test_ncc_invariant_to_affine_intensity_and_matches_corrcoef(images):
    a, b = images
    assert ncc(a, 3.5 * a - 7.0) == pytest.approx(1.0, abs=1e-12)
    assert ncc(a, -2.0 * a + 1.0) == pytest.approx(-1.0, abs=1e-12)
    assert ncc(a, b) == pytest.approx(np.corrcoef(a.ravel(), b.ravel())[0, 1], abs=1e-12)


def test_mask_ignores_pixels(images):
    a, b = images
    mask = np.ones(a.shape, bool)
    mask[:, :10] = False
    b2 = b.copy()
    b2[:, :10] = 1e3  # an overlay burnt into the masked strip
    assert ncc(a, b2, mask) == pytest.approx(np.corrcoef(a[:, 10:].ravel(), b[:, 10:].ravel())[0, 1], abs=1e-12)
    assert ncc(a, b2, mask) == pytest.approx(ncc(a, b, mask), abs=1e-12)


def test_gradient_correlation_identical_and_independent_formula(images):
    a, b = images
    assert gradient_correlation(a, a) == pytest.approx(1.0, abs=1e-12)
    assert gradient_correlation(a, 2 * a + 5) == pytest.approx(1.0, abs=1e-12)
    # Independent: np.gradient's central differences on the interior, correlation of each direction.
    gv_a, gu_a = np.gradient(a)
    gv_b, gu_b = np.gradient(b)
    inner = (slice(1, -1), slice(1, -1))
    want = 0.5 * (np.corrcoef(gu_a[inner].ravel(), gu_b[inner].ravel())[0, 1]
                  + np.corrcoef(gv_a[inner].ravel(), gv_b[inner].ravel())[0, 1])
    assert gradient_correlation(a, b) == pytest.approx(want, abs=1e-10)


def test_patch_and_multiscale_ncc(images):
    a, b = images
    assert patch_ncc(a, a, patch_size=8) == pytest.approx(1.0, abs=1e-12)
    assert multiscale_ncc(a, 4 * a - 1) == pytest.approx(1.0, abs=1e-12)
    # Patch NCC is invariant to a different affine intensity map in each patch; global NCC is not.
    c = a.copy()
    c[:24] = 5 * c[:24] + 10
    assert patch_ncc(a, c, patch_size=8) == pytest.approx(1.0, abs=1e-12)
    assert ncc(a, c) < 0.99
    # Independent: mean of per-patch corrcoefs.
    p = [np.corrcoef(a[i:i + 8, j:j + 8].ravel(), b[i:i + 8, j:j + 8].ravel())[0, 1]
         for i in range(0, 48, 8) for j in range(0, 40, 8)]
    assert patch_ncc(a, b, patch_size=8) == pytest.approx(np.mean(p), abs=1e-10)


def test_mutual_information_symmetric_and_maximal_for_identity(images):
    a, b = images
    assert mutual_information(a, b) == pytest.approx(mutual_information(b, a), abs=1e-12)
    assert mutual_information(a, a) > 5 * mutual_information(a, b)
    # A monotone (non-affine) map keeps much of the MI; NCC drops.
    e = np.exp(a / a.std())
    assert mutual_information(a, e) > 3 * mutual_information(a, b)
    assert ncc(a, e) < 0.9


def test_residual_form_matches_value(images):
    a, b = images
    batch = np.stack([b, a, 0.5 * a + b])
    for name in ("ncc", "gc", "patch_ncc", "multiscale_ncc"):
        m = Metric(name)
        r = m.residual(a, batch)
        v = m.value(a, batch)
        assert v.shape == (3,)
        assert np.allclose(1 - 0.5 * (r * r).sum(axis=1), v, atol=1e-12)
        assert v[1] == pytest.approx(1.0, abs=1e-12)


def test_metric_errors(images):
    a, _ = images
    with pytest.raises(InputError, match="differ in size"):
        ncc(a, a[:-1])
    with pytest.raises(InputError, match="unknown similarity"):
        Metric("ssd")
    with pytest.raises(InputError, match="no residual"):
        Metric("mi").residual(a, a)
