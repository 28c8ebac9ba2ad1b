"""The demo's scene stage: the report section's pictures (home pose, and the planned ghost) and its results."""

from __future__ import annotations

import io

import numpy as np


def _picture(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(float)


def test_scene_stage_draws_home_and_the_ghost(tmp_path, phantom_coarse, demo_model):
    from carmnav.demo._context import DemoContext
    from carmnav.demo._stage_scene import NAME, run

    plan = demo_model.run_plan("ap")
    ctx = DemoContext(tmp_path, quick=True, state={"phantom": phantom_coarse, "plan": plan})
    res = run(ctx)
    assert NAME == "scene"
    assert len(res.section.figures) == 2
    home, ghost = (_picture(f[1]) for f in res.section.figures)
    assert home.std() > 10 and ghost.std() > 10
    assert home.shape == ghost.shape and np.mean(np.abs(home - ghost).max(axis=2) > 40) > 0.002  # the ghost drawn
    assert res.results["ghost_source_error_mm"] < 1e-4  # the ghost's focal spot is the planned one
    assert res.results["home"]["hands_in_beam"] == [False]
    assert [m["joint"] for m in res.results["moves"]] == [m["joint"] for m in demo_model.remaining_moves()]


def test_scene_stage_without_a_plan_draws_home_only(tmp_path, phantom_coarse):
    from carmnav.demo._context import DemoContext
    from carmnav.demo._stage_scene import run

    res = run(DemoContext(tmp_path, quick=True, state={"phantom": phantom_coarse}))
    assert len(res.section.figures) == 1 and "ghost_source_error_mm" not in res.results
