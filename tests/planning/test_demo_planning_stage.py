"""The demo's planning stage reports what it measured: registration's covariance propagated as it is (no typed-in
factor) and labelled uncalibrated unless registration says otherwise; warm planning times, the first call apart."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "carmnav"
COV_CT = np.diag([2e-6, 1e-6, 3e-6, 0.09, 0.04, 0.16])  # rad^2 and mm^2, as registration reports it


def _run_stage(tmp_path, phantom, monkeypatch, calibrated=None, slow_first_s=0.0):
    import carmnav.planning._plan as plan_module
    from carmnav.demo import _stage_planning
    from carmnav.demo._context import DemoContext

    if slow_first_s:
        calls = []
        original = plan_module.attach_joints

        def slow_first(plan, request):  # inside plan_view's timed region, like a JIT compile on the first call
            calls.append(1)
            if len(calls) == 1:
                time.sleep(slow_first_s)
            return original(plan, request)

        monkeypatch.setattr(plan_module, "attach_joints", slow_first)
        # without the path check (seconds of python-fcl queries per plan), so that the warm plans' times stay far
        # below the injected first-call delay; the path check has its own tests (test_planning_path.py)
        monkeypatch.setattr(_stage_planning, "_environment", lambda *a: None)
    state = {"phantom": phantom, "tracker_from_ct_cov": COV_CT}
    if calibrated is not None:
        state["tracker_from_ct_cov_calibrated"] = calibrated
    ctx = DemoContext(out_dir=tmp_path, quick=True, state=state)
    return ctx, _stage_planning.run(ctx)


def _text(section) -> str:
    parts = [section.text or ""]
    for _, table in section.tables:
        parts += [f"{k}: {v}" for k, v in table.items()]
    return "\n".join(parts)


def test_covariance_goes_in_as_reported_and_is_labelled_uncalibrated(tmp_path, phantom_coarse, monkeypatch):
    from carmnav.ct import roi
    from carmnav.demo._room import default_room
    from carmnav.planning import plan_uncertainty

    ctx, res = _run_stage(tmp_path, phantom_coarse, monkeypatch, slow_first_s=0.5)
    labels = phantom_coarse.labels
    r = roi(labels, "vertebrae_L3")
    # the same propagation with the covariance exactly as registration gave it (the stage's own positioning
    # error for the source)
    expect = plan_uncertainty(ctx.state["plan"], default_room(phantom_coarse).tracker_from_ct, r.centre_ct,
                              cov_ct=COV_CT, cov_source=np.diag([1e-6] * 3 + [0.25] * 3),
                              roi_normal_ct=r.axes_ct[:, 1])
    unc = res.results["uncertainty"]
    assert unc["roi_shift_px_95"] == pytest.approx(expect["roi_shift_px_95"], rel=1e-9)
    assert unc["calibrated"] is False
    assert "uncalibrated" in _text(res.section)
    # warm timings: the slow first call is reported apart, not as a plan's time
    assert res.results["first_call_time_s"] >= 0.5
    for m in ("paper", "optimal"):
        assert res.results[m]["time_s"] < 0.5
    # inputs recorded in the demo's plan file
    from carmnav.planning import read_plan

    plan = read_plan(tmp_path / "planning" / "plan.json")
    assert plan["inputs"]["roi"] == "vertebrae_L3" and plan["inputs"]["cone"] == "circular"
    assert plan["uncertainty"]["calibrated"] is False


def test_a_calibrated_covariance_is_not_labelled_uncalibrated(tmp_path, phantom_coarse, monkeypatch):
    _, res = _run_stage(tmp_path, phantom_coarse, monkeypatch, calibrated=True)
    assert res.results["uncertainty"]["calibrated"] is True
    assert "uncalibrated" not in _text(res.section)


def test_no_hand_written_point_transforms_in_the_planning_files():
    """Points are moved with carmnav.geometry.apply, not ``T[:3, :3] @ p + T[:3, 3]`` by hand."""
    files = sorted((SRC / "planning").glob("*.py")) + [SRC / "cli" / "_plan.py", SRC / "demo" / "_stage_planning.py",
                                                        SRC.parents[1] / "benchmarks" / "planning.py"]
    pattern = re.compile(r"\[:3, :3\][^\n]*(\+|-)[^\n]*\[:3, 3\]")
    offenders = [f"{f.name}:{n}" for f in files for n, line in enumerate(f.read_text().splitlines(), 1)
                 if pattern.search(line)]
    assert not offenders
