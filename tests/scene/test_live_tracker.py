"""The scene's live pose from a real tracker: a pyigtl OpenIGTLink server in another process (as PLUS or Slicer
would be) streams the C-arm's poses; the scene's tracked C-arm follows them and, when the server stops, is
hidden with a stale-tracking warning instead of staying frozen as the current pose."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pyigtl")

from _igtl_peer import SERVER_PEER, free_port, wait  # noqa: E402


def test_the_tracked_carm_follows_an_openigtlink_server_and_goes_stale_when_it_stops(demo_model):
    from carmnav.scene import serve
    from carmnav.tracking import default_carm_bodies
    from carmnav.tracking.igtl_source import IGTLClientTracker

    dev = demo_model.device
    q = dev.home + np.array([60.0, -40.0, 0.05, 120.0, 0.1, 40.0, 0.2, 0.3])  # not the sliders' joints
    fr = dev.frames(q)
    t_base = demo_model.tracker_from_base
    poses = {"CartToTracker": t_base @ fr["cart"],
             "HousingToTracker": t_base @ fr["source"] @ default_carm_bodies().source_from_housing}
    port = free_port()
    srv = serve(demo_model, port=free_port())
    trk = IGTLClientTracker("127.0.0.1", port, reconnect_s=0.1)
    peer = subprocess.Popen([sys.executable, "-c", SERVER_PEER, str(port), "2.5",
                             json.dumps({k: v.tolist() for k, v in poses.items()})],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        srv.follow(trk)
        assert wait(lambda: demo_model.tracked_q is not None)
        # the poll sets the model's tracked joints and then refreshes the scene under the server's lock: read
        # both under it, so that a poll is seen whole
        with srv.lock:
            # the tracked (green) C-arm stands where the streamed poses put it, not at the sliders' joints
            assert np.allclose(demo_model.tracked_q[[0, 1, 3, 5]], q[[0, 1, 3, 5]], atol=0.05)
            assert np.allclose(demo_model.tracked_q[[2, 4, 6, 7]], q[[2, 4, 6, 7]], atol=1e-4)
            tracked_src = demo_model.frames()["tracked/source"]
            assert np.allclose(tracked_src, t_base @ dev.fk(q), atol=0.05)
            assert srv.frames["tracked/source"].visible and np.allclose(srv.frames["tracked/source"].position,
                                                                        tracked_src[:3, 3] * 1e-3, atol=1e-6)
            assert not np.allclose(demo_model.q, q) and srv.tracked_age_s < 0.5
        assert peer.wait(timeout=30) == 0
        # the server stopped: within a second the tracked C-arm is hidden and the warning says why
        assert wait(lambda: demo_model.tracked_q is None, 3)
        with srv.lock:
            assert "tracked/source" not in demo_model.frames() and not srv.frames["tracked/source"].visible
            w = " ".join(demo_model.warnings())
        assert "stale" in w and "not connected" in w, w
        assert wait(lambda: "stale" in srv.warnings_text.content, 3)  # the page says it too
    finally:
        peer.kill()
        srv.stop()
        trk.close()


def test_carmnav_view_tracker_igtl_follows_the_server(demo_model, monkeypatch):
    """``carmnav view --demo --tracker igtl://...`` (the quick demo scene swapped in): it connects to the pyigtl
    server and the tracked C-arm takes the streamed pose; the client is closed when the command ends."""
    from typer.testing import CliRunner

    import carmnav.demo._stage_scene as stage
    from carmnav.cli import app
    from carmnav.scene._viser import SceneServer
    from carmnav.tracking import default_carm_bodies

    monkeypatch.setattr(stage, "demo_scene", lambda seed=0: demo_model)
    followed = []
    follow = SceneServer.follow
    monkeypatch.setattr(SceneServer, "follow", lambda self, trk, **kw: (followed.append((self, trk)),
                                                                         follow(self, trk, **kw)))
    dev, t_base = demo_model.device, demo_model.tracker_from_base
    q = dev.home.copy()
    q[3] += 80.0
    fr = dev.frames(q)
    poses = {"CartToTracker": t_base @ fr["cart"],
             "HousingToTracker": t_base @ fr["source"] @ default_carm_bodies().source_from_housing}
    port = free_port()
    peer = subprocess.Popen([sys.executable, "-c", SERVER_PEER, str(port), "10",
                             json.dumps({k: v.tolist() for k, v in poses.items()})],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        res = CliRunner().invoke(app, ["view", "--demo", "--port", str(free_port()), "--serve-s", "5",
                                       "--tracker", f"igtl://127.0.0.1:{port}"])
        assert res.exit_code == 0, res.output
        assert f"following the C-arm from the OpenIGTLink server igtl://127.0.0.1:{port}" in res.output
        (srv, trk), = followed
        assert trk.connections >= 1 and trk.stats.received > 0 and not trk._thread.is_alive()  # closed at the end
        assert demo_model.tracked_q is not None and abs(demo_model.tracked_q[3] - q[3]) < 0.05
    finally:
        peer.kill()
