"""The demo's registration stage names its exposures as carmnav.planning names views (issue 9: "AP" in one
report section and "PA" in the next)."""

import inspect

import numpy as np

from carmnav.demo import _stage_registration as stage
from carmnav.planning import view_direction
from carmnav.registration import carm_view


def test_view_names_are_the_planning_views_of_the_exposures():
    # The stage's exposures: carm_view at lao 0 and 90 in the CT frame (RAS+); planning's beam for the same names.
    sides = {"ap": "anterior", "lateral": "left"}
    for lao, name in zip((0.0, 90.0), stage.VIEW_NAMES, strict=True):
        beam = carm_view(np.zeros(3), lao_deg=lao).beam_direction
        kind = name.lower()
        np.testing.assert_allclose(beam, view_direction(kind, source_side=sides[kind]), atol=1e-12)


def test_stage_text_uses_no_other_name():
    src = inspect.getsource(stage.run)
    assert "PA" not in src.replace("PANEL", "")
