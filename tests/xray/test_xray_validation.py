"""The physics model against independent numbers: Beer-Lambert through slabs with the spectrum integrated by hand,
spekpy's own HVL, NIST attenuation, and the scatter-to-primary ratio of a 20 cm water slab in the literature range.
"""

from __future__ import annotations

import numpy as np
import pytest

spekpy = pytest.importorskip("spekpy")
xraydb = pytest.importorskip("xraydb")

from carmnav import xray  # noqa: E402
from carmnav.ct import Volume  # noqa: E402
from carmnav.geometry import Projector  # noqa: E402

SDD = 1000.0


def slab_volume(thickness_mm: float, hu: float, lateral_mm: float = 500.0, voxel_mm: float = 5.0) -> Volume:
    """A slab of uniform HU filling the volume along z (no air), centred on the origin; z is the beam axis."""
    nz = int(round(thickness_mm / voxel_mm))
    nxy = int(round(lateral_mm / voxel_mm))
    aff = np.diag([voxel_mm, voxel_mm, voxel_mm, 1.0])
    aff[:3, 3] = -(np.array([nxy, nxy, nz]) - 1) / 2 * voxel_mm
    return Volume(np.full((nxy, nxy, nz), hu, np.float32), aff, name="slab")


def beam_up(field_mm: float = 300.0, px: int = 30, distance_mm: float = 600.0) -> Projector:
    """A detector of ``px`` x ``px`` pixels covering ``field_mm`` at SDD 1000 mm, beam along +z through the origin."""
    t = np.eye(4)
    t[2, 3] = -distance_mm
    return Projector(SDD, (px, px), (field_mm / px, field_mm / px), tracker_from_source=t)


def hand_spectrum(kvp=80.0, al=3.0):
    """spekpy's spectrum at a finer bin (0.25 keV) than the model's (1 keV): energies (keV), photons per bin."""
    s = spekpy.Spek(kvp=kvp, th=12.0, dk=0.25)
    s.filter("Al", al)
    k, f = s.get_spectrum(diff=False)
    return np.asarray(k), np.asarray(f)


def hand_csi_weight(e_kev, thickness_mm=0.6):
    """E * (1 - exp(-mu_CsI t)) from xraydb's own formula parser (not carmnav's composition table)."""
    mu_per_cm = xraydb.material_mu("CsI", e_kev * 1000.0, density=4.51)
    return e_kev * (1.0 - np.exp(-mu_per_cm * thickness_mm / 10.0))


def model_transmission(vol, label_material=None):
    """Centre-pixel primary / flat of the model, noise-free, no scatter."""
    proj = beam_up(px=11)
    opts = {}
    if label_material:
        opts = {"materials": (), "label_materials": {label_material: np.ones(vol.shape, bool)}}
    model = xray.PhysicsModel(scatter=None, noise=False, mas=0.01)
    res = xray.simulate_physics(vol, np.eye(4), proj, model, method="exact", **opts)
    return float(res.primary[5, 5] / res.flat[5, 5]), res


@pytest.mark.parametrize("thickness_mm", [100.0, 200.0])
def test_water_slab_transmission_is_beer_lambert_over_the_spectrum(thickness_mm):
    t_model, res = model_transmission(slab_volume(thickness_mm, 0.0), "water")
    assert res.mass_g_per_cm2["water"][5, 5] == pytest.approx(thickness_mm / 10.0, rel=1e-5)
    e, f = hand_spectrum()
    mu = xraydb.material_mu("water", e * 1000.0)  # 1/cm at 1 g/cm^3, xraydb's material table
    w = f * hand_csi_weight(e)
    t_hand = np.sum(w * np.exp(-mu * thickness_mm / 10.0)) / np.sum(w)
    assert t_model == pytest.approx(t_hand, rel=0.01)
    # beam hardening: the effective attenuation is below a thin layer's (the spectrum-weighted mean of mu)
    mu_thin = float(np.sum(w * mu) / np.sum(w))
    assert -np.log(t_model) / (thickness_mm / 10.0) < 0.97 * mu_thin


def test_bone_slab_transmission_from_hu_is_beer_lambert():
    hu = 1500.0
    t_model, res = model_transmission(slab_volume(30.0, hu))
    rho = min(0.001029 * hu + 1.030, 0.0005886 * hu + 1.03)  # DeepDRR's density fit
    assert set(res.mass_g_per_cm2) == {"bone"}
    assert res.mass_g_per_cm2["bone"][5, 5] == pytest.approx(rho * 3.0, rel=1e-4)
    e, f = hand_spectrum()
    icru44_cortical = {"H": 0.034, "C": 0.155, "N": 0.042, "O": 0.435, "Na": 0.001, "Mg": 0.002, "P": 0.103,
                       "S": 0.003, "Ca": 0.225}
    mu_rho = sum(wt * xraydb.mu_elam(el, e * 1000.0) for el, wt in icru44_cortical.items())
    w = f * hand_csi_weight(e)
    t_hand = np.sum(w * np.exp(-mu_rho * rho * 3.0)) / np.sum(w)
    assert t_model == pytest.approx(t_hand, rel=0.01)


def test_beam_hardening_lowers_the_effective_attenuation_with_thickness():
    mus = []
    for t in (50.0, 100.0, 200.0):
        tr, _ = model_transmission(slab_volume(t, 0.0), "water")
        mus.append(-np.log(tr) / t)
    assert mus[0] > mus[1] > mus[2]


@pytest.mark.parametrize(("kvp", "al"), [(80.0, 3.0), (120.0, 4.0), (60.0, 2.5)])
def test_hvl_matches_spekpys_own(kvp, al):
    s = spekpy.Spek(kvp=kvp, th=12.0, dk=1.0)
    s.filter("Al", al)
    ref = s.get_hvl1()
    assert xray.hvl_mm_al(xray.tube_spectrum(kvp, filter_mm_al=al)) == pytest.approx(ref, rel=0.03)


def test_water_attenuation_matches_nist_xcom():
    # NIST XCOM, water, total attenuation with coherent scattering, cm^2/g (Hubbell & Seltzer tables)
    e = np.array([20.0, 40.0, 60.0, 80.0, 100.0])
    nist = np.array([0.8096, 0.2683, 0.2059, 0.1837, 0.1707])
    np.testing.assert_allclose(xray.mass_attenuation("water", e), nist, rtol=0.03)


def test_spectrum_matches_spekpy_totals():
    sp = xray.tube_spectrum(80.0, filter_mm_al=3.0)
    s = spekpy.Spek(kvp=80.0, th=12.0, dk=1.0)
    s.filter("Al", 3.0)
    assert sp.total_fluence == pytest.approx(s.get_flu() / 100.0, rel=1e-3)  # per cm^2 -> per mm^2
    assert sp.mean_energy_kev == pytest.approx(s.get_emean(), rel=1e-3)
    assert sp.energies_kev.max() < 80.0
    assert xray.tube_spectrum(80.0, filter_mm_al=3.0) is sp  # cached per setting


def _spr(thickness_mm, field_mm=300.0, grid=False):
    vol = slab_volume(thickness_mm, 0.0, lateral_mm=600.0, voxel_mm=10.0)
    proj = beam_up(field_mm, px=31)
    model = xray.PhysicsModel(scatter=xray.ScatterModel(grid=grid), noise=False, mas=0.01)
    res = xray.simulate_physics(vol, np.eye(4), proj, model, materials=("soft_tissue",))
    return float(res.spr[15, 15])


def test_spr_of_a_20_cm_water_slab_is_in_the_literature_range():
    # Boone & Seibert 1988; Bushberg et al. ch. 7: SPR about 2-6 for 15-25 cm of water, large field, no grid
    assert 2.0 <= _spr(200.0) <= 6.0


def test_spr_grows_with_thickness_and_field_and_the_grid_cuts_it():
    assert _spr(100.0) < _spr(200.0) < _spr(300.0)
    assert _spr(200.0, field_mm=100.0) < _spr(200.0, field_mm=300.0)
    g = xray.ScatterModel()
    assert _spr(200.0, grid=True) == pytest.approx(_spr(200.0) * g.grid_scatter / g.grid_primary, rel=1e-6)
