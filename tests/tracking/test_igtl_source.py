"""carmnav as an OpenIGTLink client: a pyigtl *server* in another process (as PLUS or Slicer would be) streams the
C-arm's poses; the client tracker delivers them with honest timestamps, goes stale (not frozen) when the server
stops, reconnects when it comes back, and survives malformed and oversized messages."""

import json
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from _igtl_peer import SERVER_PEER, free_port, wait  # noqa: E402
from carmnav.errors import InputError  # noqa: E402
from carmnav.geometry import from_euler  # noqa: E402
from carmnav.kinematics import load_device  # noqa: E402
from carmnav.tracking import Tracker, default_carm_bodies, read_carm  # noqa: E402
from carmnav.tracking.igtl_source import IGTLClientTracker, decode_pose, parse_url  # noqa: E402

DEVICE = load_device("arcadis-varic")
T_BASE = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])

def carm_poses(q) -> dict:
    """The CartToTracker and HousingToTracker poses of the C-arm at q (what a tracker would stream)."""
    fr = DEVICE.frames(q)
    return {"CartToTracker": T_BASE @ fr["cart"],
            "HousingToTracker": T_BASE @ fr["source"] @ default_carm_bodies().source_from_housing}


def start_peer(port: int, duration_s: float, poses: dict) -> subprocess.Popen:
    """A pyigtl OpenIGTLink server on 127.0.0.1:port in another process, streaming ``poses`` at 30 Hz for
    ``duration_s`` once a client connects, then stopping."""
    send = {k: np.asarray(v).tolist() for k, v in poses.items()}
    return subprocess.Popen([sys.executable, "-c", SERVER_PEER, str(port), str(duration_s), json.dumps(send)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_client_follows_a_pyigtl_server_goes_stale_when_it_stops_and_reconnects():
    q = DEVICE.home + np.array([120.0, -80.0, 0.1, 40.0, 0.05, 30.0, 0.3, 0.2])
    port = free_port()
    trk = IGTLClientTracker("127.0.0.1", port, reconnect_s=0.1)
    try:
        assert isinstance(trk, Tracker)
        assert trk.latest(trk.now()) is None and not trk.connected  # nothing to connect to yet: no frame invented
        assert wait(lambda: trk.stats.dropped_clients == 0 and "refused" in trk.status().lower(), 5)
        peer = start_peer(port, 2.0, carm_poses(q))
        try:
            assert wait(lambda: trk.latest(trk.now()) is not None and len(trk.latest(trk.now()).bodies) == 2)
            ages, readings = [], []
            t_end = time.time() + 1.0
            while time.time() < t_end:
                f = trk.latest(trk.now())
                ages.append(trk.now() - f.timestamp_s)
                readings.append(read_carm(f, DEVICE, T_BASE).q)
                time.sleep(0.05)
            assert trk.connected and max(ages) < 0.5 and min(ages) >= 0  # fresh while streaming, never future
            # the joints read back from the streamed poses (float32 on the wire)
            assert np.allclose(readings[-1][[0, 1, 3, 5]], q[[0, 1, 3, 5]], atol=0.05)
            assert np.allclose(readings[-1][[2, 4, 6, 7]], q[[2, 4, 6, 7]], atol=1e-4)
            assert peer.wait(timeout=20) == 0
        finally:
            peer.kill()
        # the server is gone: the client notices, the poses keep their old stamps and grow stale
        assert wait(lambda: not trk.connected, 5)
        f1 = trk.latest(trk.now())
        time.sleep(0.6)
        f2 = trk.latest(trk.now())
        assert f2.index == f1.index and f2.timestamp_s == f1.timestamp_s  # no new frame
        assert trk.now() - f2.timestamp_s > 0.6
        assert "not connected" in trk.status()
        # the server comes back (another process, new poses): the client reconnects by itself
        q2 = q.copy()
        q2[3] += 50.0
        peer = start_peer(port, 1.5, carm_poses(q2))
        try:
            assert wait(lambda: trk.latest(trk.now()).index > f2.index and trk.now()
                         - trk.latest(trk.now()).timestamp_s < 0.5)
            time.sleep(0.2)
            assert trk.connections == 2
            assert abs(read_carm(trk.latest(trk.now()), DEVICE, T_BASE).q[3] - q2[3]) < 0.05
        finally:
            peer.wait(timeout=20)
            peer.kill()
    finally:
        trk.close()


def _raw_server(port: int, payloads: list, served: list):
    """A plain TCP server: each connection gets the next payload, then the socket closes."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(4)
    srv.settimeout(10)

    def run():
        for data in payloads:
            try:
                c, _ = srv.accept()
            except OSError:
                break
            c.sendall(data)
            served.append(len(data))
            time.sleep(0.3)
            c.close()
        srv.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _msg(name: str, matrix, timestamp=None) -> bytes:
    return pyigtl.TransformMessage(np.asarray(matrix, float), device_name=name, timestamp=timestamp).pack()


def test_bad_messages_are_dropped_and_counted_and_the_client_keeps_going():
    good = carm_poses(DEVICE.home)["CartToTracker"]
    port = free_port()
    header = struct.Struct("> H 12s 20s I I Q Q")
    oversized = header.pack(1, b"TRANSFORM", b"CartToTracker", 0, 0, 1 << 30, 0)
    bad_crc = bytearray(_msg("CartToTracker", good))
    bad_crc[-1] ^= 0xFF
    nan = header.pack(1, b"TRANSFORM", b"CartToTracker", 0, 0, 48, 0)
    nan_body = struct.pack("> 12f", *([float("nan")] * 12))
    nan = nan[:-8] + struct.pack("> Q", pyigtl.messages.CRC64(nan_body)) + nan_body
    wrong_size_body = b"\0" * 40
    wrong = header.pack(1, b"TRANSFORM", b"CartToTracker", 0, 0, 40, pyigtl.messages.CRC64(wrong_size_body))
    future = _msg("HousingToTracker", good, timestamp=time.time() + 3600)  # a sender clock an hour ahead
    payloads = [b"GARBAGE" * 20,  # not OpenIGTLink: this connection is closed, the next one is made
                oversized,  # a body announced beyond the limit: closed before reading it
                bytes(bad_crc) + nan + wrong + wrong_size_body + future + _msg("CartToTracker", good)]
    served = []
    t = _raw_server(port, payloads, served)
    trk = IGTLClientTracker("127.0.0.1", port, reconnect_s=0.05, max_body_bytes=1 << 16)
    try:
        assert wait(lambda: "CartToTracker" in trk.poses(), 15)
        t_got = time.time()
        reasons = " | ".join(trk.stats.reasons)
        assert "bad header" in reasons or "not ASCII" in reasons
        assert "exceeds the 65536-byte limit" in reasons
        assert "CRC mismatch" in reasons and "not rigid or not finite" in reasons and "48 bytes, got 40" in reasons
        assert trk.stats.rejected >= 5 and trk.connections == 3
        assert np.allclose(trk.poses()["CartToTracker"].tracker_from_body, good, atol=1e-3)
        # the hour-ahead timestamp is clamped to the arrival: never fresher than received
        assert trk.poses()["HousingToTracker"].timestamp_s <= t_got
    finally:
        trk.close()
        t.join(5)


def test_decode_pose_and_urls():
    m = from_euler("xyz", [0.3, -0.2, 1.1], [10.0, -20.0, 30.0])
    msg = pyigtl.TransformMessage(m, device_name="X").pack()
    assert np.allclose(decode_pose(1, "TRANSFORM", msg[58:]), m, atol=1e-5)
    assert decode_pose(1, "STRING", b"abc") is None
    with pytest.raises(ValueError, match="48 bytes"):
        decode_pose(1, "TRANSFORM", msg[58:-4])
    assert parse_url("igtl://127.0.0.1:18945") == ("127.0.0.1", 18945)
    assert parse_url("igtl://localhost") == ("localhost", 18944)
    for bad in ("tcp://127.0.0.1:1", "igtl://:5", "igtl://h:99999", "127.0.0.1:18944"):
        with pytest.raises(InputError, match="igtl://HOST:PORT"):
            parse_url(bad)
