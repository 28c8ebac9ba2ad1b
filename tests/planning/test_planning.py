import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carmnav.geometry import Projector, XRayCone, beam_frame
from carmnav.planning import Hand, PlanningError, PlanRequest, Table, plan_view, view_direction
from carmnav.planning._candidates import _beam_frames
from carmnav.planning._clearance import cone_shape, cone_signed_distance
from carmnav.planning._uncertainty import plan_uncertainty

PROJ = Projector(1000.0, (256, 256), (1.0, 1.0))  # 256 mm square detector
NARROW = Projector(1000.0, (100, 100), (1.0, 1.0))  # collimated: 100 mm


def request(hands=(), proj=PROJ, **kw):
    kw.setdefault("near_mm", 500.0)
    kw.setdefault("far_mm", 800.0)
    return PlanRequest(roi_centre_mm=[0, 0, 1000], beam_direction=[0, 0, 1], projector=proj, hands=hands, **kw)


def independent_hand_clearance(plan, hand, shape="rectangular"):
    """Scalar cone distance (carmnav.geometry.XRayCone) of densely sampled capsule axis points."""
    cone = XRayCone.from_projector(plan.projector, shape)
    t = np.linspace(0, 1, 101)[:, None]
    pts = (1 - t) * hand.p0_mm + t * hand.p1_mm
    return cone.signed_distance(pts).min() - hand.radius_mm


@pytest.mark.parametrize("method", ["paper", "optimal"])
def test_far_hand_gives_far_point_on_normal(method):
    plan = plan_view(request([Hand([0, 400, 1100])]), method=method)
    assert plan.distance_mm == pytest.approx(800.0)
    assert plan.tilt_rad == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(plan.tracker_from_source[:3, 3], [0, 0, 200])
    assert np.allclose(plan.tracker_from_source[:3, 2], [0, 0, 1])
    assert plan.mode == "translation"
    assert plan.cost["total"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("method", ["paper", "optimal"])
def test_translation_mode_moves_source_closer(method):
    """A hand near the cone edge on the detector side: moving the source towards the ROI narrows the cone there.
    Analytic: the cone's half width at depth z is 128 z / 1000, so a hand 150 mm beyond the ROI and 110 mm off axis
    clears by 20 mm (corner-free, it lies in the y = 0 plane... along +x) when 128 (s + 150) / 1000 <= 110 - 20."""
    hand = Hand([110, 0, 1150])
    plan = plan_view(request([hand], optimise_roll=False), method=method)
    s_max = 90 * 1000 / 128 - 150
    if method == "paper":
        assert plan.mode == "translation" and plan.tilt_rad == 0.0
        assert s_max - 5.0 <= plan.distance_mm <= s_max + 1e-6  # 5 mm search step
    assert independent_hand_clearance(plan, hand) >= 20.0 - 1e-6


@pytest.mark.parametrize("method", ["paper", "optimal"])
def test_hand_on_axis_forces_rotation(method):
    hand = Hand([0, 0, 800])  # on the axis, 200 mm towards the source
    req = request([hand], proj=NARROW, margin_mm=10.0)
    plan = plan_view(req, method=method)
    assert plan.mode == "rotation"
    assert 0 < plan.tilt_rad <= np.deg2rad(10.0) + 1e-9
    assert independent_hand_clearance(plan, hand) >= 10.0 - 1e-6
    # the beam still passes through the ROI centre
    p = plan.projector.project([[0, 0, 1000]])[0]
    assert np.allclose(p, plan.projector.principal_point_px, atol=1e-6)


def test_hand_at_roi_centre_is_refused():
    with pytest.raises(PlanningError, match="ROI centre"):
        plan_view(request([Hand([0, 0, 1005])]))


def test_unclearable_hand_says_by_how_much():
    with pytest.raises(PlanningError, match=r"hand_0 \(short by [0-9.]+ mm"):
        plan_view(request([Hand([0, 40, 1100])]), method="paper")


def test_bad_requests():
    with pytest.raises(PlanningError, match="near distance 900"):
        request(near_mm=900.0, far_mm=800.0)
    with pytest.raises(PlanningError, match="detector"):
        request(far_mm=1200.0)
    with pytest.raises(PlanningError, match="NaN"):
        Hand([np.nan, 0, 0])
    with pytest.raises(PlanningError, match="unknown planning method"):
        plan_view(request(), method="magic")
    with pytest.raises(PlanningError, match="unknown view"):
        view_direction("sideways")


def test_hand_inside_patient_is_refused():
    # patient surface: a plane z = 1050 with normal +z (patient below); a hand at z = 1030 is inside
    g = np.mgrid[-200:201:20, -200:201:20].reshape(2, -1).T
    pts = np.c_[g, np.full(len(g), 1050.0)]
    nrm = np.tile([0, 0, 1.0], (len(pts), 1))
    req = request([Hand([60, 60, 1030])], surface_points_mm=pts, surface_normals=nrm)
    with pytest.raises(PlanningError, match="inside the patient"):
        plan_view(req)


def test_collision_with_obstacles_is_avoided():
    """An obstacle point 700 mm before the ROI on the axis: the tube housing (120 mm + 20 mm) must clear it, so
    s <= 560 mm on the axis; a table slab at z 1400..1450 mm then blocks the detector housing (z 2000 - s to
    2100 - s) unless s <= 530 mm or the beam tilts."""
    pts = np.array([[0, 0, 300.0]])
    table = Table([-400, -400, 1400], [400, 400, 1450])
    req = request(surface_points_mm=pts, table=table)
    for method in ("paper", "optimal"):
        plan = plan_view(req, method=method)
        src = plan.tracker_from_source[:3, 3]
        assert np.linalg.norm(src - pts[0]) - 120 >= 20 - 1e-6
        assert plan.clearances_mm["source_to_surface"] >= 20 - 1e-6
        assert plan.clearances_mm["detector_to_table"] >= 20 - 1e-6
        if plan.tilt_rad == 0:
            assert plan.distance_mm <= 530 + 1e-6
        # independent check of the housing against the slab on a fine grid
        x0, x1, y0, y1 = PROJ.detector_extent_mm
        g = np.mgrid[0:1:21j, 0:1:21j, 0:1:5j].reshape(3, -1).T
        box = np.c_[x0 + g[:, 0] * (x1 - x0), y0 + g[:, 1] * (y1 - y0), 1000 + 100 * g[:, 2]]
        world = box @ plan.tracker_from_source[:3, :3].T + src
        assert table.distance(world).min() >= 20 - 6.0  # the planner samples a 7 x 7 grid per face


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(-250, 250), st.floats(-250, 250), st.floats(600, 1400)), min_size=1,
                max_size=3), st.floats(0, 40), st.sampled_from([PROJ, NARROW]),
       st.sampled_from(["rectangular", "circular"]))
def test_random_scenes_constraints_and_optimality(hand_xyz, radius, proj, cone):
    hands = [Hand(list(h), radius_mm=radius) for h in hand_xyz]
    if any(np.linalg.norm(np.array(h) - [0, 0, 1000]) - radius < 20 for h in hand_xyz):
        return
    req = request(hands, proj=proj)
    try:
        paper = plan_view(req, method="paper", cone=cone)
    except PlanningError:
        paper = None
    try:
        best = plan_view(req, method="optimal", cone=cone)
    except PlanningError:
        assert paper is None, "the default method must succeed whenever the paper method does"
        return
    for plan in (p for p in (paper, best) if p is not None):
        assert 500 - 1e-6 <= plan.distance_mm <= 800 + 1e-6
        assert plan.tilt_rad <= np.deg2rad(10) + 1e-6
        for hand in hands:
            assert independent_hand_clearance(plan, hand, cone) >= 20 - 0.5
    if paper is not None:
        assert best.cost["total"] <= paper.cost["total"] + 1e-9


def test_batched_cone_distances_match_xraycone_point_by_point():
    """The planner's batches ((M, P, 3) source-frame points of M candidate poses) give XRayCone's distances of
    the same points, one pose at a time, in the tracker frame (XRayCone itself is checked against brute force in
    tests/geometry/test_geometry_cone.py)."""
    from carmnav.geometry import apply, from_rotvec, invert

    rng = np.random.default_rng(1)
    proj = Projector(900, (300, 200), (0.7, 1.1), principal_point_px=(90, 160))
    poses = [from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100) for _ in range(5)]
    p_tracker = rng.normal(size=(600, 3)) * 150 + [0, 0, 400]
    p_src = np.stack([apply(invert(t), p_tracker) for t in poses])  # (5, 600, 3)
    for shape in ("rectangular", "circular"):
        batch = cone_signed_distance(p_src, cone_shape(proj, shape))
        assert batch.shape == (5, 600)
        for k, t in enumerate(poses):
            cone = XRayCone.from_projector(proj.with_pose(t), shape)
            assert np.allclose(batch[k], cone.signed_distance(p_tracker), atol=1e-9)


def test_vectorised_beam_frames_match_geometry():
    rng = np.random.default_rng(2)
    b = rng.normal(size=(50, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    b[0] = [0, 0, -1.0]
    r = rng.uniform(-np.pi, np.pi, 50)
    frames = _beam_frames(b, r)
    for k in range(50):
        assert np.allclose(frames[k], beam_frame(b[k], r[k]), atol=1e-12)


def test_view_directions():
    ap = view_direction("ap")
    assert np.allclose(ap, [0, -1, 0])  # source anterior: beam anterior -> posterior
    assert np.allclose(view_direction("lateral", source_side="right"), [-1, 0, 0])
    obl = view_direction("oblique", angle_deg=30.0)
    assert np.degrees(np.arccos(obl @ ap)) == pytest.approx(30.0)
    assert obl[2] == pytest.approx(0.0, abs=1e-12)
    axis = np.array([0.3, -0.8, 0.5])
    assert np.allclose(view_direction("bullseye", axis_ct=axis), axis / np.linalg.norm(axis))
    prog = view_direction("needle_progression", axis_ct=axis)
    assert abs(prog @ axis) < 1e-12
    # a tilted vertebra (lordosis): AP follows its own axes
    tilt = np.deg2rad(12)
    axes = np.array([[1, 0, 0], [0, np.cos(tilt), np.sin(tilt)], [0, -np.sin(tilt), np.cos(tilt)]]).T
    assert np.allclose(view_direction("ap", axes), -axes[:, 1])


def test_uncertainty_translation_analytic_and_sampling():
    plan = plan_view(request())
    sigma = 0.5  # mm, CT translation error along tracker x (perpendicular to the beam)
    cov = np.zeros((6, 6))
    cov[3, 3] = sigma**2
    lin = plan_uncertainty(plan, np.eye(4), [0, 0, 1000], cov_ct=cov, roi_normal_ct=[0, 0, 1])
    mag = 1000 / 800
    assert lin["roi_shift_px_std"][0] == pytest.approx(sigma * mag / 1.0, rel=1e-4)
    assert lin["roi_shift_px_std"][1] == pytest.approx(0.0, abs=1e-6)
    assert lin["roi_shift_mm_at_roi_std"][0] == pytest.approx(sigma, rel=1e-4)
    cov_src = np.diag([1e-5, 2e-5, 1e-5, 0.3, 0.2, 0.1])
    cov2 = np.diag([2e-5, 1e-5, 3e-5, 0.4, 0.4, 0.4])
    lin = plan_uncertainty(plan, np.eye(4), [0, 0, 1000], cov2, cov_src, roi_normal_ct=[0, 0, 1])
    mc = plan_uncertainty(plan, np.eye(4), [0, 0, 1000], cov2, cov_src, roi_normal_ct=[0, 0, 1], method="sampling",
                          n_samples=3000)
    assert np.allclose(lin["roi_shift_px_std"], mc["roi_shift_px_std"], rtol=0.08)
    assert lin["beam_angle_std_deg"] == pytest.approx(mc["beam_angle_std_deg"], rel=0.08)


def _device_request(hands=(), reach="mobile", **kw):
    from carmnav.demo._room import demo_base_pose
    from carmnav.kinematics import load_device

    dev = load_device("arcadis-varic")
    kw.setdefault("near_mm", 300.0)
    kw.setdefault("far_mm", 450.0)
    return PlanRequest(roi_centre_mm=[0, 0, 967], beam_direction=[0, 0, 1], projector=dev.projector(np.eye(4)),
                       hands=hands, device=dev, tracker_from_base=demo_base_pose(), current_q=dev.home, reach=reach,
                       **kw)


@pytest.mark.parametrize("method", ["paper", "optimal"])
def test_joint_targets_reproduce_the_planned_pose(method):
    from carmnav.demo._room import demo_base_pose
    from carmnav.kinematics import joints_from_dict, load_device

    dev = load_device("arcadis-varic")
    plan = plan_view(_device_request([Hand([60, 90, 1100], radius_mm=30)]), method=method)
    for key in ("joints_fixed_base", "joints_mobile_base"):
        j = getattr(plan, key)
        assert j["reachable"] and j["within_limits"]
        q = joints_from_dict(j["joints"])
        assert np.all(dev.within_limits(q))
        fk = demo_base_pose() @ dev.fk(q)
        assert np.allclose(fk[:3, 3], plan.tracker_from_source[:3, 3], atol=1e-6)
        assert np.allclose(fk[:3, 2], plan.tracker_from_source[:3, 2], atol=1e-9)
        names = [m["joint"] for m in j["moves"]]
        base_moves = [i for i, n in enumerate(names) if n.startswith("base")]
        assert base_moves == list(range(len(base_moves))), "base joints move first"


def test_unreachable_view_is_refused_with_reason():
    # The Arcadis C is rigid: with the lift at most 450 mm the source cannot go 1000 mm below an ROI at 967 mm.
    for method in ("paper", "optimal"):
        with pytest.raises(PlanningError, match="cannot reach.*closest reachable pose is [0-9.]+ mm"):
            plan_view(_device_request(near_mm=800.0, far_mm=900.0), method=method)


def test_device_without_base_pose_is_refused():
    from carmnav.kinematics import load_device

    dev = load_device("arcadis-varic")
    req = PlanRequest(roi_centre_mm=[0, 0, 967], beam_direction=[0, 0, 1], projector=dev.projector(np.eye(4)),
                      device=dev)
    with pytest.raises(PlanningError, match="tracker_from_base"):
        plan_view(req)


def test_hand_inside_the_phantom_skin_is_refused(phantom_coarse):
    """Outward normals of the phantom's skin isosurface: a hand inside the block is refused, one above is not."""
    from carmnav.ct import roi
    from carmnav.planning import request_for_roi, surface_from_mesh

    ph = phantom_coarse
    pts, nrm = surface_from_mesh(ph.skin_mesh(), np.eye(4))
    c = roi(ph.labels, "vertebrae_L3").centre_ct
    kw = dict(surface_points_mm=pts, surface_normals=nrm, near_mm=300.0, far_mm=450.0)
    inside = Hand(c + [60, -45, 0])  # 45 mm posterior of L3, still 25 mm under the skin (y = -70)
    with pytest.raises(PlanningError, match="inside the patient"):
        plan_view(request_for_roi(ph.labels, "vertebrae_L3", np.eye(4), PROJ, view="ap", hands=[inside], **kw))
    above = Hand(c + [120, -160, 0])
    plan = plan_view(request_for_roi(ph.labels, "vertebrae_L3", np.eye(4), PROJ, view="ap", hands=[above], **kw))
    assert plan.clearances_mm["hand_0"] >= 20 - 1e-6


def test_roll_for_image_up_puts_that_direction_at_the_top():
    from carmnav.planning import roll_for_image_up

    rng = np.random.default_rng(5)
    for _ in range(20):
        b = rng.normal(size=3)
        b /= np.linalg.norm(b)
        up = rng.normal(size=3)
        roll = roll_for_image_up(b, up)
        proj = Projector(1000.0, (101, 101), (1.0, 1.0), tracker_from_source=np.eye(4))
        from carmnav.geometry import make_transform

        proj = proj.with_pose(make_transform(beam_frame(b, roll), [0, 0, 0]))
        c = 500 * b
        above = proj.project([c + 20 * up / np.linalg.norm(up)])[0]
        centre = proj.project([c])[0]
        # straight up in the image: smaller row, same column
        assert above[1] < centre[1] - 1
        assert abs(above[0] - centre[0]) < 1e-6
    with pytest.raises(PlanningError, match="parallel"):
        roll_for_image_up([0, 0, 1], [0, 0, 2])


def test_field_mask_is_the_cone_section():
    from carmnav.planning._clearance import field_mask

    proj = Projector(1000.0, (64, 80), (1.0, 1.0), tracker_from_source=np.eye(4))
    m = field_mask(proj, "circular")
    assert field_mask(proj, "rectangular").all()
    # a pixel is in the disc iff its ray lies inside the circular cone
    cone = XRayCone.from_projector(proj, "circular")
    pts = proj.pixel_to_detector(proj.pixel_grid().reshape(-1, 2)) * 0.5  # halfway along each ray
    inside = cone.signed_distance(pts) <= 0
    assert np.array_equal(m.ravel(), inside)
    assert 0.5 < m.mean() < 0.7  # pi r^2 / (64 * 80) with r = 32
