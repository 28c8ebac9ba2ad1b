"""The fine-alignment phase: the averaged reading's noise against the tracker's noise model, the per-joint fine
tolerances against forward kinematics, the operator's fine resolution, and the closed loop judged on the truth."""

import numpy as np
import pytest
from _guidance_plans import DEVICE, Q_TARGET, T_BASE, plan_for

from carmnav.guidance import (
    FineAlignment,
    GuidanceState,
    Guide,
    JointMove,
    SimulatedOperator,
    average_frames,
    fine_joint_tolerances,
    pose_components,
    reading_tilt_sd_deg,
    simulate_guidance,
    target_from_plan,
)
from carmnav.kinematics import JOINT_KEYS
from carmnav.tracking import SimulatedTracker, read_carm


@pytest.mark.parametrize("n", [1, 4, 16])
def test_averaged_reading_noise_falls_as_one_over_sqrt_n(n):
    noise = 0.25
    sim = SimulatedTracker(DEVICE, T_BASE, Q_TARGET, noise_mm=noise, latency_s=0.0, seed=3)
    truth = T_BASE @ DEVICE.fk(Q_TARGET)
    true_markers = sim.true_markers(Q_TARGET)
    tilts, marker_err = [], []
    for w in range(150):
        frames = [sim.frame(w * n + i) for i in range(n)]
        avg = average_frames(frames)
        assert avg.timestamp_s == frames[-1].timestamp_s and avg.index == frames[-1].index  # the newest frame's
        marker_err += [avg.markers[k] - true_markers[k] for k in avg.markers]
        r = read_carm(avg, DEVICE, T_BASE, previous_q=Q_TARGET)
        d = pose_components(r.tracker_from_source, truth)
        tilts.append(np.hypot(d[3], d[4]))
    # the markers: per-axis sd noise / sqrt(n) (1800 x 3 samples: within 8 %)
    assert np.std(marker_err) == pytest.approx(noise / np.sqrt(n), rel=0.08)
    # the source pose's beam tilt: the first-order covariance of a rigid fit, / sqrt(n) (150 windows: within 15 %)
    rms = np.degrees(np.sqrt(np.mean(np.square(tilts))))
    assert rms == pytest.approx(reading_tilt_sd_deg(noise) / np.sqrt(n), rel=0.15)


def test_fine_joint_tolerances_match_forward_kinematics():
    fine = FineAlignment(shift_mm=(0.3, 0.15, 1.0), tilt_deg=(0.02, 0.05), roll_deg=0.3)
    tol = fine_joint_tolerances(DEVICE, Q_TARGET, fine, [5.0, 5.0, 0.01])
    assert np.allclose(tol[:3], [5.0, 5.0, 0.01])
    t0 = DEVICE.fk(Q_TARGET)
    lim = fine.tolerance6()
    for j in range(3, 8):
        q = Q_TARGET.copy()
        q[j] += tol[j]
        ratio = np.abs(pose_components(DEVICE.fk(q), t0)) / lim  # independent of the Jacobian: FK differences
        assert ratio.max() == pytest.approx(1.0, abs=0.02), (JOINT_KEYS[j], ratio)


def test_operator_fine_moves_land_with_the_documented_resolution():
    op = SimulatedOperator(DEVICE, seed=1, gain_sd=0.0, fine_travel_mm=0.2)
    j = JOINT_KEYS.index("orbital_deg")
    lever = np.linalg.norm(DEVICE.jacobian(Q_TARGET)[:3, j])
    expect = 0.2 / lever
    assert op.fine_resolution(Q_TARGET, j) == pytest.approx(expect)
    landed = []
    for k in range(400):
        move = JointMove("orbital_deg", 0.01, "deg", 0.001, False)
        tq = Q_TARGET.copy()
        tq[j] += np.radians(0.01)
        st = GuidanceState("move", "", 10.0 * k, 10.0 * k, 0.0, k, Q_TARGET.copy(), tq, (move,), move, 0.0, 0.0,
                           phase="fine")
        q = Q_TARGET.copy()
        for i in range(100):  # until the move ends
            q = op.act(st, q, 10.0 * k + i * 0.01, 0.01)
            if op._joint is None:
                break
        landed.append(q[j] - tq[j])
    assert np.std(landed) == pytest.approx(expect, rel=0.1) and abs(np.mean(landed)) < 4 * expect / 20


def _start():
    q = Q_TARGET.copy()
    q[:3] -= [300.0, -200.0, 0.1]
    q[3:] = DEVICE.home[3:]
    return q


@pytest.mark.parametrize("seed", [0, 1])
def test_fine_alignment_ends_within_its_tolerance_in_the_ground_truth(seed):
    fine = FineAlignment(shift_mm=(0.5, 0.5, 2.0), tilt_deg=(0.03, 0.03), frames=60)
    plan = plan_for()
    truth_plan = plan["tracker_from_source"]
    ends = {}
    for f in (None, fine):
        sim = SimulatedTracker(DEVICE, T_BASE, _start(), noise_mm=0.25, dropout=0.05, dropout_burst=8, seed=seed)
        g = Guide(target_from_plan(plan, "mobile", DEVICE), DEVICE, fine=f)
        run = simulate_guidance(g, sim, SimulatedOperator(DEVICE, seed=seed + 7), steps=6000)
        assert run.done
        ends[f is None] = pose_components(T_BASE @ DEVICE.fk(run.q_true[-1]), truth_plan)
        if f is not None:
            last = run.states[-1]
            assert last.phase == "fine" and last.fine_met and last.frames_averaged == 60
    # judged on the truth: within the tolerance plus 3 sd of the averaged reading's own noise
    sd_tilt = np.radians(reading_tilt_sd_deg(0.25)) / np.sqrt(2 * 60)
    d = ends[False]
    assert np.all(np.abs(d[3:5]) <= np.radians(0.03) + 3 * sd_tilt)
    assert np.all(np.abs(d[:2]) <= 0.5 + 0.3) and abs(d[2]) <= 2.0 + 0.3
    # and finer than guidance without the fine phase from the same start and seeds
    assert np.hypot(*d[3:5]) < np.hypot(*ends[True][3:5]) or np.hypot(*ends[True][3:5]) < np.radians(0.03)


def test_fine_phase_averages_only_fresh_frames_after_the_last_move():
    fine = FineAlignment(frames=30)
    sim = SimulatedTracker(DEVICE, T_BASE, _start(), noise_mm=0.25, latency_s=0.03, dropout=0.2, dropout_burst=8,
                           seed=5)
    g = Guide(target_from_plan(plan_for(), "mobile", DEVICE), DEVICE, max_age_s=0.15, fine=fine)
    op = SimulatedOperator(DEVICE, seed=2)
    seen_fine = hold = 0
    now, dt = 0.0, 1.0 / 30.0
    last_move_end = -np.inf
    for _ in range(3000):
        now += dt
        s = g.update(sim.latest(now), now)
        if s.phase == "fine":
            seen_fine += 1
            # every averaged frame was captured after the operator's last move ended, none older than the span,
            # and the state is the newest frame's
            assert all(f.timestamp_s >= last_move_end - 1e-9 for f in g._window)
            assert len(g._window) <= 30 and s.timestamp_s == max(f.timestamp_s for f in g._window)
            assert 0 <= now - s.timestamp_s <= 0.15
            if s.status == "hold":
                hold += 1
                assert s.next_move is None and s.frames_averaged == 1  # the newest frame's own reading
            else:
                assert len(g._window) == s.frames_averaged == 30
        q = sim.true_joints(now)
        op.finished_at = None
        busy = op._joint is not None  # a move under way is finished (the motion it restarts the average)
        q_new = op.act(s, q, now, dt)
        if s.status == "stopped" or (s.status in ("hold", "done") and not busy):
            assert np.array_equal(q_new, q)  # no move starts while guidance holds, stops or is done
        if not np.array_equal(q_new, q):
            sim.set_joints(q_new, now)
        if op.finished_at is not None:
            g.moved(now)
            last_move_end = now
        if s.status == "done":
            break
    assert seen_fine > 30 and hold > 30 and s.status == "done"
