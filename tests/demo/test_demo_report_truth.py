"""The demo report says what it measured: warm timings, what the DRR stage compares, the views' names."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "carmnav"


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    from carmnav.demo import run_demo

    out = tmp_path_factory.mktemp("demo")
    results = run_demo(out, quick=True, progress=False)
    return out, results


def test_timed_calls_exclude_the_first_call():
    """The DRR stage's timer: one untimed warm-up call (a slow first call, like a JIT compile), then the median."""
    from carmnav.demo._stage_drr import REPEATS, _median_ms

    calls = []

    def fn():
        calls.append(1)
        if len(calls) == 1:
            time.sleep(0.3)  # the first call is the slow one
        return len(calls)

    out, ms = _median_ms(fn)
    assert len(calls) == REPEATS + 1 and out == REPEATS + 1
    assert ms < 100.0


def test_warm_up_runs_before_the_stages_and_is_reported(quick_demo):
    out, results = quick_demo
    assert results["warm_up_s"] > 0
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["warm_up_s"] == pytest.approx(results["warm_up_s"])
    html = (out / "report.html").read_text()
    timing = html[html.index(">Timing</h2>"):]
    assert "warm-up" in timing and "after the warm-up" in timing
    for stage in results["stages"]:
        assert f"stage: {stage}" in timing


def test_the_drr_stage_checks_fast_against_exact_and_compares_it_with_joseph(quick_demo):
    _, results = quick_demo
    drr = results["stages"]["drr"]
    for view in ("ap", "lateral"):
        r = drr[view]
        # fast and exact: one algorithm, two implementations: equal up to float32 rounding
        assert r["fast_vs_exact_max_abs_diff_rel"] < 1e-5
        # joseph integrates the interpolated volume: close, but not equal
        assert 0.99 < r["fast_vs_joseph_ncc"] < 1.0
        assert r["fast_vs_joseph_max_abs_diff_rel"] > 1e-4
        assert all(r[f"{m}_ms"] > 0 for m in ("fast", "exact", "joseph"))
    html = (quick_demo[0] / "report.html").read_text()
    assert "same exact radiological path" in html and "interpolated volume" in html


def test_drr_views_are_the_planning_views():
    """AP: source anterior, beam anterior -> posterior; lateral: source at the patient's right (planning's rules)."""
    from carmnav.demo._room import default_room
    from carmnav.demo._stage_drr import VIEWS, shot_poses
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.planning import VIEW_KINDS

    room = default_room(make_phantom(0, PhantomConfig(spacing_mm=4.0)))
    centre = np.array([10.0, -5.0, 1000.0])
    poses = shot_poses(room, centre)
    assert set(poses) == set(VIEWS) and set(VIEWS) <= set(VIEW_KINDS)
    ct_from_tracker = np.linalg.inv(room.tracker_from_ct)
    expected_beam_ct = {"ap": [0.0, -1.0, 0.0], "lateral": [-1.0, 0.0, 0.0]}  # RAS: -y posterior, -x left
    for name, pose in poses.items():
        np.testing.assert_allclose(ct_from_tracker[:3, :3] @ pose[:3, 2], expected_beam_ct[name], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(pose[:3, 3] - centre), 600.0)
        np.testing.assert_allclose(pose[:3, 1], [-1.0, 0.0, 0.0], atol=1e-12)  # rows towards the feet


def test_no_section_calls_the_ap_view_pa(quick_demo):
    """Every section names the anterior-source exposure AP, as carmnav.planning and registration.carm_view do."""
    html = re.sub(r"data:image/png;base64,[^']*", "", (quick_demo[0] / "report.html").read_text())  # text only
    assert not re.search(r"\bPA\b", html)


def test_no_hand_written_point_transforms_in_the_demo_and_report_files():
    """Points are moved with carmnav.geometry.apply, not ``T[:3, :3] @ p + T[:3, 3]`` by hand."""
    files = [SRC / "demo" / f for f in ("_run.py", "_context.py", "_room.py", "_stage_drr.py", "_stage_phantom.py",
                                        "__init__.py")] + sorted((SRC / "report").glob("*.py"))
    pattern = re.compile(r"\[:3, :3\][^\n]*\+[^\n]*\[:3, 3\]")
    offenders = [f"{f.name}:{n}" for f in files for n, line in enumerate(f.read_text().splitlines(), 1)
                 if pattern.search(line)]
    assert not offenders
