"""The viser front end without a browser: the scene graph it holds follows the model (mm to m), controls and
panels follow events, a busy port is refused with the next free one."""

from __future__ import annotations

import socket
from types import SimpleNamespace

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.kinematics import joints_to_user


def test_a_busy_port_is_refused_naming_a_free_one(demo_model):
    from carmnav.scene import serve

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        with pytest.raises(InputError, match=f"port {busy} on 127.0.0.1 is in use; try --port ") as e:
            serve(demo_model, port=busy)
    nxt = int(str(e.value).rsplit(" ", 1)[1])
    with socket.socket() as t:
        t.bind(("127.0.0.1", nxt))


def test_scene_graph_follows_the_joints_in_metres(server):
    q = server.model.q.copy()
    q[[3, 6, 7]] = [300.0, np.radians(-30.0), np.radians(40.0)]
    server.set_joints(q)
    fr = server.model.frames()
    for name in ("carm/source", "carm/orbital", "carm/detector"):
        h = server.frames[name]
        assert np.allclose(np.asarray(h.position), fr[name][:3, 3] * 1e-3)
        w, x, y, z = np.asarray(h.wxyz)
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(rot, fr[name][:3, :3], atol=1e-9)  # the quaternion is the frame's rotation
    assert np.allclose([s.value for s in server.sliders], joints_to_user(q))
    assert server.preview_updates["full"] >= 2 and server.preview_image.shape == (256, 256)


def test_slider_event_moves_one_joint_and_renders_a_coarse_preview(server):
    n = server.preview_updates["coarse"]
    server._joint_moved(7, 25.0)  # orbital, degrees at the slider
    assert server.model.q[7] == pytest.approx(np.radians(25.0))
    assert server.preview_updates["coarse"] == n + 1 and server.preview_image.shape == (64, 64)


def test_dragging_a_hand_into_the_beam_turns_the_cone_red(server):
    from carmnav.scene import COLORS

    assert tuple(server.meshes["cone"].color) == COLORS["cone_clear"]
    src = server.model.tracker_from_source()
    into = (src[:3, 3] + 300.0 * src[:3, 2]) * 1e-3  # metres, as viser's gizmo reports it
    server._hand_moved(0, SimpleNamespace(position=into))
    assert tuple(server.meshes["cone"].color) == COLORS["cone_hit"]
    assert "in the X-ray beam" in server.warnings_text.content


def test_plan_shows_the_ghost_and_the_moves(server):
    assert not server.frames["ghost/source"].visible
    server.plan()
    assert server.frames["ghost/source"].visible
    assert np.allclose(np.asarray(server.frames["ghost/source"].position),
                       server.model.plan.tracker_from_source[:3, 3] * 1e-3, atol=1e-7)
    assert "Remaining moves" in server.guidance_text.content and "lift_mm" in server.guidance_text.content
    assert server.plan_text.content.startswith("ap of vertebrae_L3: mode")
    server.clear_plan()
    assert not server.frames["ghost/source"].visible and "No target" in server.guidance_text.content


def test_roi_picker(server):
    hi_l3 = server.model.parts["roi"].vertices_mm.max(axis=0)[2]
    server.roi_dropdown.value = "vertebrae_L1"
    server._roi_picked()
    assert server.model.roi_name == "vertebrae_L1"
    assert server.model.parts["roi"].vertices_mm.max(axis=0)[2] > hi_l3  # L1 above L3 (CT +z superior)
    assert "vertebrae_L5" in server.roi_dropdown.options


def test_the_tracked_carm_follows_a_simulated_tracker(server):
    import time

    from carmnav.tracking import SimulatedTracker

    m = server.model
    sim = SimulatedTracker(m.device, m.tracker_from_base, m.q, noise_mm=0.0, latency_s=0.0,
                           occluded_orbital_deg=())
    assert not server.frames["tracked/source"].visible
    server.follow(sim, period_s=0.02, drive=True)

    def wait(cond, timeout_s=20.0):
        t0 = time.monotonic()
        while not cond():
            assert time.monotonic() - t0 < timeout_s, "the tracked pose did not arrive"
            time.sleep(0.02)

    wait(lambda: m.tracked_q is not None)
    assert np.allclose(m.tracked_q, m.q, atol=1e-6)  # noise-free markers: the reading is the truth
    server._joint_moved(7, 20.0)  # the simulated C-arm follows the slider; the tracker sees it
    wait(lambda: m.tracked_q is not None and abs(m.tracked_q[7] - np.radians(20.0)) < 1e-6)
    fr = m.frames()
    assert np.allclose(fr["tracked/source"], m.tracker_from_source(m.tracked_q), atol=1e-6)
    assert server.frames["tracked/source"].visible and m.status()["tracked"]


def test_xray_button_shows_the_physics_exposure(server):
    assert "physical" in server.xray_button.label
    server._xray()  # what its click calls
    shot = server.model.xray(server.full_factor)  # the model's physics exposure at the same pose and seed
    assert server.xray_updates == 1 and np.array_equal(server.xray_image, shot.log)
    assert "kVp" in server.preview_handle.label and "scatter" in server.preview_handle.label
    shown = np.asarray(server.preview_handle.image)[..., 0].astype(float)
    assert shown.shape == (256, 256) and shown.std() > 10  # the log image, not a flat field
