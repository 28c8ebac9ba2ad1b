"""register_once split into its steps, options in one frozen RegistrationSettings, thresholds as named constants
(issue 9)."""

import dataclasses

import numpy as np
import pytest

from carmnav.registration import perturb, prepared_volume, register_once
from carmnav.registration._register import (
    AT_BOUND_FRACTION,
    DEPTH_STD_MAX_MM,
    SIMILARITY_THRESHOLD_GC,
    STRUCTURE_MAX,
    RegistrationSettings,
    _verdict,
    _views_step,
)

OFFSET = np.r_[np.deg2rad([1.0, -1.5, 1.0]), 3.0, -2.0, 2.5]


def test_settings_are_frozen_and_carry_the_named_thresholds():
    s = RegistrationSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    assert s.depth_std_max_mm == DEPTH_STD_MAX_MM == 0.2
    assert s.structure_max is None and s.similarity_threshold is None  # resolved to the named constants
    assert 0.5 < SIMILARITY_THRESHOLD_GC < 1.0 and STRUCTURE_MAX is None and AT_BOUND_FRACTION == 0.8
    # Each threshold's docstring (the string after its assignment) says where it was chosen: commit and cases.
    import inspect
    import re

    from carmnav.registration import _register

    src = inspect.getsource(_register)
    for name in ("SIMILARITY_THRESHOLD_GC", "STRUCTURE_MAX", "DEPTH_STD_MAX_MM", "AT_BOUND_FRACTION"):
        doc = re.search(rf'^{name} = (?:[0-9.]+|None)\n"""(.*?)"""', src, re.S | re.M)
        assert doc is not None, name
        assert re.search(r"commit\s+[0-9a-f]{7}", doc.group(1)) and ("case" in doc.group(1)), name
    # The tuned ones name the script and the seeds that chose them.
    for name in ("SIMILARITY_THRESHOLD_GC", "STRUCTURE_MAX", "COVARIANCE_SCALE", "COVARIANCE_STRUCTURE_MAX",
                 "COVARIANCE_SCALE_STRUCTURED", "COVARIANCE_STRUCTURE_MAX_STRUCTURED"):
        doc = re.search(rf'^{name} = .*?\n"""(.*?)"""', src, re.S | re.M)
        assert doc is not None and "registration_verdict.py" in doc.group(1) and "seeds" in doc.group(1), name
    with pytest.raises(TypeError, match="unexpected keyword"):
        register_once(None, [], None, max_iteratons=3)


def test_settings_argument_and_keyword_options_give_the_same_result(scene):
    init = perturb(scene.truth, OFFSET, scene.centre_tracker)
    vol = prepared_volume(scene.phantom.volume)
    opts = {"global_search": False, "max_iterations": 4, "depth_search_mm": 0.0, "fine_px": 64}
    a = register_once(vol, scene.xrays[:1], init, roi=scene.roi, **opts)
    b = register_once(vol, scene.xrays[:1], init, roi=scene.roi, settings=RegistrationSettings(**opts))
    c = register_once(vol, scene.xrays[:1], init, roi=scene.roi, settings=RegistrationSettings(fine_px=64),
                      global_search=False, max_iterations=4, depth_search_mm=0.0)
    for r in (b, c):
        np.testing.assert_array_equal(r.tracker_from_ct, a.tracker_from_ct)
        assert r.message == a.message and r.iterations == a.iterations
    # Calibrated exactly when a calibration factor was applied; the JSON says the same.
    assert a.covariance_calibrated == (a.covariance_scale != 1.0) == a.to_json()["covariance_calibrated"]


@pytest.fixture(scope="module")
def problem(scene):
    return _views_step(prepared_volume(scene.phantom.volume), scene.xrays[:1], scene.truth, scene.roi, None, None,
                       RegistrationSettings())


def test_views_step_crops_around_the_target_and_resolves_thresholds(scene, problem):
    pb = problem
    assert pb.ncc_threshold == 0.9 and pb.similarity_threshold == SIMILARITY_THRESHOLD_GC
    (crop,) = pb.crops
    c, f = pb.pyramid[0]
    assert c >= f and crop.shape[0] % 2 ** c == 0 and crop.shape[1] % 2 ** c == 0
    # The target centre projects inside the crop.
    uv = crop.projector.project(pb.centre_at(scene.truth)[None])[0]
    assert 0 <= uv[0] < crop.shape[1] and 0 <= uv[1] < crop.shape[0]


def test_at_bound_fraction_of_the_search_box(scene, problem):
    pb = problem
    scale = np.r_[np.full(3, 1.0 / pb.radius), np.ones(3)]
    t_max = pb.settings.max_translation_mm
    for frac, expected in ((AT_BOUND_FRACTION - 0.01, False), (AT_BOUND_FRACTION + 0.01, True)):
        pose = perturb(pb.init, np.r_[0.0, 0.0, 0.0, frac * t_max, 0.0, 0.0], pb.centre_at(pb.init))
        assert pb.at_bound(pose, scale) is expected


def test_verdict_from_the_final_values(problem):
    pb = problem
    beam = pb.views[0].projector.beam_direction
    cov = np.zeros((6, 6))
    cov[3:, 3:] = np.outer(beam, beam) * 0.1 ** 2 + np.eye(3) * 1e-6  # 0.1 mm along the beam
    ok = _verdict(pb, pb.init, 0.95, np.array([0.97]), False, cov, {"edge": False})
    assert ok.converged and ok.depth_reliable and ok.depth_std_mm == pytest.approx(np.sqrt(0.01 + 1e-6))
    low = _verdict(pb, pb.init, 0.7, np.array([0.85]), True, cov, None)
    assert not low.converged and low.low_similarity
    assert "0.850 (X-ray 0) below the threshold 0.9" in low.message and "bound" in low.message
    wide = cov * (3 * DEPTH_STD_MAX_MM / 0.1) ** 2
    deep = _verdict(pb, pb.init, 0.95, np.array([0.97]), False, wide, {"edge": True})
    assert deep.converged and not deep.depth_reliable
    assert "depth along the beam unreliable" in deep.message and "edge" in deep.message


def test_verdict_flags_a_structured_residual_and_calibration_applies_only_to_its_kind(problem):
    from carmnav.registration._register import (
        COVARIANCE_SCALE,
        COVARIANCE_SCALE_STRUCTURED,
        COVARIANCE_STRUCTURE_MAX,
        COVARIANCE_STRUCTURE_MAX_STRUCTURED,
        _covariance_scale,
    )

    pb = problem
    beam = pb.views[0].projector.beam_direction
    cov = np.zeros((6, 6))
    cov[3:, 3:] = np.outer(beam, beam) * 0.1 ** 2 + np.eye(3) * 1e-6
    assert pb.structure_max is STRUCTURE_MAX is None  # by default no limit on the residual's structure
    free = _verdict(pb, pb.init, 0.95, np.array([0.97]), False, cov, {"edge": False}, structure=1e6)
    assert free.converged
    pb = dataclasses.replace(pb, structure_max=27.0)  # a limit given (RegistrationSettings.structure_max)
    ok = _verdict(pb, pb.init, 0.95, np.array([0.97]), False, cov, {"edge": False}, structure=26.5)
    bad = _verdict(pb, pb.init, 0.95, np.array([0.97]), False, cov, {"edge": False}, structure=27.5)
    assert ok.converged and not bad.converged and bad.low_similarity
    assert "residual is structured" in bad.message and "27" in bad.message
    k = COVARIANCE_SCALE.get(1)
    f_max = COVARIANCE_STRUCTURE_MAX[1]
    assert _covariance_scale(pb, ok, None, 0.9 * f_max) == k  # gc, scatter, no mask, converged, reliable depth
    assert _covariance_scale(pb, bad, None, 0.9 * f_max) is None  # not converged: no calibration claimed
    assert _covariance_scale(pb, ok, np.ones(3, bool), 0.9 * f_max) is None  # a mask: not the calibrated kind
    # more structured than the phantom's calibration cases: the second tier (the chest CT's), then none
    f2_max = COVARIANCE_STRUCTURE_MAX_STRUCTURED[1]
    assert f_max < f2_max and COVARIANCE_SCALE_STRUCTURED[1] != k
    assert _covariance_scale(pb, ok, None, 1.1 * f_max) == COVARIANCE_SCALE_STRUCTURED[1]
    assert _covariance_scale(pb, ok, None, f2_max) == COVARIANCE_SCALE_STRUCTURED[1]
    assert _covariance_scale(pb, bad, None, 1.1 * f_max) is None
    assert _covariance_scale(pb, ok, None, 1.01 * f2_max) is None
    assert _covariance_scale(pb, ok, None, float("nan")) is None
    assert _covariance_scale(pb, ok, None, None) is None  # no structure statistic (a metric without a pixel layout)
