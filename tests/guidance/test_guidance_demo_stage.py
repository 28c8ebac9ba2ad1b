"""The demo's guidance stage on the planning stage's plan: both bases reach the plan, no stale pose shown."""

import numpy as np


def test_guidance_stage_reaches_the_plan(tmp_path, phantom_coarse):
    from carmnav.demo import _stage_guidance, _stage_planning
    from carmnav.demo._context import DemoContext

    ctx = DemoContext(tmp_path, seed=0, quick=True)
    ctx.state["phantom"] = phantom_coarse
    _stage_planning.run(ctx)
    res = _stage_guidance.run(ctx)
    for base in ("fixed", "mobile"):
        r = res.results[base]
        assert r["done"] and r["stale_poses_shown"] == 0
        assert r["true_source_error_mm"] <= res.results["tolerances"]["source_mm"]
        assert r["true_beam_error_deg"] <= res.results["tolerances"]["beam_deg"]
        assert np.isfinite(r["update_ms_median"])
    assert res.section.figures and res.section.tables
