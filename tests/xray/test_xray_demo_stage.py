"""The demo stage of carmnav.xray, run alone on the quick phantom: its results are physical and JSON-ready."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("spekpy")
pytest.importorskip("xraydb")


def test_xray_demo_stage_quick(tmp_path):
    from carmnav.demo import _stage_phantom, _stage_xray
    from carmnav.demo._context import DemoContext

    ctx = DemoContext(out_dir=tmp_path, seed=0, quick=True)
    _stage_phantom.run(ctx)
    res = _stage_xray.run(ctx)
    r = res.results
    json.dumps(r)
    assert r["log_vs_drr_ncc"] > 0.95  # the same anatomy through a different forward model
    assert 0.0 < r["spr_median_in_body"] < 1.0  # behind a 10:1 grid
    assert 2.0 < r["hvl_mm_al"] < 4.0 and 35.0 < r["mean_energy_kev"] < 50.0
    assert res.section.figures and "xray_physics_ap" in ctx.state
