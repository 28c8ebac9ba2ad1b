"""The scene model: links posed by forward kinematics, the cone's apex at the focal spot and its rim on the
detector's edge, hands and collisions against geometric expectations, the ROI, the ghost against the plan, the
preview against the Siddon oracle."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.geometry import apply, from_euler, invert, make_transform
from carmnav.kinematics import JOINT_KEYS, load_device, random_configuration
from carmnav.planning import Hand, Table
from carmnav.scene import LINK_FRAMES, SceneModel


@pytest.fixture
def bare():
    """A C-arm alone: the Arcadis Varic, its base turned 30 deg and moved, a table above the source at home."""
    dev = load_device("arcadis-varic")
    t_base = from_euler("z", [np.radians(30.0)], [200.0, -1500.0, 0.0])
    return SceneModel(dev, t_base, dev.home, table=Table([-1000, -250, 870], [1000, 250, 900]))


def test_link_frames_are_forward_kinematics(bare):
    rng = np.random.default_rng(0)
    dev = bare.device
    for q in random_configuration(dev, rng, n=5):
        bare.set_joints(q)
        fr = bare.frames()
        # the compiled closed-form FK (an implementation apart from the chain product behind Device.frames)
        assert np.allclose(fr["carm/source"], bare.tracker_from_base @ dev.fk(q), atol=1e-9)
        # the detector is sdd along the beam, axes as the source
        assert np.allclose(fr["carm/detector"], fr["carm/source"] @ make_transform(np.eye(3), [0, 0, dev.sdd_mm]))
        assert np.allclose(fr["carm/base"], bare.tracker_from_base)
        assert set(fr) >= {f"carm/{k}" for k in LINK_FRAMES}
        assert not any(k.startswith("ghost/") for k in fr)


def test_a_lift_move_raises_every_link_after_the_lift_only(bare):
    before = bare.frames()
    q = bare.q.copy()
    q[3] += 100.0
    bare.set_joints(q)
    after = bare.frames()
    for link in LINK_FRAMES:
        d = after[f"carm/{link}"][:3, 3] - before[f"carm/{link}"][:3, 3]
        moved = link not in ("base", "cart", "column")
        assert np.allclose(d, [0, 0, 100.0] if moved else 0.0, atol=1e-9), link
        assert np.allclose(after[f"carm/{link}"][:3, :3], before[f"carm/{link}"][:3, :3])


def test_angular_90_makes_the_beam_horizontal(bare):
    q = bare.q.copy()
    q[6] = np.radians(90.0)
    bare.set_joints(q)
    beam = bare.frames()["carm/source"][:3, 2]
    assert abs(beam[2]) < 1e-12


def test_parts_never_change_with_the_joints(bare):
    verts = {k: p.vertices_mm.copy() for k, p in bare.parts.items()}
    bare.set_joints(random_configuration(bare.device, 1))
    assert all(np.array_equal(verts[k], p.vertices_mm) for k, p in bare.parts.items())


def test_cone_apex_at_the_focal_spot_and_rim_on_the_detector_disc(bare):
    bare.set_joints(random_configuration(bare.device, 2))
    cone_part = bare.parts["cone"]
    t = bare.frames()[cone_part.frame]
    v = apply(t, cone_part.vertices_mm)
    proj = bare.live_projector()
    assert np.allclose(v[0], proj.source_position, atol=1e-9)
    # the rim (all but apex and disc centre) lies on the detector plane, on the circle of the image intensifier
    rim = v[1:-1]
    p_src = apply(invert(t), rim)
    assert np.allclose(p_src[:, 2], proj.sdd_mm)
    radius = 0.5 * min(proj.rows * proj.pixel_spacing_mm[0], proj.cols * proj.pixel_spacing_mm[1])
    assert np.allclose(np.hypot(p_src[:, 0], p_src[:, 1]), radius)
    # and on the XRayCone's lateral surface (its exact signed distance is 0 there)
    assert np.allclose(bare.cone().signed_distance(rim), 0.0, atol=1e-6)


def test_rectangular_cone_rim_at_the_detector_corners():
    dev = load_device("generic-isocentric")
    m = SceneModel(dev, np.eye(4), dev.home, cone_shape="rectangular")
    v = apply(m.frames()["carm/source"], m.parts["cone"].vertices_mm)
    uv = m.live_projector().project(v[1:])
    rows, cols = m.projector.size_px
    expect = {(-0.5, -0.5), (cols - 0.5, -0.5), (cols - 0.5, rows - 0.5), (-0.5, rows - 0.5)}
    assert {tuple(np.round(p, 6)) for p in uv} == expect


def test_tube_housing_is_centred_on_the_focal_spot(bare):
    t = bare.frames()[bare.parts["carm/tube"].frame]
    v = apply(t, bare.parts["carm/tube"].vertices_mm)
    assert np.allclose(np.linalg.norm(v - bare.tracker_from_source()[:3, 3], axis=1), bare.tube_radius_mm)


def test_hand_on_the_central_beam_is_in_it_and_a_far_one_is_not(bare):
    src = bare.tracker_from_source()
    on_beam = src[:3, 3] + 400.0 * src[:3, 2]
    side = src[:3, 3] + 400.0 * src[:3, 2] + 500.0 * src[:3, 0]
    bare.hands = [Hand(on_beam, on_beam + [0, 0, 50.0], 20.0, "in"), Hand(side, side, 20.0, "out")]
    inside, outside = bare.hands_in_beam()
    assert inside and not outside
    assert any("in is in the X-ray beam" in w for w in bare.warnings())
    # the far hand's clearance: its distance to the cone's surface, minus its radius; at 400 mm from the focal spot
    # the cone's radius is r_det * 400 / sdd, and the hand is 500 mm off the axis (a lateral plane of the cone)
    r = 0.5 * min(bare.projector.rows * bare.projector.pixel_spacing_mm[0],
                  bare.projector.cols * bare.projector.pixel_spacing_mm[1])
    half_angle = np.arctan(r / bare.projector.sdd_mm)
    expect = (500.0 - 400.0 * np.tan(half_angle)) * np.cos(half_angle) - 20.0
    assert bare.hand_clearances_mm()[1] == pytest.approx(expect, abs=1e-6)
    bare.set_hand(1, on_beam)  # dragged into the beam
    assert all(bare.hands_in_beam())


def test_tube_to_table_clearance_is_the_gap_below_the_table(bare):
    # at home the beam is vertical; with the table's footprint around the source the gap is the table's
    # underside minus the source height minus the housing radius
    src = bare.tracker_from_source()[:3, 3]
    bare.table = Table([src[0] - 1000, src[1] - 250, 870], [src[0] + 1000, src[1] + 250, 900])
    src_z = src[2]
    assert bare.collision_clearances_mm()["tube_to_table"] == pytest.approx(870.0 - src_z - 120.0)
    q = bare.q.copy()
    q[3] += 80.0  # lift the tube into the table
    bare.set_joints(q)
    c = bare.collision_clearances_mm()["tube_to_table"]
    assert c == pytest.approx(870.0 - src_z - 80.0 - 120.0) and c < 0
    assert any(w.startswith("collision: tube to table") for w in bare.warnings())


def test_joints_outside_the_limits_are_refused(bare):
    q = bare.q.copy()
    q[4] = np.radians(40.0)  # swivel is +-12.5 deg
    with pytest.raises(InputError, match="swivel_deg"):
        bare.set_joints(q)
    with pytest.raises(InputError, match="8 finite"):
        bare.set_joints([0.0] * 7)
    bare.set_joint(4, np.radians(40.0))  # a slider at its end: clipped
    assert bare.q[4] == pytest.approx(bare.device.upper[4])


def test_skin_bone_and_roi_in_the_ct_frame(demo_model, phantom_coarse):
    from carmnav.ct import roi

    fr = demo_model.frames()
    assert np.allclose(fr["ct"], demo_model.tracker_from_ct)
    for name in ("skin", "bone", "roi"):
        assert demo_model.parts[name].frame == "ct"
    r = roi(phantom_coarse.labels, "vertebrae_L3")
    box = demo_model.parts["roi"].vertices_mm
    lo, hi = box.min(axis=0), box.max(axis=0)
    ijk = np.argwhere(phantom_coarse.labels.labels == phantom_coarse.labels.id_of("vertebrae_L3"))
    p = apply(phantom_coarse.labels.ct_from_voxel, ijk.astype(float))
    assert np.all((p >= lo) & (p <= hi))  # every L3 voxel centre inside the highlighted box
    assert np.all((r.centre_ct > lo) & (r.centre_ct < hi))
    # the bone isosurface lies inside the skin's bounding box (anatomy inside the body)
    bone, skin = demo_model.parts["bone"].vertices_mm, demo_model.parts["skin"].vertices_mm
    assert np.all(bone.min(axis=0) >= skin.min(axis=0) - 1e-6) and np.all(bone.max(axis=0) <= skin.max(axis=0) + 1e-6)
    assert "vertebrae_L3" in demo_model.roi_names()
    demo_model.set_roi("vertebrae_L1")
    assert demo_model.parts["roi"].vertices_mm.max(axis=0)[2] > hi[2]  # L1 is superior (CT +z) of L3


def test_preview_is_the_drr_at_the_live_pose(demo_model, phantom_coarse):
    from carmnav.drr import render

    img = demo_model.preview(16)
    proj = demo_model.live_projector().downsampled(16)
    assert img.shape == proj.size_px
    oracle = render(phantom_coarse.volume, demo_model.tracker_from_ct, proj, method="exact")  # Siddon
    disc = img > 0
    assert disc.sum() > 0.5 * img.size  # the image intensifier's disc
    assert np.allclose(img[disc], oracle[disc], atol=2e-3 * oracle.max())
    assert np.all(img[~disc] == 0)
    before = img.copy()
    demo_model.set_joint(7, np.radians(20.0))  # orbital: another view, another image
    assert not np.allclose(demo_model.preview(16), before)


def test_plan_puts_the_ghost_source_at_the_planned_pose(demo_model):
    plan = demo_model.run_plan("ap")
    fr = demo_model.frames()
    ghost_src = fr["ghost/source"]
    assert np.allclose(ghost_src[:3, 3], plan.tracker_from_source[:3, 3], atol=1e-4)
    assert np.allclose(ghost_src[:3, 2], plan.tracker_from_source[:3, 2], atol=1e-6)  # the beam
    moves = demo_model.remaining_moves()
    assert moves and all(k in JOINT_KEYS for k in (m["joint"] for m in moves))
    order = [JOINT_KEYS.index(m["joint"]) for m in moves]
    assert order == sorted(order)  # base joints first, then the chain order
    st = demo_model.status()
    assert st["ghost"] and st["plan"]["mode"] == plan.mode
    demo_model.set_joints(demo_model.ghost_q)  # the C-arm driven to the ghost: nothing left to move
    assert demo_model.remaining_moves() == []
    demo_model.clear_plan()
    assert "ghost/source" not in demo_model.frames()


def test_plan_without_labels_is_a_clear_error(bare):
    with pytest.raises(InputError, match="planning needs a CT"):
        bare.run_plan("ap")
    with pytest.raises(InputError, match="no label map"):
        bare.set_roi("vertebrae_L3")


def _disc(proj) -> np.ndarray:
    """Pixels whose centre lies within half the shorter detector side of the principal point (the intensifier's
    disc), from the projector's pixel geometry."""
    rows, cols = proj.size_px
    sr, sc = proj.pixel_spacing_mm
    cu, cv = proj.principal_point_px
    u, v = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.hypot((u - cu) * sc, (v - cv) * sr) <= 0.5 * min(rows * sr, cols * sc)


def test_xray_is_carmnav_xray_at_the_live_pose(demo_model, phantom_coarse):
    from carmnav import xray

    demo_model.set_joint(7, np.radians(5.0))
    shot = demo_model.xray(8, seed=3)  # 1.8 mm pixels: the flat field (about 125 k DU) saturates, the body not
    # the independent call: carmnav.xray from the phantom's HU volume (decomposed again), the projector posed by
    # the compiled FK of the joints, the model written out here
    dev = demo_model.device
    proj = dev.projector(demo_model.tracker_from_base @ dev.fk(demo_model.q)).downsampled(8)
    model = xray.PhysicsModel(spectrum=xray.tube_spectrum(80.0, filter_mm_al=3.0), mas=1.0, detector="ii")
    ref = xray.simulate_physics(phantom_coarse.volume, demo_model.tracker_from_ct, proj, model, rng=3,
                                materials=("soft_tissue", "bone"))
    disc = _disc(proj)
    assert shot.log.shape == ref.log.shape == tuple(proj.size_px)
    assert np.array_equal(shot.log[disc], ref.log[disc]) and np.array_equal(shot.intensity[disc],
                                                                            ref.intensity[disc])
    assert np.all(shot.log[~disc] == 0) and np.all(shot.intensity[~disc] == 0)
    assert shot.log[disc].std() > 0.1  # an image of the body, not a flat field


def test_xray_has_beam_hardening_and_scatter_unlike_the_drr(demo_model):
    from carmnav import xray

    demo_model.physics = xray.PhysicsModel(detector="ii", noise=False)
    shot = demo_model.xray(16)
    li = demo_model.preview(16)  # the monochromatic line integral at the same pose
    disc = li > 0.05
    # scatter behind the grid is present everywhere in the field
    assert np.all(shot.scatter[disc] > 0) and float(np.median(shot.spr[disc])) > 0.01
    # beam hardening: the primary's attenuation per cm of water-equivalent path (-log(P / flat) / t_water, t at
    # the spectrum's mean energy) falls as the path grows; a monochromatic beam (the DRR) keeps it constant
    ok = disc & (shot.primary > 0) & (shot.water_cm > 1.0)
    t = shot.water_cm[ok]
    mu_eff = -np.log(shot.primary[ok] / shot.flat[ok]) / t
    thin, thick = mu_eff[t <= np.quantile(t, 0.25)], mu_eff[t >= np.quantile(t, 0.75)]
    assert thick.mean() < 0.97 * thin.mean(), (thin.mean(), thick.mean())
    # so the log image is no affine function of the DRR: the best line leaves a residual far above float noise
    fit = np.polyfit(li[disc], shot.log[disc], 1)
    resid = shot.log[disc] - np.polyval(fit, li[disc])
    assert np.sqrt(np.mean(resid**2)) > 0.01 * np.ptp(shot.log[disc])
