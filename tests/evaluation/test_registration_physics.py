"""The independent registration case (issue 10, item 2): physics X-rays of the patient, a different planning CT.

Checked against expectations that do not come from the registration's model: the planning CT is the patient
resampled by trilinear interpolation (scipy's RegularGridInterpolator as the second implementation) on another
grid, with the HU noise asked for; the physics image shows beam hardening (a DRR does not); the verdict passes a
right pose and flags a wrong one on seeds that benchmarks/registration_verdict.py did not tune on (tuning seeds
101, 102); the calibrated 95 % ellipsoid holds within a wide binomial bound on a handful of such cases.
"""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.evaluation._registration import (
    _physics_scene,
    physics_registration_case,
    physics_registration_cases,
    planning_ct,
)
from carmnav.geometry import apply
from carmnav.phantom import PhantomConfig, make_phantom

# The benchmark's scene (benchmarks/registration_verdict.py): the verdict's thresholds were tuned on it.
SCENE = {"size_px": 256, "pixel_spacing_mm": 1.2, "phantom_spacing_mm": 1.0}
KEY = ("phantom", 0, 1.0, 256, 1.2, 1.3, 15.0, 0.0, 0)  # the arguments of _physics_scene for SCENE
CHI2_3_95 = 7.814727903251178


@pytest.fixture(scope="module")
def small_phantom():
    return make_phantom(0, PhantomConfig(spacing_mm=2.0))


def test_planning_ct_is_the_patient_on_another_grid(small_phantom):
    from scipy.interpolate import RegularGridInterpolator

    vol = small_phantom.volume
    plan = planning_ct(vol, spacing_factor=1.3, noise_hu=0.0, origin_shift=0.37)
    np.testing.assert_allclose(plan.spacing, 1.3 * vol.spacing, rtol=1e-9)
    assert plan.shape != vol.shape
    # The first voxel centre moved by 0.37 new voxels along each axis: no planning sample on a patient voxel.
    shift_vox = np.linalg.solve(vol.ct_from_voxel, plan.ct_from_voxel[:, 3])[:3]
    np.testing.assert_allclose(shift_vox, 0.37 * 1.3, atol=1e-9)
    # Trilinear resampling, checked against scipy's interpolator at random planning voxels.
    rng = np.random.default_rng(3)
    ijk = np.stack([rng.integers(0, n, 200) for n in plan.shape], axis=1)
    p_vox = apply(np.linalg.inv(vol.ct_from_voxel) @ plan.ct_from_voxel, ijk.astype(float))
    interp = RegularGridInterpolator([np.arange(n) for n in vol.shape], vol.hu.astype(np.float64))
    np.testing.assert_allclose(plan.hu[tuple(ijk.T)], interp(p_vox), atol=0.05)


def test_planning_ct_noise_and_warp(small_phantom):
    vol = small_phantom.volume
    clean = planning_ct(vol, noise_hu=0.0)
    noisy = planning_ct(vol, noise_hu=15.0, seed=4)
    d = (noisy.hu - clean.hu).ravel()
    assert abs(d.std() - 15.0) < 0.3 and abs(d.mean()) < 0.3
    lab = small_phantom.labels
    c = apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))).mean(axis=0)
    warped = planning_ct(vol, noise_hu=0.0, warp_mm=4.0, warp_centre_ct=c + [0, 70.0, 0], keep_centre_ct=c)
    p = apply(clean.ct_from_voxel, np.argwhere(np.ones(clean.shape, bool)).astype(float)).reshape(*clean.shape, 3)
    dist = np.linalg.norm(p - c, axis=-1)
    changed = np.abs(warped.hu - clean.hu) > 1.0
    assert not changed[dist < 40.0].any()  # the target's neighbourhood is untouched
    assert changed[np.linalg.norm(p - (c + [0, 70.0, 0]), axis=-1) < 30.0].any()  # the tissue there moved


@pytest.fixture(scope="module")
def scene():
    return _physics_scene(*KEY)


def test_the_xray_is_not_the_registrations_drr(scene):
    """The physics image is polychromatic: its log grows slower than linearly with the DRR's line integral of the
    planning CT (beam hardening), which a DRR-made X-ray would not show; and the grids differ."""
    from carmnav.drr import render
    from carmnav.xray import PhysicsModel, physics_from_mass

    dv, pts, truth, projectors, mass, materials, box, grid = scene
    assert grid["planning_shape"] != grid["patient_shape"]
    np.testing.assert_allclose(grid["planning_spacing_mm"], 1.3 * np.asarray(grid["patient_spacing_mm"]))
    shot = physics_from_mass(mass[0], projectors[0], PhysicsModel(noise=False), materials=materials)
    drr = render(dv, truth, projectors[0], method="fast")
    body = drr > 0.5
    lo = body & (drr < np.quantile(drr[body], 0.3))
    hi = body & (drr > np.quantile(drr[body], 0.9))
    # Effective attenuation per unit DRR line integral: lower through thick parts (a harder beam).
    ratio_lo = np.median(shot.log[lo] / drr[lo])
    ratio_hi = np.median(shot.log[hi] / drr[hi])
    assert ratio_hi < 0.97 * ratio_lo
    # Not an affine map of the DRR either: the best affine fit leaves a residual of several % of the range.
    a, b = np.polyfit(drr[body], shot.log[body], 1)
    resid = shot.log[body] - (a * drr[body] + b)
    assert resid.std() > 0.01 * np.ptp(shot.log[body])


def _vertebra_pitch_offset(pts):
    """An offset (6,) that moves the target by one vertebra (the phantom's L2 to L3 centre distance) upwards."""
    ph = make_phantom(0, PhantomConfig(spacing_mm=1.0))
    lab = ph.labels
    c2, c3 = (apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of(n))).mean(axis=0)
              for n in ("vertebrae_L2", "vertebrae_L3"))
    return np.r_[0.0, 0.0, 0.0, 0.0, 0.0, np.linalg.norm(c2 - c3)]


@pytest.mark.parametrize("views", [1, 2])
def test_verdict_passes_a_right_pose_and_flags_a_wrong_one(scene, views):
    """Seed 301 (not a tuning seed): a start 4 mm / 2 deg off comes back right and is called converged; a local
    registration (no global stage) from a start one vertebra off locks onto the neighbouring vertebra, a wrong
    optimum, and is flagged."""
    (case,) = physics_registration_cases(1, seed=301, max_translation_mm=4.0, max_rotation_deg=2.0, views=views,
                                         **SCENE).values()
    right = physics_registration_case(**case, restarts=0)
    assert right["final_mtre_mm"] <= 2.0
    assert right["converged"] and right["depth_reliable"], right["message"]
    wrong_case = dict(case, offset=_vertebra_pitch_offset(scene[1]).tolist())
    wrong = physics_registration_case(**wrong_case, restarts=0, options={"global_search": False})
    assert wrong["final_mtre_mm"] > 2.0
    assert not wrong["converged"], wrong["message"]
    # Flagged by the tuned tests (similarity or residual structure), not by the search box.
    assert "below the threshold 0.83" in wrong["message"] or "structured" in wrong["message"], wrong["message"]


def test_calibrated_ellipsoid_covers_the_error_on_held_out_cases():
    """Six biplane cases of seed 302 (not a tuning seed): the target-centre translation error lies inside the
    calibrated 95 % ellipsoid in at least 4 of those called converged (binomial(6, 0.95): P(<= 3) < 0.3 %)."""
    cases = physics_registration_cases(6, seed=302, max_translation_mm=10.0, max_rotation_deg=5.0, views=2,
                                       **SCENE)
    inside, n = 0, 0
    for p in cases.values():
        d = physics_registration_case(**p, restarts=0)
        if not (d["converged"] and d["covariance_calibrated"]):
            continue
        n += 1
        c = np.asarray(d["covariance_centre"])[3:, 3:]
        e = np.asarray(d["error_centre"])[3:]
        inside += float(e @ np.linalg.solve(c, e)) <= CHI2_3_95
    assert n >= 5
    assert inside >= n - 2
