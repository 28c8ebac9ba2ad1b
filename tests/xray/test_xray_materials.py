"""Materials from the CT: density from HU, thresholds and soft transitions, label materials, mass line integrals."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav import xray
from carmnav.ct import LabelMap, Volume
from carmnav.errors import InputError, LabelError
from carmnav.geometry import Projector


def test_density_follows_schneiders_table():
    # The (HU, g/cm^3) points DeepDRR fitted its two lines to (Schneider et al. 2000); the fit is within 7 %
    hu = np.array([-98.0, 14.0, 23.0, 100.0, 1600.0, 3000.0])
    rho = np.array([0.93, 1.03, 1.031, 1.1199, 1.9642, 2.8])
    np.testing.assert_allclose(xray.density_from_hu(hu), rho, rtol=0.07)
    assert float(xray.density_from_hu(-1000.0)) == pytest.approx(0.001, abs=2e-4)  # air is about 0.0012
    assert float(xray.density_from_hu(-2000.0)) == 0.0


def test_hard_thresholds_are_deepdrrs():
    hu = np.array([-1000.0, -800.0, -799.0, 0.0, 350.0, 351.0, 2000.0])
    f = xray.material_fractions(hu)
    np.testing.assert_array_equal(f["air"], [1, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(f["soft_tissue"], [0, 0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(f["bone"], [0, 0, 0, 0, 0, 1, 1])


def test_soft_transition_sums_to_one_is_half_at_a_threshold_and_tends_to_hard():
    hu = np.linspace(-1200, 1500, 271)
    f = xray.material_fractions(hu, transition_hu=50.0)
    np.testing.assert_allclose(f["air"] + f["soft_tissue"] + f["bone"], 1.0, atol=1e-6)
    assert float(xray.material_fractions(np.array([350.0]), transition_hu=50.0)["bone"][0]) == pytest.approx(0.5)
    assert np.all(np.diff(f["bone"]) >= 0) and np.all(np.diff(f["air"]) <= 0)
    narrow = xray.material_fractions(hu + 0.5, transition_hu=1e-3)  # off the thresholds by half a HU
    hard = xray.material_fractions(hu + 0.5)
    for k in hard:
        np.testing.assert_allclose(narrow[k], hard[k], atol=1e-6)


def _ball_volume(radius_mm=40.0, hu=0.0, n=64, voxel=2.0):
    aff = np.diag([voxel, voxel, voxel, 1.0])
    aff[:3, 3] = -(n - 1) / 2 * voxel
    idx = np.indices((n, n, n)).reshape(3, -1).T
    p = idx * voxel + aff[:3, 3]
    inside = (np.linalg.norm(p, axis=1) <= radius_mm).reshape(n, n, n)
    return Volume(np.where(inside, hu, -1000.0).astype(np.float32), aff, name="ball"), inside


def test_decompose_conserves_mass_and_label_materials_replace_hu():
    vol, inside = _ball_volume(hu=800.0)
    rho = xray.density_from_hu(vol.hu)
    mv = xray.decompose(vol)
    voxel_cm3 = 0.2**3
    total = sum(float(v.mu.sum()) for v in mv.volumes.values())
    assert total == pytest.approx(float(rho.sum()), rel=1e-5)
    assert set(mv.names) == {"air", "bone"}
    mv2 = xray.decompose(vol, label_materials={"titanium": inside})
    assert set(mv2.names) == {"air", "titanium"}
    ti_mass_g = float(mv2.volumes["titanium"].mu.sum()) * voxel_cm3
    assert ti_mass_g == pytest.approx(inside.sum() * voxel_cm3 * 4.43, rel=1e-6)
    lab = LabelMap(inside.astype(np.int16), vol.ct_from_voxel, {1: "implant"})
    mv3 = xray.decompose(vol, label_materials={"steel": ["implant"]}, labels=lab)
    assert set(mv3.names) == {"air", "steel"}
    # overlapping masks: the later material wins where they overlap, and no voxel holds two materials
    half = inside.copy()
    half[: vol.shape[0] // 2] = False
    mv4 = xray.decompose(vol, label_materials={"titanium": inside, "steel": half})
    n_ti = (mv4.volumes["titanium"].mu > 0).sum()
    n_st = (mv4.volumes["steel"].mu > 0).sum()
    assert n_ti + n_st == inside.sum() and n_st == half.sum()


def test_mass_line_integral_of_a_ball_is_density_times_chord():
    r = 40.0
    vol, _ = _ball_volume(radius_mm=r, hu=0.0)
    t = np.eye(4)
    t[2, 3] = -500.0
    proj = Projector(1000.0, (41, 41), (1.0, 1.0), tracker_from_source=t)
    mass = xray.mass_line_integrals(xray.decompose(vol, materials=("soft_tissue",)), np.eye(4), proj,
                                    method="exact")
    chord_cm = 2 * r / 10.0
    assert float(mass["soft_tissue"][20, 20]) == pytest.approx(1.03 * chord_cm, rel=0.03)  # voxelised ball


def test_bad_materials_are_refused():
    vol, inside = _ball_volume()
    with pytest.raises(InputError, match="unknown material"):
        xray.decompose(vol, label_materials={"unobtainium": inside})
    with pytest.raises(InputError, match="unknown HU material"):
        xray.decompose(vol, materials=("titanium",))
    with pytest.raises(LabelError):
        xray.decompose(vol, label_materials={"titanium": ["implant"]})  # names without a label map
    with pytest.raises(InputError, match="thresholds"):
        xray.material_fractions(np.zeros(3), thresholds_hu=(400, 300))
    with pytest.raises(InputError):
        xray.get_material("kryptonite")
