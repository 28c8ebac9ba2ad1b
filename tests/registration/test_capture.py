"""The wider capture range: the NCC template search (against a brute-force NCC) and its candidate starts, judged
on exposures of the exact (Siddon) renderer with noise and scatter (the template is the fast renderer's DRR of the
prepared volume at half resolution), from starts one vertebra off and turned, where one run ends wrong."""

import numpy as np
import pytest

from carmnav.geometry import apply
from carmnav.registration import mtre, perturb, prepared_volume, register
from carmnav.registration._capture import ncc_map, start_candidates
from carmnav.registration._pose import offset_params
from carmnav.registration._register import _box_corners


def _brute_ncc(image, t):
    h, w = t.shape
    out = np.zeros((image.shape[0] - h + 1, image.shape[1] - w + 1))
    tz = t - t.mean()
    for y in range(out.shape[0]):
        for x in range(out.shape[1]):
            win = image[y:y + h, x:x + w]
            wz = win - win.mean()
            out[y, x] = (wz * tz).sum() / np.sqrt((wz * wz).sum() * (tz * tz).sum())
    return out


def test_ncc_map_equals_the_brute_force_ncc():
    rng = np.random.default_rng(4)
    image = rng.normal(size=(21, 26)).cumsum(axis=1)  # not white: windows differ in mean and spread
    t = rng.normal(size=(6, 8))
    np.testing.assert_allclose(ncc_map(image, t), _brute_ncc(image, t), atol=1e-9)


def test_ncc_map_peaks_at_an_embedded_template_and_ignores_gain_and_offset():
    rng = np.random.default_rng(5)
    image = rng.normal(size=(40, 50))
    t = 3.0 * image[12:22, 30:41] + 7.0
    m = ncc_map(image, t)
    assert np.unravel_index(np.argmax(m), m.shape) == (12, 30)
    assert m[12, 30] == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.abs(m) <= 1.0 + 1e-9)
    with pytest.raises(ValueError, match="fit"):
        ncc_map(image[:5, :5], t)


def _hard_start(scene, shift_mm=34.0, turn_deg=10.0):
    """Truth moved one vertebra along the spine (the tracker's z: the phantom's cranio-caudal axis) and turned about
    the AP beam through the target."""
    turn = np.deg2rad(turn_deg) * scene.projectors[0].beam_direction
    return perturb(scene.truth, np.r_[turn, 4.0, 0.0, shift_mm], scene.centre_tracker)


def _box(scene):
    return _box_corners(scene.target_ct.min(axis=0), scene.target_ct.max(axis=0))


@pytest.mark.parametrize("n_views", [1, 2])
def test_a_candidate_start_lies_at_the_true_pose(scene, n_views):
    vol = prepared_volume(scene.phantom.volume)
    start = _hard_start(scene)
    centre_ct = scene.target_ct.mean(axis=0)
    assert np.linalg.norm(apply(start, centre_ct[None])[0] - scene.centre_tracker) > 30.0
    cands = start_candidates(vol, scene.xrays[:n_views], start, _box(scene), n=3)
    assert 1 <= len(cands) <= 3
    assert all(cands[i][1] >= cands[i + 1][1] for i in range(len(cands) - 1))
    errs = []
    for pose, _ in cands:
        err = offset_params(scene.truth, pose, scene.centre_tracker)
        # one view: the lattice lies in the plane perpendicular to the beam, so depth keeps the start's error
        t = err[3:] if n_views == 2 else err[3:] - (err[3:] @ scene.projectors[0].beam_direction) * \
            scene.projectors[0].beam_direction
        errs.append((np.linalg.norm(t), np.rad2deg(np.linalg.norm(err[:3]))))
    # within a pixel or two of the truth in translation and within one step of the turns (6 deg) in rotation
    assert any(t < 3.0 and r < 6.0 for t, r in errs), errs


def test_register_recovers_a_start_one_vertebra_off_that_one_run_does_not(scene):
    vol = prepared_volume(scene.phantom.volume)
    start = _hard_start(scene)
    roi = scene.roi
    one_run = register(vol, scene.xrays[:1], start, roi=roi, restarts=0)
    assert mtre(one_run.tracker_from_ct, scene.truth, scene.target_ct) > 5.0  # a wrong optimum
    assert not one_run.converged
    res = register(vol, scene.xrays[:1], start, roi=roi)
    assert res.attempts >= 2
    assert mtre(res.tracker_from_ct, scene.truth, scene.target_ct) < 2.0
    assert res.converged, res.message
