"""One NCC in carmnav (issue 9): registration's metric, its verdict and carmnav.drr.ncc are one computation,
checked against numpy's corrcoef."""

import numpy as np
import pytest

from carmnav.drr import ncc as drr_ncc
from carmnav.drr._ncc import ncc_batch
from carmnav.registration import Metric, ncc


@pytest.fixture
def batch():
    rng = np.random.default_rng(4)
    fixed = rng.standard_normal((20, 24))
    drrs = 0.6 * fixed[None] + rng.standard_normal((5, 20, 24))
    mask = np.ones(fixed.shape, bool)
    mask[:, :5] = False
    return fixed, drrs, mask


def test_batched_ncc_matches_corrcoef(batch):
    fixed, drrs, mask = batch
    want = [np.corrcoef(fixed[mask], d[mask])[0, 1] for d in drrs]
    np.testing.assert_allclose(ncc_batch(fixed, drrs, mask), want, atol=1e-12)
    np.testing.assert_allclose(ncc(fixed, drrs, mask), want, atol=1e-12)
    np.testing.assert_allclose(Metric("ncc").value(fixed, drrs, mask), want, atol=1e-12)
    for d, w in zip(drrs, want, strict=True):
        assert drr_ncc(fixed, d, mask) == pytest.approx(w, abs=1e-12)
        assert drr_ncc(fixed, d) == pytest.approx(np.corrcoef(fixed.ravel(), d.ravel())[0, 1], abs=1e-12)


def test_constant_image_has_no_correlation(batch):
    fixed, _, mask = batch
    flat = np.full((1, *fixed.shape), 3.0)
    assert np.isnan(drr_ncc(fixed, flat[0]))
    assert np.isnan(ncc(fixed, flat[0], mask))  # not 0.5, as the residual form's zero vector gave


def test_registration_verdict_uses_the_same_ncc():
    """The verdict's per-view NCC (_Stage.ncc) is drr.ncc_batch: the module holds no copy of its own."""
    import inspect

    from carmnav.registration import _register

    src = inspect.getsource(_register._Stage.ncc)
    assert "ncc_batch" in src and 'Metric("ncc")' not in src


def test_shapes_checked():
    with pytest.raises(ValueError, match="differ"):
        drr_ncc(np.zeros((3, 4)), np.zeros((4, 4)))
