"""Guidance: targets from a plan, the remaining moves, the done state, and never a stale pose shown as current."""

import json

import numpy as np
import pytest
from _guidance_plans import DEVICE, Q_TARGET, T_BASE, plan_for
from typer.testing import CliRunner

from carmnav.guidance import (
    GuidanceError,
    Guide,
    SimulatedOperator,
    Tolerances,
    format_state,
    simulate_guidance,
    state_table,
    target_from_plan,
)
from carmnav.kinematics import JOINT_KEYS
from carmnav.tracking import SimulatedTracker, TrackerFrame


def test_target_from_plan_and_its_refusals():
    t = target_from_plan(plan_for(), "mobile", DEVICE)
    assert np.allclose(t.q, Q_TARGET) and t.device == DEVICE.name and t.reachable
    with pytest.raises(GuidanceError, match="no joints_fixed_base"):
        target_from_plan(plan_for(), "fixed", DEVICE)
    with pytest.raises(GuidanceError, match="not 'arcadis-varic'"):
        target_from_plan(plan_for(device="ziehm-vision"), "mobile", DEVICE)
    no_base = {**plan_for(), "tracker_from_base": None}
    with pytest.raises(GuidanceError, match="tracker_from_base"):
        target_from_plan(no_base, "mobile", DEVICE)


def test_moves_have_the_remaining_sign_and_unit_base_first():
    q_now = DEVICE.home.copy()
    sim = SimulatedTracker(DEVICE, T_BASE, q_now, noise_mm=0.0, latency_s=0.0)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE)
    s = g.update(sim.latest(1.0), 1.0)
    assert s.status == "move" and [m.joint for m in s.moves] == list(JOINT_KEYS)
    expect = Q_TARGET - q_now
    for i, m in enumerate(s.moves):
        angle = m.unit == "deg"
        assert np.isclose(m.remaining, np.degrees(expect[i]) if angle else expect[i], atol=1e-5)
        assert m.unit == ("deg" if i in (2, 4, 6, 7) else "mm")
    assert s.next_move.joint == "base_x_mm" and s.next_move.remaining > 0
    assert "base_x_mm +250.0 mm" in s.message
    # with the base at its target the next move is the first arm joint out of tolerance
    q_base_done = q_now.copy()
    q_base_done[:3] = Q_TARGET[:3]
    sim.set_joints(q_base_done, 1.0)
    s = g.update(sim.latest(2.0), 2.0)
    assert s.next_move.joint == "lift_mm" and all(m.within for m in s.moves[:3])
    assert "lift_mm" in format_state(s)
    state_table(s)  # renders


def _start():
    q = Q_TARGET.copy()
    q[:3] -= [600.0, -400.0, 0.3]
    q[3:] = DEVICE.home[3:]
    return q


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_loop_reaches_done_and_the_true_pose_is_within_tolerance(seed):
    tol = Tolerances()
    sim = SimulatedTracker(DEVICE, T_BASE, _start(), noise_mm=0.25, dropout=0.05, seed=seed)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE, tol)
    run = simulate_guidance(g, sim, SimulatedOperator(DEVICE, seed=seed), steps=4000)
    assert run.done, format_state(run.states[-1])
    # judged on the ground truth, not on the readings guidance used
    truth = T_BASE @ DEVICE.fk(run.q_true[-1])
    plan = T_BASE @ DEVICE.fk(Q_TARGET)
    assert np.linalg.norm(truth[:3, 3] - plan[:3, 3]) <= tol.source_mm
    assert np.degrees(np.arccos(np.clip(truth[:3, 2] @ plan[:3, 2], -1, 1))) <= tol.beam_deg
    # the base moved first: no arm joint changed before the base was in tolerance for the first time
    qs = np.array(run.q_true)
    first_arm = np.flatnonzero(np.any(np.abs(qs[:, 3:] - qs[0, 3:]) > 1e-12, axis=1))[0]
    assert np.all(np.abs(qs[first_arm, :3] - Q_TARGET[:3]) <= tol.per_joint()[:3] + 2.0)


def test_no_stale_pose_is_ever_shown_under_dropouts():
    max_age = 0.15
    sim = SimulatedTracker(DEVICE, T_BASE, _start(), rate_hz=30.0, latency_s=0.03, dropout=0.25, dropout_burst=8,
                           seed=11)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE, max_age_s=max_age)
    run = simulate_guidance(g, sim, SimulatedOperator(DEVICE, seed=4), steps=1500, stop_when_done=False)
    shown = stopped = 0
    for s in run.states:
        # the newest delivered frame, found independently of tracker.latest: the last frame index whose capture
        # time is at or before now - latency and which is not dropped
        k = int(np.floor((s.now_s - sim.latency_s) * sim.rate_hz + 1e-9))
        while k >= 0 and sim.dropped(k):
            k -= 1
        fresh = k >= 0 and s.now_s - sim.capture_time(k) <= max_age
        if s.shows_pose:
            shown += 1
            assert s.frame_index == k and np.isclose(s.timestamp_s, sim.capture_time(k))
            assert 0 <= s.now_s - s.timestamp_s <= max_age
            assert s.status in ("move", "done", "check")
        else:
            stopped += 1
            assert s.status == "stopped" and s.timestamp_s is None and s.moves == () and s.q is None
            assert not fresh or "markers" in s.message
        if not fresh:
            assert not s.shows_pose and ("stale" in s.message or (k < 0 and "no tracking data" in s.message))
    assert shown > 100 and stopped > 20  # both cases were exercised


def test_operator_halts_while_guidance_is_stopped():
    sim = SimulatedTracker(DEVICE, T_BASE, _start(), dropout=0.3, dropout_burst=10, seed=5)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE, max_age_s=0.1)
    run = simulate_guidance(g, sim, SimulatedOperator(DEVICE, seed=5), steps=600, stop_when_done=False)
    qs = np.array(run.q_true)
    for k, s in enumerate(run.states[:-1]):
        if s.status == "stopped":
            assert np.array_equal(qs[k + 1], qs[k])
    assert any(s.status == "stopped" for s in run.states)


def test_occluded_source_stops_guidance_then_it_resumes():
    q = DEVICE.home.copy()
    q[7] = np.radians(70.0)  # source markers out of view
    sim = SimulatedTracker(DEVICE, T_BASE, q)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE)
    s = g.update(sim.latest(1.0), 1.0)
    assert s.status == "stopped" and "source markers" in s.message and not s.shows_pose
    q[7] = 0.0
    sim.set_joints(q, 1.0)
    assert g.update(sim.latest(1.5), 1.5).shows_pose


def test_latency_above_the_age_limit_never_shows_a_pose():
    sim = SimulatedTracker(DEVICE, T_BASE, DEVICE.home, latency_s=0.3)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE, max_age_s=0.2)
    states = [g.update(sim.latest(t), t) for t in np.linspace(0.5, 3, 40)]
    assert all(s.status == "stopped" and "stale" in s.message for s in states)


def test_future_frames_no_bodies_and_time_going_back_stop():
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE)
    sim = SimulatedTracker(DEVICE, T_BASE, DEVICE.home, noise_mm=0.0, latency_s=0.0)
    f = sim.latest(2.0)
    assert "future" in g.update(f, f.timestamp_s - 0.5).message
    assert "no tracking data" in g.update(None, 2.0).message
    assert g.update(f, f.timestamp_s + 0.01).shows_pose
    older = sim.frame(f.index - 3)
    assert "older than one already shown" in g.update(older, f.timestamp_s + 0.02).message
    blind = SimulatedTracker(DEVICE, T_BASE, DEVICE.home, visible_bodies=())
    s = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE).update(blind.latest(1.0), 1.0)
    assert "sees no C-arm body" in s.message
    empty = TrackerFrame(1.0, 30, {})
    assert Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE).update(empty, 1.0).status == "stopped"


# --- the command line -------------------------------------------------------------------------------------------
def _plan_file(tmp_path):
    from carmnav.io import write_json

    p = plan_for()
    p.update(source_pose={}, mode="translation")
    write_json(tmp_path / "plan.json", p)
    return tmp_path / "plan.json"


def test_cli_guide_sim_operator_reaches_done_and_logs_every_state(tmp_path):
    from carmnav.cli import app

    plan = _plan_file(tmp_path)
    res = CliRunner().invoke(app, ["guide", "--plan", str(plan), "--steps", "3000", "--operator", "sim",
                                   "--dropout", "0.05", "--log", str(tmp_path / "log.json")])
    assert res.exit_code == 0, res.output
    assert "DONE" in res.output and "done after" in res.output
    log = json.loads((tmp_path / "log.json").read_text())
    assert log["states"][-1]["status"] == "done"
    for s in log["states"]:
        assert (s["joints"] is None) == (s["status"] == "stopped")
        if s["joints"] is not None:
            assert 0 <= s["now_s"] - s["timestamp_s"] <= 0.2


def test_cli_guide_bad_input_is_one_line_exit_2(tmp_path, capsys):
    from carmnav.cli._main import main

    plan = _plan_file(tmp_path)
    other = json.loads(plan.read_text())
    other["joints_mobile_base"]["device"] = "no-such-device"
    (tmp_path / "other.json").write_text(json.dumps(other))
    cases = [["--base", "sideways"], ["--tracker", "ndi"], ["--base", "fixed"], ["--max-age-ms", "0"],
             ["--operator", "sim", "--tracker", "igtl://127.0.0.1:18944"], ["--plan", str(tmp_path / "other.json")],
             ["--plan", str(tmp_path / "missing.json")], ["--preview", str(tmp_path / "p.json")]]
    for args in cases:
        with pytest.raises(SystemExit) as e:
            main(["guide", "--plan", str(plan), "--steps", "5", *args])
        err = capsys.readouterr().err
        assert e.value.code == 2, (args, err)
        assert err.startswith("carmnav: error:") and len(err.strip().splitlines()) == 1, err


def test_cli_guide_without_operator_does_not_finish(tmp_path):
    from carmnav.cli import app

    res = CliRunner().invoke(app, ["guide", "--plan", str(_plan_file(tmp_path)), "--steps", "30"])
    assert res.exit_code == 1 and "not done" in res.output
