"""Simulated X-rays: Beer-Lambert, scatter and Poisson noise statistics."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at

from carmnav.drr import intensity_from_line_integral, render, simulate_xray
from carmnav.errors import InputError


def test_noise_free_log_image_is_the_line_integral(phantom):
    proj = look_at(phantom.volume.centre_ct(), [0, 1.0, 0], 600.0, size=(32, 32), spacing=8.0)
    sim = simulate_xray(phantom.volume, np.eye(4), proj, i0=1e5, noise=False)
    exact = render(phantom.volume, np.eye(4), proj, method="exact")
    np.testing.assert_allclose(sim.line_integral, exact, rtol=1e-6)
    np.testing.assert_allclose(sim.intensity, 1e5 * np.exp(-exact), rtol=1e-5)
    np.testing.assert_allclose(sim.log, exact, atol=2e-4)


def test_poisson_noise_has_poisson_statistics_and_is_seeded():
    li = np.full((200, 200), 1.0, np.float32)
    a = intensity_from_line_integral(li, i0=1000.0, noise=True, rng=7)
    b = intensity_from_line_integral(li, i0=1000.0, noise=True, rng=7)
    c = intensity_from_line_integral(li, i0=1000.0, noise=True, rng=8)
    np.testing.assert_array_equal(a.intensity, b.intensity)
    assert not np.array_equal(a.intensity, c.intensity)
    lam = 1000.0 * np.exp(-1.0)
    assert abs(a.intensity.mean() - lam) < 4 * np.sqrt(lam / li.size)
    assert abs(a.intensity.var() / lam - 1) < 0.05
    assert np.all(a.intensity == np.round(a.intensity))


def test_scatter_adds_a_blurred_fraction_and_keeps_flat_field():
    li = np.zeros((64, 64), np.float32)
    li[:, 32:] = 3.0  # a dense half
    sim = intensity_from_line_integral(li, i0=1e4, noise=False, scatter_fraction=0.2, scatter_sigma_mm=10.0,
                                       pixel_spacing_mm=(1.0, 1.0))
    assert sim.i_flat == pytest.approx(1.2e4)
    np.testing.assert_allclose(sim.intensity[:, :3], 1.2e4, rtol=1e-3)  # far from the edge: flat field
    assert np.all(sim.log[:, :3] < 1e-3)
    dense = sim.log[:, -3:]
    assert np.all(dense < 3.0) and np.all(dense > 2.0)  # scatter lowers the contrast
    # The blur spreads across the edge: just inside the dense half the reading is above the deep interior's.
    assert sim.intensity[32, 33] > sim.intensity[32, 62] * 1.5


def test_bad_parameters():
    li = np.zeros((4, 4), np.float32)
    with pytest.raises(InputError, match="i0"):
        intensity_from_line_integral(li, i0=0.0)
    with pytest.raises(InputError, match="scatter_fraction"):
        intensity_from_line_integral(li, scatter_fraction=-1.0)
    with pytest.raises(InputError, match="2D"):
        intensity_from_line_integral(np.zeros(4))
