"""The planner uses geometry's one X-ray cone and one beam-frame formula, and refuses cones it does not know."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.geometry import Projector, XRayCone, beam_frame
from carmnav.planning import PlanningError, PlanRequest, plan_view
from carmnav.planning._candidates import _beam_frames, make_candidates
from carmnav.planning._clearance import cone_shape, field_mask

PROJ = Projector(1000.0, (256, 256), (1.0, 1.0))


def test_candidate_frames_stay_orthonormal_next_to_straight_down():
    """geometry/_source_pose.py's warning: the Rodrigues form with 1 / (1 + c) loses orthonormality for beams
    just off straight down. The planner's frames must be as good as the scalar beam_frame there."""
    eps = np.array([1e-5, 1e-6, 3e-7, 1e-8])
    b = np.c_[eps, np.zeros_like(eps), -np.sqrt(1 - eps**2)]
    frames = _beam_frames(b, np.zeros(len(b)))
    err = np.abs(np.swapaxes(frames, 1, 2) @ frames - np.eye(3)).max()
    assert err < 1e-14
    for k in range(len(b)):
        np.testing.assert_allclose(frames[k], beam_frame(b[k], 0.0), atol=1e-14)


def test_candidates_near_a_downward_beam_are_rigid():
    req = PlanRequest(roi_centre_mm=[0, 0, 0], beam_direction=[1e-6, 0, -1], projector=PROJ, near_mm=300.0,
                      far_mm=450.0)
    cand = make_candidates(req, 400.0, 0.0, 0.0, 0.0)
    r = cand.rotation[0]
    assert np.abs(r.T @ r - np.eye(3)).max() < 1e-14


@pytest.mark.parametrize("shape", ["rectangular", "circular"])
def test_the_planner_cone_is_geometry_xraycone(shape):
    cone = cone_shape(PROJ, shape)
    assert isinstance(cone, XRayCone)
    assert cone.kind == shape


def test_unknown_cone_is_refused_everywhere():
    req = PlanRequest(roi_centre_mm=[0, 0, 1000], beam_direction=[0, 0, 1], projector=PROJ)
    for call in (lambda: plan_view(req, cone="triangle"), lambda: cone_shape(PROJ, "triangle"),
                 lambda: field_mask(PROJ, "triangle")):
        with pytest.raises(PlanningError, match="unknown cone 'triangle'; use one of rectangular, circular"):
            call()


def test_plan_records_its_cone():
    req = PlanRequest(roi_centre_mm=[0, 0, 1000], beam_direction=[0, 0, 1], projector=PROJ)
    assert plan_view(req, cone="circular").cone == "circular"
    assert plan_view(req).cone == "rectangular"
