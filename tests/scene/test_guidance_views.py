"""The scene's bull's-eye view, its Guidance panel (carmnav.guidance, as ``carmnav guide`` computes it) and the
reconstruction's model folder (mesh and points) in a session."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from _igtl_peer import free_port as _free_port
from carmnav.errors import InputError
from carmnav.kinematics import JOINT_KEYS


def _rot_z(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


# --- bull's-eye -------------------------------------------------------------------------------------------------
def test_bullseye_default_axis_is_the_rois_own_ap_axis(demo_model):
    # independent expectation: PCA of the ROI's voxel centres (numpy, not carmnav.ct.roi), the axis nearest CT +y
    lab = demo_model.labels
    ids = [i for i, n in lab.names.items() if n == demo_model.roi_name]
    ijk = np.argwhere(np.isin(lab.labels, ids)).astype(float)
    xyz = ijk @ np.asarray(lab.ct_from_voxel)[:3, :3].T
    _, vecs = np.linalg.eigh(np.cov(xyz.T))
    ap = vecs[:, np.argmax(np.abs(vecs[1]))]
    axis = demo_model.bullseye_axis()
    assert abs(axis @ ap) > np.cos(np.radians(0.1))
    assert axis[1] < 0  # pointing posterior: the AP view's beam (source anterior)
    plan = demo_model.run_plan("bullseye")
    beam = demo_model.frames()["ghost/source"][:3, 2]  # the ghost's beam, by forward kinematics of its joints
    off = _angle_deg(beam, demo_model.tracker_from_ct[:3, :3] @ axis)
    assert off <= 1.0 + 1e-6  # a bull's-eye allows 1 deg of tilt (hands, reach), not planning's default 10
    assert abs(off - np.degrees(plan.tilt_rad)) < 0.01  # the tilt the planner reports is the ghost's
    ap = demo_model.run_plan("ap")
    assert np.degrees(ap.tilt_rad) > 2.0  # here the AP plan tilts more (the hand): the bull's-eye does not


def test_bullseye_plan_puts_the_beam_along_a_given_axis(demo_model):
    axis = _rot_z(15.0) @ demo_model.bullseye_axis()  # a screw hole 15 deg off the AP axis, CT frame
    demo_model.bullseye_axis_ct = 3.0 * axis  # any length
    demo_model.run_plan("bullseye")
    expected = demo_model.tracker_from_ct[:3, :3] @ axis  # the axis in the tracker frame
    beam = demo_model.frames()["ghost/source"][:3, 2]
    assert _angle_deg(beam, expected) <= 1.0 + 1e-6
    demo_model.bullseye_axis_ct = None  # the default axis: the beam turns back by the 15 deg
    demo_model.run_plan("bullseye")
    assert abs(_angle_deg(demo_model.frames()["ghost/source"][:3, 2], beam) - 15.0) <= 2.0


def test_bullseye_axis_must_be_a_direction(demo_model):
    demo_model.bullseye_axis_ct = [0.0, 0.0, 0.0]
    with pytest.raises(InputError, match="non-zero"):
        demo_model.run_plan("bullseye")


# --- guidance -----------------------------------------------------------------------------------------------------
_LINE = re.compile(r"^[> ] (\w+)\s+([+-]\d+\.\d) (mm|deg)\s+\(tol ([\d.]+)\)\s*(ok)?$")


def _guide_cli(tmp_path, model, q):
    """``carmnav guide`` for the scene's plan from joints q, one noise-free simulated frame: (moves, next move)."""
    from carmnav.cli import app
    from carmnav.kinematics import write_joints
    from carmnav.planning import write_plan

    write_plan(tmp_path / "plan.json", model.plan)
    write_joints(tmp_path / "start.json", q, model.device.name)
    res = CliRunner().invoke(app, ["guide", "--plan", str(tmp_path / "plan.json"), "--start",
                                   str(tmp_path / "start.json"), "--base", model.ghost_base, "--steps", "1",
                                   "--operator", "none", "--marker-noise-mm", "0", "--latency-ms", "0",
                                   "--log", str(tmp_path / "guide.json")])
    assert res.exit_code in (0, 1), res.output
    moves = {}
    for line in res.output.splitlines():
        m = _LINE.match(line)
        if m:
            moves[m.group(1)] = (float(m.group(2)), m.group(3), float(m.group(4)), m.group(5) == "ok")
    assert len(moves) == 8, res.output
    state = json.loads((tmp_path / "guide.json").read_text())["states"][-1]
    return moves, state


@pytest.mark.parametrize("start", ["home", "near"])
def test_guidance_panel_moves_agree_with_carmnav_guide(tmp_path, demo_model, start):
    demo_model.run_plan("ap")
    assert demo_model.ghost_base == "fixed"
    if start == "near":  # the base in place: guidance retargets the arm from the measured base
        q = demo_model.ghost_q.copy()
        q[3] += 25.0
        q[7] -= np.radians(6.0)
        demo_model.set_joints(q)
    cli_moves, cli_state = _guide_cli(tmp_path, demo_model, demo_model.q)
    st = demo_model.guidance_state()
    assert st.status == cli_state["status"] == "move"
    assert [m.joint for m in st.moves] == list(JOINT_KEYS) == list(cli_moves)  # base first, same order
    for m in st.moves:
        rem, unit, tol, ok = cli_moves[m.joint]
        assert unit == m.unit and ok == m.within and abs(tol - m.tolerance) < 0.006
        assert abs(rem - m.remaining) <= 0.051  # the CLI prints 0.1
    nxt = cli_state["next_move"]
    assert nxt["joint"] == st.next_move.joint and abs(nxt["remaining"] - st.next_move.remaining) < 1e-6
    panel = demo_model.remaining_moves()
    assert [p["joint"] for p in panel] == [m.joint for m in st.moves if not m.within]
    if start == "near":
        # the lift 25 mm and the orbital 6 deg away, the rest within tolerance
        assert {p["joint"] for p in panel} == {"lift_mm", "orbital_deg"}
        lift = next(p for p in panel if p["joint"] == "lift_mm")
        assert abs(lift["delta"] + 25.0) < 0.5 and lift["unit"] == "mm"


def test_guidance_is_done_at_the_ghost_and_stops_on_a_stale_frame(demo_model):
    from carmnav.tracking import SimulatedTracker

    demo_model.run_plan("ap")
    demo_model.set_joints(demo_model.ghost_q)
    st = demo_model.guidance_state()
    assert st.status == "done" and demo_model.remaining_moves() == []
    trk = SimulatedTracker(demo_model.device, demo_model.tracker_from_base, demo_model.q, noise_mm=0.0,
                           latency_s=0.0, occluded_orbital_deg=())
    stale = demo_model.guidance_state(trk.frame(0), now_s=1.0)  # a frame 1 s old
    assert stale.status == "stopped" and "stale" in stale.message and not stale.shows_pose
    assert demo_model.remaining_moves(trk.frame(0), now_s=1.0) == []
    assert demo_model.status()["guidance"].startswith("DONE")


def test_server_guidance_panel_lists_the_guide_moves(demo_model):
    from carmnav.scene import serve

    srv = serve(demo_model, port=_free_port())
    try:
        srv.plan()
        st = demo_model.guidance_state()
        text = srv.guidance_text.content
        assert st.message in text and "Remaining moves" in text
        for m in st.moves:
            assert (f"- {m.joint}: {m.remaining:+.1f} {m.unit}" in text) == (not m.within)
        srv.view_dropdown.value = "bullseye"
        srv.axis_input.value = tuple(_rot_z(10.0) @ demo_model.bullseye_axis())
        srv.plan()
        assert srv.plan_text.content.startswith("bullseye of vertebrae_L3")
        expected = demo_model.tracker_from_ct[:3, :3] @ np.asarray(srv.axis_input.value)
        assert _angle_deg(demo_model.frames()["ghost/source"][:3, 2], expected) <= 1.0 + 1e-6
    finally:
        srv.stop()


def test_server_guidance_follows_the_tracker_and_stops_without_frames(demo_model):
    import time

    from carmnav.scene import serve
    from carmnav.tracking import SimulatedTracker

    srv = serve(demo_model, port=_free_port())
    try:
        srv.plan()
        trk = SimulatedTracker(demo_model.device, demo_model.tracker_from_base, demo_model.q, seed=1)
        srv.follow(trk, drive=True)
        deadline = time.monotonic() + 10
        while srv.tracker_updates < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "**move lift_mm" in srv.guidance_text.content  # from the tracker's frames, with their noise
        srv._follow_stop.set()
        srv._follow_thread.join(2.0)
        srv._last_frame = (None, 0.0)  # the tracker went quiet
        srv.refresh(preview=None)
        assert "STOP: no tracking data" in srv.guidance_text.content and "Remaining" not in srv.guidance_text.content
    finally:
        srv.stop()


def test_server_sends_large_meshes_decimated_and_keeps_the_model_whole(demo_model):
    from carmnav.scene import mesh_volume, serve

    skin = demo_model.parts["skin"]
    assert len(skin.faces) > 4000
    srv = serve(demo_model, port=_free_port(), max_faces=4000)
    try:
        h = srv.meshes["skin"]
        before, after, cell = srv.decimated["skin"]
        assert before == len(skin.faces) and len(h.faces) == after <= 4000 and cell > 0
        assert "carm/arm" not in srv.decimated  # small parts go as they are
        # the same solid (in metres in viser): the volume within 5 %
        vol = mesh_volume(np.asarray(h.vertices, float) / 1e-3, np.asarray(h.faces))
        assert abs(vol - mesh_volume(skin.vertices_mm, skin.faces)) < 0.05 * abs(mesh_volume(skin.vertices_mm,
                                                                                                skin.faces))
        assert demo_model.parts["skin"] is skin  # the model's checks keep the full mesh
    finally:
        srv.stop()


# --- the reconstruction's model folder ------------------------------------------------------------------------------
def _model_folder(tmp_path, with_faces: bool = True):
    """A session whose model/ holds mesh.ply and points.ply as carmnav.reconstruction writes them (tracker frame)."""
    from carmnav.ct import Mesh, write_ply
    from carmnav.scene._shapes import box

    rng = np.random.default_rng(4)
    v, f = box([300.0, -200.0, 900.0], [700.0, 200.0, 1100.0])
    pts = rng.uniform([300, -200, 900], [700, 200, 1100], size=(500, 3))
    colors = rng.integers(0, 256, size=(500, 3)).astype(np.uint8)
    (tmp_path / "model").mkdir()
    write_ply(Mesh(pts, np.zeros((0, 3), int), colors, "tracker"), tmp_path / "model" / "points.ply")
    write_ply(Mesh(v, f if with_faces else np.zeros((0, 3), int), None, "tracker"), tmp_path / "model" / "mesh.ply")
    return v, f, pts, colors


def test_session_draws_the_reconstructions_mesh_and_points(tmp_path):
    from carmnav.scene import load_session, mesh_volume, serve, snapshot_figure

    v, f, pts, colors = _model_folder(tmp_path)
    m = load_session(tmp_path)
    app = m.parts["appearance"]
    assert app.frame == "tracker" and np.allclose(app.vertices_mm, v) and np.array_equal(app.faces, f)
    assert abs(mesh_volume(app.vertices_mm, app.faces) - 400 * 400 * 200) < 1e-3 * 400 * 400 * 200
    pc = m.point_clouds["points"]
    assert pc.frame == "tracker" and np.allclose(pc.points_mm, pts) and np.array_equal(pc.colors, colors)
    assert not any("mesh.ply" in x for x in m.missing)
    # the planner keeps the appearance model clear: its surface is the mesh (tracker frame)
    assert m.surface_points_mm.min(axis=0) == pytest.approx([300, -200, 900])
    with_points = snapshot_figure(m, dpi=50)
    m.point_clouds.clear()
    assert with_points != snapshot_figure(m, dpi=50)  # the points are drawn
    m = load_session(tmp_path)
    srv = serve(m, port=_free_port())
    try:  # viser gets the points in metres, with their colours
        h = srv.point_handles["points"]
        assert np.allclose(np.asarray(h.points, float), pts * 1e-3, atol=2e-3)  # float16 in the browser
        assert np.array_equal(np.asarray(h.colors), colors)
    finally:
        srv.stop()


def test_session_mesh_without_faces_is_drawn_as_points(tmp_path):
    from carmnav.scene import load_session

    v, _, _, _ = _model_folder(tmp_path, with_faces=False)
    (tmp_path / "model" / "points.ply").unlink()
    m = load_session(tmp_path)
    assert "appearance" not in m.parts and np.allclose(m.point_clouds["points"].points_mm, v)
    assert any("has no faces" in x for x in m.missing)
