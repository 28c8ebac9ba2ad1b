"""The error budget and the fine tolerances: the chain's shifts add up to the total, the tolerances derived from
known (quadratic) CC curves are the analytic ones, the re-planned setting-2 pose keeps the beam through the ROI
centre, and a guided run with the fine phase ends within its tolerances in the ground truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from carmnav.sim import TERMS, error_chain, fine_from_sensitivity, guided_positioning, near_start, pose_delta


def test_pose_delta_and_the_chain_add_up(sim_setup):
    room = sim_setup["room"]
    dev = room.device
    rng = np.random.default_rng(0)
    q_read = dev.home + np.r_[10.0, -5.0, 0.01, 40.0, 0.02, 30.0, 0.1, 0.2]
    target_q = q_read + np.r_[0.0, 0.0, 0.0, rng.normal(0, 0.5, 2), rng.normal(0, 0.002, 3)][[0, 1, 2, 3, 5, 4, 6, 7]]
    q_true = q_read + np.r_[rng.normal(0, 0.3, 2), 1e-4, rng.normal(0, 0.3, 1), 1e-3, 0.2, -1e-3, 2e-3]
    q_final = q_true + np.r_[0, 0, 0, 0.1, 0, 0, 0, 1e-4]
    ref = room.tracker_from_source(target_q)
    ref[:3, 3] += [0.3, -0.2, 0.1]
    ref[:3, :3] = Rotation.from_rotvec([1e-3, -2e-3, 5e-3]).as_matrix() @ ref[:3, :3]
    t_reg = room.tracker_from_ct.copy()
    t_reg[:3, 3] += [0.5, 0.0, -0.3]

    from types import SimpleNamespace

    state = SimpleNamespace(q=q_read, target_q=target_q)  # the two fields of a GuidanceState the chain reads
    b = error_chain(room, ref, t_reg, state, q_true, q_final)
    parts = np.array([b[k] for k in TERMS])
    assert np.allclose(parts[:, :3].sum(axis=0), b["total"][:3], atol=1e-9)  # shifts: exactly
    assert np.allclose(parts[:, 3:].sum(axis=0), b["total"][3:], atol=2e-5)  # rotations: to first order
    # each term against its own definition, computed here independently
    t_read, t_true = room.tracker_from_source(q_read), room.tracker_from_source(q_true)
    assert np.allclose(b["tracker_noise"], pose_delta(t_read, t_true, ref))
    assert np.allclose(b["registration"][:3], ref[:3, :3].T @ (ref[:3, 3] - (
        room.tracker_from_ct @ np.linalg.inv(t_reg) @ ref)[:3, 3]))
    assert np.allclose(error_chain(room, ref, None, state, q_true, q_final)["registration"], 0.0)


def test_fine_tolerances_from_quadratic_curves_are_the_analytic_ones():
    cc0, k = 0.97, {"shift_x": 0.01, "shift_y": 0.05, "shift_z": 0.0002, "tilt_x": 20.0, "tilt_y": 4.0,
                    "roll": 0.02}
    samples = {"shift": (0.25, 0.5, 1.0, 2.0, 4.0), "tilt": (0.01, 0.025, 0.05, 0.1, 0.25),
               "roll": (0.25, 0.5, 1.0, 2.0, 5.0)}
    sens = {"cc0": cc0}
    for name, kk in k.items():
        sens[name] = [[e, cc0 - kk * e * e] for e in samples[name.split("_")[0]]]
    goal = 0.95
    f = fine_from_sensitivity(sens, goal, noise_mm=0.25)
    share = (cc0 - goal) / 3
    assert f["loss_share"] == pytest.approx(share)
    expect = {n: np.sqrt(share / kk) for n, kk in k.items()}  # loss = k e^2 reaches the share here
    assert f["shift_mm"][:2] == pytest.approx([expect["shift_x"], expect["shift_y"]], rel=1e-9)
    assert f["shift_mm"][2] == 4.0  # the curve never loses the share: its last sample
    assert f["tilt_deg"] == pytest.approx([expect["tilt_x"], expect["tilt_y"]], rel=1e-9)
    assert f["roll_deg"] == pytest.approx(expect["roll"], rel=1e-9)
    assert f["frames"] >= 1


def _roi_centre_tracker(sim_setup):
    from carmnav.ct import roi
    from carmnav.geometry import apply

    return apply(sim_setup["truth"], roi(sim_setup["phantom"].labels, sim_setup["roi"]).centre_ct)


def _distance_to_beam(t, p):
    d = p - t[:3, 3]
    return float(np.linalg.norm(d - (d @ t[:3, 2]) * t[:3, 2]))


def test_replanned_fixed_base_pose_keeps_the_beam_through_the_roi_centre(sim_setup):
    from carmnav.sim._errors import roll_error_deg
    from carmnav.sim._guided import TRACKER_SETTINGS, _fixed_target
    from carmnav.tracking import SimulatedTracker

    room, plan = sim_setup["room"], sim_setup["plan"]
    c = _roi_centre_tracker(sim_setup)
    t_plan = np.asarray(plan["tracker_from_source"])
    assert _distance_to_beam(t_plan, c) < 1.0  # the plan aims at the ROI centre (the planner's CT pose: truth)
    for seed in (0, 1, 2):
        q0 = near_start(room, seed)
        tr = SimulatedTracker(room.device, room.tracker_from_base, q0, seed=seed, **TRACKER_SETTINGS)
        target, _ = _fixed_target(room, plan, tr, q0)
        t_ref = target.tracker_from_source
        # the re-planned pose is forward kinematics of its own joints at the base where the cart stands
        assert np.allclose(t_ref, room.tracker_from_source(target.q))
        assert _distance_to_beam(t_ref, c) < 1.0  # the beam still passes through the ROI centre ...
        assert np.degrees(np.arccos(np.clip(t_ref[:3, 2] @ t_plan[:3, 2], -1, 1))) < 0.01  # ... in the planned
        assert np.linalg.norm(t_ref[:3, 3] - t_plan[:3, 3]) < 0.1  # direction, from the planned focal spot
        assert roll_error_deg(t_ref, t_plan) > 0.05  # only the roll differs: what 5 DoF cannot set


def test_guided_run_with_fine_alignment_ends_within_its_tolerance_in_the_truth(sim_setup):
    from carmnav.sim import floating_image

    room, plan, truth = sim_setup["room"], sim_setup["plan"], sim_setup["truth"]
    fine = {"shift_mm": [0.5, 0.5, 2.0], "tilt_deg": [0.03, 0.03], "roll_deg": 0.5, "frames": 60,
            "marker_noise_mm": 0.25}
    q0 = room.device.home.copy()
    q0[:3] = [-400.0, 300.0, np.radians(8.0)]
    flo = floating_image(room, truth, plan["tracker_from_source"])
    res = guided_positioning(room, plan, "mobile", q0, flo, 0.5, seed=3, fine=fine, tracker_from_ct_registered=truth,
                             replan=True)
    assert res["status"] == "ok" and res["reached"] and res["fine_met"] and res["fine_phase"]
    assert res["floating_at"].startswith("mobile goal")
    # the truth against the reference, within the tolerances plus 3 sd of the averaged reading's noise
    from carmnav.guidance import reading_tilt_sd_deg

    total = np.asarray(res["budget"]["total"])
    sd = np.radians(reading_tilt_sd_deg(0.25)) / np.sqrt(2 * 60)
    assert np.all(np.abs(total[:2]) <= 0.5 + 0.3) and np.all(np.abs(total[3:5]) <= np.radians(0.03) + 3 * sd)
    assert res["beam_error_ref_deg"] < 0.03 + np.degrees(4 * sd)
    assert res["path"]["collision_free"]
    assert res["cc"] > 0.9  # the image: near the ceiling (at 64 px of 3.6 mm, about 0.96)


def test_an_image_below_the_threshold_makes_a_finer_fine_pass(sim_setup):
    from carmnav.sim import floating_image

    room, plan, truth = sim_setup["room"], sim_setup["plan"], sim_setup["truth"]
    fine = {"shift_mm": [1.0, 1.0, 4.0], "tilt_deg": [0.06, 0.06], "roll_deg": None, "frames": 8,
            "marker_noise_mm": 0.25, "max_s": 20.0}
    flo = floating_image(room, truth, plan["tracker_from_source"])
    res = guided_positioning(room, plan, "fixed", room.device.home.copy(), flo, 1.01, seed=4, fine=fine,
                             max_exposures=2, tracker_from_ct_registered=truth)  # no image reaches CC 1.01
    assert res["exposures"] == 2 and not res["accepted"] and len(res["fine_passes"]) == 2
    a, b = res["fine_passes"]
    assert np.allclose(b["shift_mm"], np.array(a["shift_mm"]) / 2) and np.allclose(b["tilt_deg"],
                                                                                  np.array(a["tilt_deg"]) / 2)
    assert b["frames"] == 4 * a["frames"] and b.get("max_s") == a["max_s"]
