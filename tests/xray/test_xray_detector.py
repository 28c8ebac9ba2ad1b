"""Detector and scatter machinery: noise statistics, blur, saturation, the II field, the scatter convolution, the
compiled spectral sum, the heel effect."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("spekpy")
pytest.importorskip("xraydb")

from carmnav import xray  # noqa: E402
from carmnav.errors import InputError  # noqa: E402
from carmnav.geometry import Projector  # noqa: E402
from carmnav.xray._kernels import spectral_sum, spectral_sum_reference  # noqa: E402
from carmnav.xray._scatter import _gaussian_zero_padded  # noqa: E402


def _flat_exposure(detector, mas=0.01, size=(200, 200), spacing=0.5, noise=True, rng=0, mass=0.0):
    proj = Projector(1000.0, size, (spacing, spacing), tracker_from_source=np.eye(4))
    model = xray.PhysicsModel(mas=mas, detector=detector, scatter=None, noise=noise)
    return xray.physics_from_mass({"water": np.full(size, mass)}, proj, model, rng=rng), proj


def test_quantum_and_electronic_noise_match_the_compound_poisson_variance():
    det = xray.get_detector("csi").with_options(blur_sigma_mm=0.0, electronic_noise_du=3.0)
    res, proj = _flat_exposure(det)
    # by hand: photons per pixel per bin, interaction probability from the detector, energy deposited
    sp = xray.tube_spectrum(80.0)
    c = np.array(proj.size_px) // 2
    r2 = (((np.indices(proj.size_px).T - (np.array(proj.size_px) - 1) / 2) * 0.5) ** 2).sum(-1).T + 1000.0**2
    cos3 = (1000.0**2 / r2) ** 1.5
    n = sp.fluence * 0.25 * 0.01  # photons per bin at the centre: per mm^2 per mAs at 1000 mm
    eta = det.absorption(sp.energies_kev)
    mean = np.sum(n * eta * sp.energies_kev) * 1e-3
    var = np.sum(n * eta * sp.energies_kev**2) * 1e-6 + 3.0**2
    assert float(res.flat[c[0], c[1]]) == pytest.approx(mean, rel=1e-6)
    resid = res.intensity / cos3 - res.flat / cos3  # remove the slow cos^3 fall-off
    assert float(resid.mean()) == pytest.approx(0.0, abs=0.05 * np.sqrt(var) + 0.01 * mean / 100)
    assert float(resid.var()) == pytest.approx(var, rel=0.05)


def test_blur_sigma_shows_in_an_edge_profile():
    det = xray.get_detector("csi").with_options(blur_sigma_mm=1.0)
    size = (8, 200)
    mass = np.zeros(size)
    mass[:, 100:] = 5.0  # an edge between columns 99 and 100
    proj = Projector(1000.0, size, (0.25, 0.25), tracker_from_source=np.eye(4))
    model = xray.PhysicsModel(mas=0.05, detector=det, scatter=None, noise=False)
    res = xray.physics_from_mass({"water": mass}, proj, model)
    esf = (res.intensity[4] / res.flat[4]).astype(float)[70:130]  # flat-field corrected: the edge alone
    lsf = -np.diff(esf)
    x = np.arange(len(lsf)) + 0.5
    mu = np.sum(x * lsf) / lsf.sum()
    sigma_px = np.sqrt(np.sum(lsf * (x - mu) ** 2) / lsf.sum())
    assert sigma_px * 0.25 == pytest.approx(1.0, rel=0.05)


def test_saturation_and_the_image_intensifier_field():
    res, _ = _flat_exposure("csi", mas=50.0, noise=False, size=(20, 20))
    assert float(res.intensity.max()) == xray.get_detector("csi").saturation_du
    res, proj = _flat_exposure("ii", mas=0.01, noise=False, size=(100, 100), spacing=4.0)  # 400 mm > 300 field
    uv = np.indices(proj.size_px) - 49.5
    r_mm = np.hypot(uv[0], uv[1]) * 4.0
    assert np.all(res.flat[r_mm > 150 + 4 * 20] < 1e-3 * res.flat.max())  # beyond the field and its glare
    assert np.all(res.intensity[r_mm < 100] > 0)


def test_scatter_convolution_is_a_zero_padded_gaussian():
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(3)
    img = rng.random((60, 70))
    for sigma in ((2.0, 3.0), (20.0, 20.0)):  # fine grid, then the block-averaged coarse grid
        ref = gaussian_filter(img, sigma, mode="constant", truncate=6.0)
        got = _gaussian_zero_padded(img, sigma)
        tol = 1e-6 if sigma[0] < 4 else 0.01
        assert np.max(np.abs(got - ref)) <= tol * ref.max()


def test_compiled_spectral_sum_matches_numpy():
    rng = np.random.default_rng(0)
    a = rng.random((500, 3)) * 10
    mu = rng.random((3, 40))
    w = rng.random((40, 2))
    np.testing.assert_allclose(spectral_sum(a, mu, w), spectral_sum_reference(a, mu, w), rtol=2e-5)


def test_heel_effect_follows_spekpy_off_axis():
    import spekpy

    sp = xray.tube_spectrum(80.0)
    off = np.array([-100.0, 0.0, 100.0])
    h = xray.heel_factor(sp, off, 1000.0)
    s = spekpy.Spek(kvp=80.0, th=12.0, dk=1.0)
    s.filter("Al", 3.0)
    ref = [s.get_flu(x=x / 10.0, y=0.0, z=100.0) * (100.0**2 + (x / 10.0) ** 2) / 100.0**2 for x in off]
    np.testing.assert_allclose(h, np.array(ref) / ref[1], rtol=1e-3)
    assert h[0] < 1.0 < h[2]  # less towards the anode


def test_bad_detector_and_spectrum_settings_are_refused():
    with pytest.raises(InputError, match="unknown detector"):
        xray.get_detector("cmos")
    with pytest.raises(InputError, match="outside"):
        xray.tube_spectrum(10.0)
    with pytest.raises(InputError, match="outside"):
        xray.tube_spectrum(400.0)
    with pytest.raises(InputError, match="anode angle"):
        xray.tube_spectrum(80.0, anode_angle_rad=0.0)
    with pytest.raises(InputError, match="filtration"):
        xray.tube_spectrum(80.0, filter_mm_al=-1.0)
    with pytest.raises(InputError, match="mAs"):
        xray.PhysicsModel(mas=0.0)
    with pytest.raises(InputError):
        xray.ScatterModel(grid_primary=1.5)
