import numpy as np
import pytest

from carmnav.errors import GeometryError, InputError
from carmnav.geometry import Projector
from carmnav.registration import (
    carm_view,
    evaluate,
    mtre,
    perturb,
    prepared_volume,
    register,
    simulate_views,
)

OFFSET = np.r_[np.deg2rad([2.0, -3.0, 2.5]), 6.0, -4.0, 5.0]  # 4.5 deg, 8.8 mm about the target


@pytest.fixture(scope="module")
def runs(scene):
    """Single-view and biplane registrations from the same offset start."""
    init = perturb(scene.truth, OFFSET, scene.centre_tracker)
    vol = prepared_volume(scene.phantom.volume)
    single = register(vol, scene.xrays[:1], init, roi=scene.roi)
    biplane = register(vol, scene.xrays, init, roi=scene.roi)
    return init, single, biplane


def test_recovers_known_offset(scene, runs):
    init, single, biplane = runs
    e0 = mtre(init, scene.truth, scene.target_ct)
    assert e0 > 7.0
    assert biplane.converged, biplane.message
    assert mtre(biplane.tracker_from_ct, scene.truth, scene.target_ct) < 0.5
    # One view: in-plane motion is pinned; depth along the beam (magnification only) is the weak direction.
    assert mtre(single.tracker_from_ct, scene.truth, scene.target_ct) < 2.0
    p = scene.projectors[0]
    c_reg = single.tracker_from_ct[:3, :3] @ scene.target_ct.mean(0) + single.tracker_from_ct[:3, 3]
    uv_err = np.linalg.norm(p.project(c_reg[None]) - p.project(scene.centre_tracker[None]))
    assert uv_err * p.pixel_spacing_mm[0] / p.magnification_at(scene.centre_tracker[None])[0] < 0.5


def test_biplane_at_least_as_good_as_single(scene, runs):
    _, single, biplane = runs
    e1 = mtre(single.tracker_from_ct, scene.truth, scene.target_ct)
    e2 = mtre(biplane.tracker_from_ct, scene.truth, scene.target_ct)
    assert e2 <= e1 + 0.05


def test_result_fields_and_covariance(scene, runs):
    _, single, biplane = runs
    for res in (single, biplane):
        assert res.iterations > 0 and res.time_s > 0 and len(res.trace) > 0
        assert np.all(np.isfinite(res.covariance)) and np.allclose(res.covariance, res.covariance.T)
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
        j = res.to_json()
        assert j["converged"] == res.converged and len(j["tracker_from_ct"]) == 4
    # The single view's depth (along the AP beam, tracker -y) is its least certain direction; biplane pins it.
    beam = scene.projectors[0].beam_direction
    var_single = beam @ single.covariance_centre[3:, 3:] @ beam
    var_bi = beam @ biplane.covariance_centre[3:, 3:] @ beam
    assert var_single == pytest.approx(np.linalg.eigvalsh(single.covariance_centre[3:, 3:]).max(), rel=0.2)
    assert var_bi < var_single


def test_one_vertebra_by_label(scene):
    lab = scene.phantom.labels
    init = perturb(scene.truth, OFFSET * 0.6, scene.centre_tracker)
    res = register(scene.phantom.volume, scene.xrays, init, mask=lab, labels=["vertebrae_L3"], metric="gc")
    assert res.converged, res.message
    assert mtre(res.tracker_from_ct, scene.truth, scene.target_ct) < 1.0


def test_hopeless_start_is_reported(scene):
    bad = perturb(scene.truth, np.r_[np.deg2rad([25.0, 0, -20.0]), 0.0, 0.0, 45.0], scene.centre_tracker)
    res = register(scene.phantom.volume, scene.xrays[:1], bad, roi=scene.roi, global_search=False)
    assert mtre(res.tracker_from_ct, scene.truth, scene.target_ct) > 5.0
    assert not res.converged
    assert "did not converge" in res.message


def test_evaluate_harness(scene):
    vol = prepared_volume(scene.phantom.volume)
    ev = evaluate(lambda xr, init, **kw: register(vol, xr, init, roi=scene.roi, **kw), scene.truth,
                  scene.target_ct, n=3, max_translation_mm=6.0, max_rotation_deg=3.0, seed=2, xrays=scene.xrays,
                  global_search=False)
    s = ev.summary()
    assert s["n"] == 3 and 0 <= s["success_rate"] <= 1
    # Initial mTRE bounded by the offsets: translation + rotation times the farthest target point.
    r_max = np.linalg.norm(scene.target_ct - scene.target_ct.mean(0), axis=1).max()
    assert np.all(ev.initial_mtre_mm <= 6.0 + np.deg2rad(3.0) * r_max + 1e-9)
    assert np.array_equal(ev.success, ev.final_mtre_mm < 1.0)
    assert sum(b["n"] for b in s["capture_range"]) == 3


# --- bad input ---------------------------------------------------------------------------------------------------
def test_size_mismatch(scene):
    img, p = scene.xrays[0]
    with pytest.raises(GeometryError, match="size_px"):
        register(scene.phantom.volume, [(img[:-4], p)], scene.truth)


def test_nan_pixels(scene):
    img, p = scene.xrays[0]
    img = img.copy()
    img[5, 7] = np.nan
    with pytest.raises(InputError, match="NaN"):
        register(scene.phantom.volume, [(img, p)], scene.truth)


def test_constant_image(scene):
    _, p = scene.xrays[0]
    with pytest.raises(InputError, match="constant"):
        register(scene.phantom.volume, [(np.full(p.size_px, 2.0), p)], scene.truth)


def test_detector_sees_nothing(scene):
    img, p = scene.xrays[0]
    away = p.tracker_from_source.copy()
    away[:3, 2] *= -1  # beam away from the patient
    away[:3, 0] *= -1
    p_away = Projector(p.sdd_mm, p.size_px, p.pixel_spacing_mm, None, away)
    with pytest.raises(GeometryError, match="sees none|behind the X-ray source|outside the detector"):
        register(scene.phantom.volume, [(img, p_away)], scene.truth)
    far = scene.truth.copy()
    far[:3, 3] += [500.0, 0, 0]
    with pytest.raises(GeometryError, match="sees none|outside the detector"):
        register(scene.phantom.volume, [(img, p)], far)


def test_mask_shape_checked(scene):
    img, p = scene.xrays[0]
    with pytest.raises(InputError, match="mask"):
        register(scene.phantom.volume, [(img, p, np.ones((3, 3), bool))], scene.truth)


def test_pose_at_bound_is_reported(scene):
    # A pure in-plane shift of 6 mm per axis (a strong pull) against a 3 mm search box.
    init = perturb(scene.truth, np.r_[0, 0, 0, 6.0, 0, 6.0], scene.centre_tracker)
    res = register(scene.phantom.volume, scene.xrays, init, roi=scene.roi, max_translation_mm=3.0, max_rotation_deg=1.0,
                   global_search=False)
    assert not res.converged
    assert "bound" in res.message


def test_single_view_depth_flag_on_a_depth_ambiguous_view(scene, runs):
    # A near-parallel view (source 20 m away): magnification no longer changes with depth, so one view cannot
    # see depth at all. Start 4 mm off along the beam only: the result must say its depth is unreliable.
    _, single, biplane = runs
    far = carm_view(scene.centre_tracker, sad_mm=20000.0, sdd_mm=20400.0, size_px=(128, 128),
                    pixel_spacing_mm=(1.6, 1.6))
    xr = simulate_views(scene.phantom.volume, scene.truth, [far], seed=1)
    beam = far.beam_direction
    init = perturb(scene.truth, np.r_[0.0, 0.0, 0.0, 4.0 * beam], scene.centre_tracker)
    res = register(prepared_volume(scene.phantom.volume), xr, init, roi=scene.roi)
    assert not res.depth_reliable
    assert "depth along the beam unreliable" in res.message
    assert res.to_json()["depth_reliable"] is False
    # The ordinary single view (source 600 mm) sees depth as magnification: a far smaller depth std.
    assert single.depth_std_mm is not None
    assert res.depth_std_mm is None or res.depth_std_mm > 5 * single.depth_std_mm
    # Biplane pins depth: no depth flag; its covariance is scaled by the residual's autocorrelation (F >= 1).
    assert biplane.depth_reliable and biplane.depth_std_mm is None
    assert single.covariance_factor >= 1.0 and biplane.covariance_factor >= 1.0
