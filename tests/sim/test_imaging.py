"""The X-ray at the true pose against the planned floating image: CC near 1 at the plan with a perfect
registration, falling monotonically with a known source offset; the CC itself against its definition."""

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.sim import (
    ACCEPT_BEAM_DEG,
    ACCEPT_SOURCE_MM,
    boundary_poses,
    floating_image,
    image_cc,
    source_errors,
    take_xray,
    xray_at_source,
)


def test_cc_is_pearson_and_affine_invariant():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 30))
    assert image_cc(a, 3 * a + 2) == pytest.approx(1.0)
    assert image_cc(a, -a) == pytest.approx(-1.0)
    b = rng.normal(size=(20, 30))
    assert image_cc(a, b) == pytest.approx(np.corrcoef(a.ravel(), b.ravel())[0, 1])
    with pytest.raises(InputError, match="constant"):
        image_cc(a, np.ones_like(a))
    with pytest.raises(InputError, match="one shape"):
        image_cc(a, b[:10])


def test_planned_pose_near_one_and_monotone_in_offset(sim_setup):
    room, plan, truth = sim_setup["room"], sim_setup["plan"], sim_setup["truth"]
    t_plan = np.asarray(plan["tracker_from_source"])
    flo = floating_image(room, truth, t_plan)
    assert flo.shape == (64, 64)
    ccs = []
    for mm in (0.0, 3.0, 8.0, 16.0, 30.0):  # the focal spot moved along the detector's columns
        t = t_plan.copy()
        t[:3, 3] += mm * t[:3, 0]
        ccs.append(image_cc(xray_at_source(room, t, seed=1), flo))
    assert ccs[0] > 0.95  # different forward models (physics vs line integrals): near 1, not 1
    assert np.all(np.diff(ccs) < 0), ccs
    # a registration error lowers the CC at the very same pose
    from carmnav.geometry import from_euler

    wrong = from_euler("z", [np.radians(2.0)], [0.0, 0.0, 0.0]) @ truth
    assert image_cc(xray_at_source(room, t_plan, seed=1), floating_image(room, wrong, t_plan)) < ccs[0] - 0.05


def test_take_xray_is_fk_of_the_true_joints(sim_setup):
    room, plan = sim_setup["room"], sim_setup["plan"]
    from carmnav.guidance import target_from_plan

    q = target_from_plan(plan, "mobile", room.device).q
    t = room.tracker_from_base @ room.device.fk(q)
    assert np.array_equal(take_xray(room, q, seed=4), xray_at_source(room, t, seed=4))


def test_boundary_poses_lie_on_the_tolerance(sim_setup):
    t_plan = np.asarray(sim_setup["plan"]["tracker_from_source"])
    for t in boundary_poses(t_plan, 10, seed=5):
        e_mm, e_deg = source_errors(t, t_plan)
        assert e_mm == pytest.approx(ACCEPT_SOURCE_MM)
        assert e_deg == pytest.approx(ACCEPT_BEAM_DEG, abs=1e-9)
        assert np.allclose(t[:3, :3].T @ t[:3, :3], np.eye(3))


def test_roll_error_against_scipy():
    from scipy.spatial.transform import Rotation

    from carmnav.sim import roll_error_deg

    rng = np.random.default_rng(3)
    for _ in range(20):
        b = np.eye(4)
        b[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        roll, tilt = rng.uniform(-40, 40), rng.uniform(0, 10)
        a = b.copy()  # roll about the beam, then a tilt about an axis perpendicular to it: roll is recovered
        tilt_axis = np.cross(b[:3, 2], rng.normal(size=3))
        tilt_axis /= np.linalg.norm(tilt_axis)
        a[:3, :3] = (Rotation.from_rotvec(np.radians(tilt) * tilt_axis).as_matrix() @ b[:3, :3]
                     @ Rotation.from_euler("z", roll, degrees=True).as_matrix())
        assert roll_error_deg(a, b) == pytest.approx(abs(roll), abs=1e-6)


def test_room_pose_offset_moves_the_true_pose(sim_setup):
    from carmnav.geometry import apply, rotation_angle
    from carmnav.sim import make_room, room_spec

    ph, spec = sim_setup["phantom"], dict(sim_setup["spec"])
    vol = ph.volume
    centre_ct = apply(vol.ct_from_voxel, (np.array(vol.shape) - 1) / 2)
    off = np.r_[0.0, 0.0, np.radians(3.0), 4.0, -2.0, 1.0]
    spec = room_spec(sim_setup["truth"], spec["table_min_mm"], spec["table_max_mm"], spec["tracker_from_base"],
                     phantom_spacing_mm=2.0, detector_factor=16, pose_offset=off)
    moved = make_room(spec, ph).tracker_from_ct
    # the CT centre (the offset's pivot) moves by the translation; the rotation is the offset's angle
    assert np.allclose(apply(moved, centre_ct) - apply(sim_setup["truth"], centre_ct), off[3:])
    assert rotation_angle(moved @ np.linalg.inv(sim_setup["truth"])) == pytest.approx(np.radians(3.0))
    with pytest.raises(InputError, match="6 numbers"):
        room_spec(sim_setup["truth"], spec["table_min_mm"], spec["table_max_mm"], spec["tracker_from_base"],
                  pose_offset=[1.0, 2.0])
