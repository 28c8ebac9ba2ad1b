"""OpenIGTLink: a pyigtl client in another process against carmnav's server; malformed, truncated and oversized
messages do not bring it down."""

import json
import socket
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from _igtl_peer import free_port, wait  # noqa: E402
from carmnav.geometry import Projector, apply, from_euler, make_transform  # noqa: E402
from carmnav.kinematics import load_device  # noqa: E402
from carmnav.tracking import default_carm_bodies, read_carm  # noqa: E402
from carmnav.tracking.igtl import IGTLServer, IGTLTracker, image_to_tracker  # noqa: E402

DEVICE = load_device("arcadis-varic")
T_BASE = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])

CLIENT = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import pyigtl
    port, out = int(sys.argv[1]), sys.argv[2]
    send = json.loads(sys.argv[3])
    c = pyigtl.OpenIGTLinkClient("127.0.0.1", port)
    t0 = time.time()
    while not c.is_connected() and time.time() - t0 < 10:
        time.sleep(0.01)
    for name, m in send.items():
        c.send_message(pyigtl.TransformMessage(np.array(m), device_name=name), wait=True)
    got = {}
    while len(got) < 3 and time.time() - t0 < 20:
        for msg in c.get_latest_messages():
            if msg.message_type == "TRANSFORM":
                got[msg.device_name] = {"matrix": np.asarray(msg.matrix).tolist()}
            elif msg.message_type == "IMAGE":
                got[msg.device_name] = {"image": np.asarray(msg.image).tolist(),
                                        "ijk_to_world": np.asarray(msg.ijk_to_world_matrix).tolist(),
                                        "system": msg.world_coordinate_system}
            elif msg.message_type == "STRING":
                got[msg.device_name] = {"string": msg.string}
        time.sleep(0.01)
    time.sleep(0.2)
    c.stop()
    json.dump(got, open(out, "w"))
""")


def _client(port, out, send):
    return subprocess.Popen([sys.executable, "-c", CLIENT, str(port), str(out), json.dumps(send)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _projector():
    t = from_euler("xyz", [0.2, -0.3, 0.5], [100.0, -50.0, 300.0])
    return Projector(1000.0, (6, 8), (1.5, 1.2), (3.4, 2.1), t)


def test_pyigtl_client_exchanges_poses_plan_image_and_text(tmp_path):
    q = DEVICE.home + np.array([120.0, -80.0, 0.1, 40.0, 0.05, 30.0, 0.3, 0.2])
    fr = DEVICE.frames(q)
    bodies = default_carm_bodies()
    cart = T_BASE @ fr["cart"]
    housing = T_BASE @ fr["source"] @ bodies.source_from_housing
    plan = T_BASE @ DEVICE.fk(q)
    proj = _projector()
    image = np.arange(48, dtype=np.float32).reshape(6, 8) / 7.0
    with IGTLServer(port=0) as server:
        assert server.host == "127.0.0.1"
        server.send_transform("SourcePlanToTracker", plan)  # latched: the client gets it on connect
        server.send_image("Preview", image, proj)
        server.send_string("Guidance", "move base_x_mm +12.0 mm")
        p = _client(server.port, tmp_path / "got.json", {"CartToTracker": cart.tolist(),
                                                         "HousingToTracker": housing.tolist()})
        assert wait(lambda: len(server.poses()) == 2), server.stats
        frame = IGTLTracker(server).latest(time.time())
        reading = read_carm(frame, DEVICE, T_BASE, bodies, previous_q=q)
        # float32 on the wire: joints to about 1e-3 mm / rad
        assert reading.complete and np.allclose(reading.q, q, atol=2e-3), reading.q - q
        assert abs(time.time() - frame.timestamp_s) < 10
        p.communicate(timeout=30)
        assert p.returncode == 0
    got = json.loads((tmp_path / "got.json").read_text())
    assert np.allclose(got["SourcePlanToTracker"]["matrix"], plan, atol=1e-3)
    assert got["Guidance"]["string"] == "move base_x_mm +12.0 mm"
    img = got["Preview"]
    assert np.allclose(np.array(img["image"])[0], image, atol=1e-6)
    # the geometry: pixel (u, v) of the received image lies where the projector puts it (its own projection
    # matrix, an independent path), and pixel centres sit at sdd along the beam
    m = np.array(img["ijk_to_world"])
    uv = np.array([[0, 0], [7, 5], [3.4, 2.1], [2, 4]], float)
    world = apply(m, np.column_stack([uv, np.zeros(len(uv))]))
    assert np.allclose(proj.project(world), uv, atol=1e-3)
    depth = apply(np.linalg.inv(proj.tracker_from_source), world)[:, 2]
    assert np.allclose(depth, proj.sdd_mm, atol=1e-2)
    assert np.allclose(m, image_to_tracker(proj), atol=1e-3)


def _header(mtype: bytes, name: bytes, size: int, crc: int = 0, version: int = 1) -> bytes:
    return struct.pack("> H 12s 20s I I Q Q", version, mtype, name, int(time.time()), 0, size, crc)


def _raw(port, data: bytes, close=True):
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(data)
    if close:
        time.sleep(0.05)
        s.close()
    return s


def test_malformed_truncated_and_oversized_messages_are_rejected_and_the_server_survives():
    from pyigtl.messages import CRC64

    good = pyigtl.TransformMessage(make_transform(None, [1.0, 2.0, 3.0]), device_name="CartToTracker").pack()
    with IGTLServer(port=0, max_body_bytes=4096, body_timeout_s=0.5) as server:
        _raw(server.port, b"\xff" * 58)  # not a header
        _raw(server.port, _header(b"IMAGE", b"Big", 10 ** 9))  # oversized announcement
        _raw(server.port, _header(b"TRANSFORM", b"CartToTracker", 48) + b"\x00" * 20)  # truncated, then closed
        stalled = _raw(server.port, _header(b"TRANSFORM", b"CartToTracker", 48) + b"\x00" * 8, close=False)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        _raw(server.port, bytes(bad_crc))  # CRC mismatch: dropped, stream in sync
        body = b"\x00" * 40
        _raw(server.port, _header(b"TRANSFORM", b"Short", 40, CRC64(body)) + body)  # wrong TRANSFORM size
        nan = struct.pack("> 12f", *([float("nan")] * 12))
        _raw(server.port, _header(b"TRANSFORM", b"Nan", 48, CRC64(nan)) + nan)  # not finite
        assert wait(lambda: server.stats.rejected >= 6, 5.0), server.stats.reasons
        stalled.close()
        reasons = " | ".join(server.stats.reasons)
        for word in ("not ASCII", "exceeds", "truncated", "CRC", "48 bytes", "not rigid"):
            assert word in reasons, reasons
        assert server.poses() == {}
        # after all that, a well-formed message is still received
        _raw(server.port, good)
        assert wait(lambda: "CartToTracker" in server.poses())
        assert np.allclose(server.poses()["CartToTracker"].tracker_from_body[:3, 3], [1, 2, 3])


def test_server_survives_a_client_disconnect_and_serves_the_next(tmp_path):
    with IGTLServer(port=0) as server:
        server.send_transform("SourcePlanToTracker", np.eye(4))
        s = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        assert wait(lambda: server.n_clients == 1)
        s.close()
        server.send_string("Guidance", "x" * 1000)  # sending to the gone client drops it, no exception
        assert wait(lambda: server.n_clients == 0, 5.0)
        server.send_string("Guidance", "after")
        server.send_image("Preview", np.zeros((6, 8)), _projector())
        p = _client(server.port, tmp_path / "got.json", {})
        p.communicate(timeout=30)
        got = json.loads((tmp_path / "got.json").read_text())
        assert got["Guidance"]["string"] == "after" and "SourcePlanToTracker" in got


def test_bad_outgoing_messages_are_refused():
    from carmnav.errors import InputError

    with IGTLServer(port=0, max_body_bytes=1000) as server:
        with pytest.raises(InputError, match="rigid"):
            server.send_transform("X", np.diag([2.0, 1, 1, 1]))
        with pytest.raises(InputError, match="exceeds"):
            proj = Projector(1000.0, (40, 40), (1.0, 1.0))
            server.send_image("P", np.zeros((40, 40)), proj)
        with pytest.raises(InputError, match="20 ASCII"):
            server.send_transform("SourceTargetToTracker", np.eye(4))  # 21 characters: would be cut on the wire
    with pytest.raises(InputError, match="igtl://"):
        IGTLTracker.from_url("tcp://x:1")


STREAMER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import pyigtl
    port, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    poses = json.loads(sys.argv[4])
    c = pyigtl.OpenIGTLinkClient("127.0.0.1", port)
    t0 = time.time()
    while not c.is_connected() and time.time() - t0 < 20:
        time.sleep(0.01)
    got = {}
    t1 = time.time()
    while time.time() - t1 < seconds:
        for name, m in poses.items():
            c.send_message(pyigtl.TransformMessage(np.array(m), device_name=name), wait=False)
        for msg in c.get_latest_messages():
            got[msg.device_name] = msg.message_type
        time.sleep(1 / 30)
    c.stop()  # the connection is lost mid-guidance
    json.dump(got, open(out, "w"))
""")


def test_guide_over_openigtlink_stops_safely_when_the_connection_is_lost(tmp_path):
    from carmnav.io import write_json
    from carmnav.kinematics import joints_to_dict

    q_target = DEVICE.home + np.array([200.0, 0, 0, 30.0, 0, 0, 0, 0.2])
    write_json(tmp_path / "plan.json", {
        "source_pose": {}, "mode": "translation", "tracker_from_base": T_BASE,
        "tracker_from_source": T_BASE @ DEVICE.fk(q_target),
        "joints_mobile_base": {"device": DEVICE.name, "joints": joints_to_dict(q_target), "reachable": True}})
    fr = DEVICE.frames(DEVICE.home)
    poses = {"CartToTracker": (T_BASE @ fr["cart"]).tolist(),
             "HousingToTracker": (T_BASE @ fr["source"] @ default_carm_bodies().source_from_housing).tolist()}
    from carmnav.io import write_xray

    write_xray(tmp_path / "preview.json", np.ones((6, 8)), _projector())
    port = free_port()
    guide = subprocess.Popen([sys.executable, "-m", "carmnav", "guide", "--plan", str(tmp_path / "plan.json"),
                              "--tracker", f"igtl://127.0.0.1:{port}", "--timeout-s", "4.5", "--log",
                              str(tmp_path / "log.json"), "--preview", str(tmp_path / "preview.json")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)  # the server starts (imports)
    peer = _client_stream(port, tmp_path / "got.json", poses)
    peer.communicate(timeout=60)
    out, err = guide.communicate(timeout=60)
    assert guide.returncode == 1, err  # not done: nobody moved the C-arm
    states = json.loads((tmp_path / "log.json").read_text())["states"]
    shown = [s for s in states if s["joints"] is not None]
    assert len(shown) > 10
    for s in shown:  # every pose shown was fresh, and is the C-arm at home
        assert 0 <= s["now_s"] - s["timestamp_s"] <= 0.2 + 1e-6
        assert abs(s["joints"]["base_x_mm"]) < 0.01 and abs(s["joints"]["lift_mm"] - 225.0) < 0.01
        assert s["next_move"]["joint"] == "base_x_mm" and abs(s["next_move"]["remaining"] - 200.0) < 0.01
    last = states[-1]
    assert last["status"] == "stopped" and last["joints"] is None
    assert "stale" in last["message"] and "no OpenIGTLink client" in last["message"]
    got = json.loads((tmp_path / "got.json").read_text())
    assert got.get("SourcePlanToTracker") == "TRANSFORM" and got.get("Guidance") == "STRING"
    assert got.get("SourceToTracker") == "TRANSFORM" and got.get("PreviewDRR") == "IMAGE"


def _client_stream(port, out, poses):
    return subprocess.Popen([sys.executable, "-c", STREAMER, str(port), "2.0", str(out), json.dumps(poses)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_position_messages_give_the_pose_of_their_quaternion():
    from pyigtl.messages import CRC64
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    x, y, z, w = r.as_quat()
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    with IGTLServer(port=0) as server:
        full = struct.pack("> 7f", 10.0, -20.0, 30.0, x, y, z, w)  # position + quaternion (ox, oy, oz, w)
        _raw(server.port, _header(b"POSITION", b"Full", 28, CRC64(full)) + full)
        short = struct.pack("> 6f", 1.0, 2.0, 3.0, x, y, z)  # w left out (>= 0)
        _raw(server.port, _header(b"POSITION", b"Short", 24, CRC64(short)) + short)
        assert wait(lambda: len(server.poses()) == 2)
        for name, t in (("Full", [10, -20, 30]), ("Short", [1, 2, 3])):
            m = server.poses()[name].tracker_from_body
            assert np.allclose(m[:3, :3], r.as_matrix(), atol=1e-6) and np.allclose(m[:3, 3], t, atol=1e-5)


def test_guide_over_openigtlink_plans_the_move_order_from_the_live_start(tmp_path):
    """The collision-free order is planned from the C-arm's first live reading, not from the home pose or the
    planner's start: the docs/motion.md move (the orbital must swing before the lift clears the table) streamed as
    the live start gives plan_order's own answer for that start, which is not the base-first chain order."""
    pytest.importorskip("fcl")
    from types import SimpleNamespace

    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.guidance import BASE_FIRST_ORDER
    from carmnav.io import write_json
    from carmnav.kinematics import JOINT_KEYS, joints_from_user, joints_to_dict
    from carmnav.motion import Environment, plan_order, table_obstacle
    from carmnav.phantom import PhantomConfig
    from carmnav.planning import Table

    start = joints_from_user(np.array([0, 0, 0, 43.27, 0, 100, 0, 45.84]))
    goal = joints_from_user(np.array([0, 0, 0, 196.32, 0, 100, 0, -7.45]))
    t_base = demo_base_pose()
    room = default_room(SimpleNamespace(config=PhantomConfig()))
    table = {"min_mm": list(room.table_min_mm), "max_mm": list(room.table_max_mm)}
    write_json(tmp_path / "plan.json", {
        "source_pose": {}, "mode": "translation", "tracker_from_base": t_base,
        "tracker_from_source": t_base @ DEVICE.fk(goal), "inputs": {"table": table},
        "joints_mobile_base": {"device": DEVICE.name, "joints": joints_to_dict(goal), "reachable": True}})
    env = Environment(t_base, [table_obstacle(Table(room.table_min_mm, room.table_max_mm))])
    direct = plan_order(DEVICE, start, goal, env)
    assert direct.order is not None and direct.order != tuple(BASE_FIRST_ORDER)
    fr = DEVICE.frames(start)
    poses = {"CartToTracker": (t_base @ fr["cart"]).tolist(),
             "HousingToTracker": (t_base @ fr["source"] @ default_carm_bodies().source_from_housing).tolist()}
    port = free_port()
    guide = subprocess.Popen([sys.executable, "-m", "carmnav", "guide", "--plan", str(tmp_path / "plan.json"),
                              "--tracker", f"igtl://127.0.0.1:{port}", "--timeout-s", "4.5", "--log",
                              str(tmp_path / "log.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)
    _client_stream(port, tmp_path / "got.json", poses).communicate(timeout=60)
    _, err = guide.communicate(timeout=60)
    assert guide.returncode == 1, err  # not done: nobody moved the C-arm
    assert "first complete tracker reading" in err
    shown = [s for s in json.loads((tmp_path / "log.json").read_text())["states"] if s["joints"] is not None]
    assert len(shown) > 10
    want = [JOINT_KEYS[i] for i in direct.order]
    for s in shown:  # every state shown, the first included, lists its moves in the live start's order
        assert [m["joint"] for m in s["moves"]] == want
        assert abs(s["joints"]["orbital_deg"] - 45.84) < 0.01
    assert shown[0]["next_move"]["joint"] == "orbital_deg"
