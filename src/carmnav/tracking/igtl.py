"""OpenIGTLink source and sink (pyigtl's message classes; our own bounded TCP server).

:class:`IGTLServer` listens on 127.0.0.1 (by default) for OpenIGTLink clients (3D Slicer's OpenIGTLinkIF, PLUS
in client mode, a pyigtl client):

- in: TRANSFORM and POSITION messages, kept per device name as :class:`carmnav.tracking.BodyPose`
  (the message's timestamp; its receipt time when the sender leaves it 0);
- out: TRANSFORM (``SourcePlanToTracker``: the plan; ``SourceToTracker``: the current source pose), IMAGE
  (``PreviewDRR``: the preview DRR with its geometry: pixel (u, v) -> tracker frame, mm) and STRING
  (``Guidance``: the guidance text), sent to every client and kept, so a client that connects later gets the
  newest of each at once.

Device names are at most 20 bytes (the OpenIGTLink header's field; pyigtl truncates longer ones silently), so
the plan goes out as ``SourcePlanToTracker``: the 21-character ``SourceTargetToTracker`` would arrive cut to
``SourceTargetToTracke``. Longer names are refused here.

Safety: a header whose body is larger than ``max_body_bytes``, or that is not a valid OpenIGTLink header, closes
that client's connection (the stream cannot be trusted after it); a body that fails its CRC or does not decode is
dropped and counted; a client that stops mid-message (truncated) or disconnects is dropped. The server keeps
serving the others in every case. Frames: whatever the sender's tracker frame is (``tracker``), mm.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from urllib.parse import urlparse

import numpy as np

from carmnav.errors import InputError
from carmnav.tracking._bodies import BodyPose
from carmnav.tracking._tracker import TrackerFrame

__all__ = ["IGTLServer", "IGTLTracker", "image_to_tracker", "DEFAULT_PORT", "MAX_BODY_BYTES", "PLAN_NAME",
           "CURRENT_NAME", "IMAGE_NAME", "TEXT_NAME", "DEFAULT_BODY_NAMES", "decode_pose"]

DEFAULT_PORT = 18944
MAX_BODY_BYTES = 16 * 1024 * 1024
"""Largest message body accepted (bytes): a 2048 x 2048 float32 image fits."""
_MAX_DEVICES = 64  # distinct incoming device names kept (bounded memory)
_HEADER = struct.Struct("> H 12s 20s I I Q Q")
_ACCEPTED_TYPES = ("TRANSFORM", "POSITION", "STRING", "IMAGE", "STATUS", "GET_TRANSFORM", "GET_STATUS")
PLAN_NAME, CURRENT_NAME, IMAGE_NAME, TEXT_NAME = "SourcePlanToTracker", "SourceToTracker", "PreviewDRR", "Guidance"
"""The outgoing device names (Slicer's FromToTo convention for transforms)."""
DEFAULT_BODY_NAMES = {"CartToTracker": "cart", "HousingToTracker": "source"}
"""Incoming TRANSFORM device names -> the C-arm body they are (Slicer's FromToTo names)."""


def _pyigtl():
    try:
        import pyigtl
    except ImportError:  # pragma: no cover - pyigtl is in the test extra
        raise InputError("OpenIGTLink needs pyigtl: pip install 'carmnav[igtl]'") from None
    return pyigtl


@dataclass
class _Stats:
    received: int = 0
    rejected: int = 0
    dropped_clients: int = 0
    reasons: list = field(default_factory=list)

    def reject(self, why: str) -> None:
        self.rejected += 1
        self.reasons = (self.reasons + [why])[-20:]


def _rigid(m: np.ndarray) -> bool:
    r = m[:3, :3]
    return bool(np.all(np.isfinite(m)) and np.allclose(r.T @ r, np.eye(3), atol=1e-3) and np.linalg.det(r) > 0)


def _quat_matrix(x, y, z, w) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([x, y, z, w]).as_matrix()


def recv_exact(sock, n: int, started: bool, stop, body_timeout_s: float) -> bytes | None:
    """n bytes from ``sock``, or None on a closed connection, when ``stop`` (a threading.Event) is set, or when a
    message (``started``, or once its first bytes came) stalls for ``body_timeout_s`` seconds. Polls every 0.2 s."""
    import select

    buf = bytearray()
    t_last = time.monotonic()
    while len(buf) < n:
        if stop.is_set():
            return None
        try:
            ready, _, _ = select.select([sock], [], [], 0.2)
        except (OSError, ValueError):  # closed under us (another thread dropped it, or the server stopped)
            return None
        if not ready:
            if (started or buf) and time.monotonic() - t_last > body_timeout_s:
                return None
            continue
        try:
            chunk = sock.recv(min(n - len(buf), 1 << 20))
        except OSError:
            return None
        if not chunk:
            return None
        buf += chunk
        t_last = time.monotonic()
    return bytes(buf)


def decode_pose(version: int, message_type: str, body: bytes) -> np.ndarray | None:
    """The rigid 4x4 (mm) of a TRANSFORM (48-byte body) or POSITION (24 or 28 bytes: position and quaternion)
    message body; None for any other message type. Version 2 bodies lose their extended header and metadata
    first. Raises ValueError for a body of the wrong size or a matrix that is not rigid and finite."""
    if message_type not in ("TRANSFORM", "POSITION"):
        return None
    if version == 2:
        if len(body) < 12:
            raise ValueError(f"a version-2 {message_type} body is at least 12 bytes, got {len(body)}")
        ext, mh, mb, _ = struct.unpack("> H H I I", body[:12])
        if ext < 12 or ext + mh + mb > len(body):
            raise ValueError("the version-2 extended header does not fit the body")
        body = body[ext:len(body) - (mh + mb)]
    m = np.eye(4)
    if message_type == "TRANSFORM":
        if len(body) != 48:
            raise ValueError(f"a TRANSFORM body is 48 bytes, got {len(body)}")
        v = struct.unpack("> 12f", body)
        m[:3, :3] = np.array(v[:9]).reshape(3, 3).T
        m[:3, 3] = v[9:]
    else:
        if len(body) not in (24, 28):
            raise ValueError(f"a POSITION body with orientation is 24 or 28 bytes, got {len(body)}")
        v = struct.unpack(f"> {len(body) // 4}f", body)
        q = v[3:] if len(v) == 7 else (*v[3:6], np.sqrt(max(0.0, 1.0 - sum(x * x for x in v[3:6]))))
        if not np.all(np.isfinite(v)) or not np.linalg.norm(q) > 0:
            raise ValueError("the position or quaternion is not finite")
        m[:3, :3] = _quat_matrix(*q)
        m[:3, 3] = v[:3]
    if not _rigid(m):
        raise ValueError("the transform is not rigid or not finite")
    return m


def image_to_tracker(projector) -> np.ndarray:
    """4x4 ``tracker_from_ijk`` of a detector image sent as IMAGE: i = column u, j = row v, k along the beam, each
    scaled by its spacing (mm, k: 1 mm), origin at pixel (0, 0). projector : :class:`carmnav.geometry.Projector`."""
    t = np.asarray(projector.tracker_from_source, dtype=float)
    cu, cv = projector.principal_point_px
    rs, cs = projector.pixel_spacing_mm
    m = np.eye(4)
    m[:3, 0] = t[:3, 0] * cs
    m[:3, 1] = t[:3, 1] * rs
    m[:3, 2] = t[:3, 2]
    m[:3, 3] = t[:3, :3] @ np.array([-cu * cs, -cv * rs, projector.sdd_mm]) + t[:3, 3]
    return m


class IGTLServer:
    """A bounded OpenIGTLink server (module docstring). ``port=0`` picks a free port (``self.port``)."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, max_body_bytes: int = MAX_BODY_BYTES,
                 max_clients: int = 8, body_timeout_s: float = 5.0):
        self._pyigtl = _pyigtl()
        self.max_body_bytes = int(max_body_bytes)
        self.max_clients = int(max_clients)
        self.body_timeout_s = float(body_timeout_s)
        self.stats = _Stats()
        self._poses: dict[str, BodyPose] = {}
        self._latched: dict[tuple[str, str], bytes] = {}
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._count = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, int(port)))
        except OSError as e:
            self._sock.close()
            raise InputError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
        self._sock.listen(4)
        self._sock.settimeout(0.2)
        self.host, self.port = self._sock.getsockname()[:2]
        self._thread = threading.Thread(target=self._accept_loop, name="igtl-accept", daemon=True)
        self._thread.start()

    # --- life cycle ------------------------------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with self._lock:
            for c in self._clients:
                _close(c)
            self._clients.clear()
        _close(self._sock)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            with self._lock:
                full = len(self._clients) >= self.max_clients
                if not full:
                    self._clients.append(conn)
                    latched = list(self._latched.values())
            if full:
                _close(conn)
                continue
            conn.settimeout(2.0)
            for data in latched:
                if not self._send_to(conn, data):
                    break
            threading.Thread(target=self._client_loop, args=(conn,), name="igtl-client", daemon=True).start()

    def _drop(self, conn, why: str | None = None) -> None:
        with self._lock:
            if conn in self._clients:
                self._clients.remove(conn)
                self.stats.dropped_clients += 1
        if why:
            self.stats.reject(why)
        _close(conn)

    # --- receiving -------------------------------------------------------------------------------------------
    def _recv_exact(self, conn, n: int, started: bool) -> bytes | None:
        return recv_exact(conn, n, started, self._stop, self.body_timeout_s)

    def _client_loop(self, conn) -> None:
        crc64 = self._pyigtl.messages.CRC64
        while not self._stop.is_set():
            head = self._recv_exact(conn, _HEADER.size, False)
            if head is None:
                self._drop(conn)
                return
            version, mtype, dname, ts1, ts2, size, crc = _HEADER.unpack(head)
            try:
                mtype = mtype.rstrip(b"\0").decode("ascii")
                dname = dname.rstrip(b"\0").decode("ascii")
            except UnicodeDecodeError:
                self._drop(conn, "header is not ASCII (not OpenIGTLink)")
                return
            if version not in (1, 2) or not mtype.isprintable() or not mtype:
                self._drop(conn, f"bad header (version {version}, type {mtype!r})")
                return
            if size > self.max_body_bytes:
                self._drop(conn, f"{mtype} body of {size} bytes exceeds the {self.max_body_bytes}-byte limit")
                return
            body = self._recv_exact(conn, int(size), True) if size else b""
            if body is None:
                self._drop(conn, f"{mtype} message truncated ({size} bytes announced)")
                return
            if crc64(body) != crc:
                self.stats.reject(f"{mtype} {dname!r}: CRC mismatch")
                continue
            try:
                self._handle(version, mtype, dname, ts1, ts2, body)
            except Exception as e:  # a body that does not decode: dropped, the stream stays in sync
                self.stats.reject(f"{mtype} {dname!r}: {type(e).__name__}: {e}")

    def _handle(self, version, mtype, dname, ts1, ts2, body) -> None:
        from pyigtl.messages import _igtl_frac_to_nanosec

        ts = ts1 + _igtl_frac_to_nanosec(ts2) * 1e-9
        ts = time.time() if ts1 == 0 else ts
        m = decode_pose(version, mtype, body)
        if m is None:
            return  # other types are accepted and ignored
        with self._lock:
            if dname not in self._poses and len(self._poses) >= _MAX_DEVICES:
                raise ValueError(f"more than {_MAX_DEVICES} device names; {dname!r} ignored")
            self._count += 1
            self.stats.received += 1
            self._poses[dname] = BodyPose(dname, float(ts), m, 0.0, 0)

    def poses(self) -> dict[str, BodyPose]:
        """The newest pose received per device name."""
        with self._lock:
            return dict(self._poses)

    # --- sending ---------------------------------------------------------------------------------------------
    def _send_to(self, conn, data: bytes) -> bool:
        try:
            conn.sendall(data)
            return True
        except OSError:
            self._drop(conn)
            return False

    def _broadcast(self, key, data: bytes) -> None:
        if not key[1] or len(key[1].encode("ascii", "replace")) > 20:
            raise InputError(f"OpenIGTLink device name {key[1]!r} must be 1 to 20 ASCII characters")
        with self._lock:
            self._latched[key] = data
            clients = list(self._clients)
        for c in clients:
            self._send_to(c, data)

    def send_transform(self, name: str, matrix) -> None:
        """TRANSFORM ``name`` (e.g. :data:`PLAN_NAME`), a rigid 4x4 (mm)."""
        m = np.asarray(matrix, dtype=float)
        if m.shape != (4, 4) or not _rigid(m):
            raise InputError(f"{name}: a TRANSFORM must be a rigid 4x4 matrix")
        msg = self._pyigtl.TransformMessage(m, device_name=name)
        self._broadcast(("TRANSFORM", name), msg.pack())

    def send_string(self, name: str, text: str) -> None:
        """STRING ``name`` (e.g. ``Guidance``), UTF-8, at most 65535 bytes."""
        if len(text.encode("utf8")) > 65535:
            raise InputError(f"{name}: a STRING message holds at most 65535 bytes")
        self._broadcast(("STRING", name), self._pyigtl.StringMessage(text, device_name=name).pack())

    def send_image(self, name: str, image, projector) -> None:
        """IMAGE ``name``: a detector image (rows, cols) at ``projector``'s pose (:func:`image_to_tracker`)."""
        img = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
        if img.ndim != 2 or img.shape != tuple(projector.size_px):
            raise InputError(f"{name}: the image must be (rows, cols) = {tuple(projector.size_px)}, got {img.shape}")
        if img.nbytes + 200 > self.max_body_bytes:
            raise InputError(f"{name}: the image ({img.nbytes} bytes) exceeds the {self.max_body_bytes}-byte limit")
        msg = self._pyigtl.ImageMessage(img[None], ijk_to_world_matrix=image_to_tracker(projector),
                                        world_coordinate_system="ras", device_name=name)
        self._broadcast(("IMAGE", name), msg.pack())


class IGTLTracker:
    """A :class:`carmnav.tracking.Tracker` on an :class:`IGTLServer`: the C-arm bodies from received TRANSFORMs.

    body_names : {device name: body name} (default :data:`DEFAULT_BODY_NAMES`: ``CartToTracker`` -> cart,
    ``HousingToTracker`` -> source housing). A frame's timestamp is that of its *oldest* body, so one stale
    body makes the whole frame stale. The clock is ``time.time()`` (OpenIGTLink timestamps are Unix times).
    """

    def __init__(self, server: IGTLServer, body_names=None):
        self.server = server
        self.body_names = dict(DEFAULT_BODY_NAMES if body_names is None else body_names)
        self.rate_hz = 30.0
        self._index = 0
        self._last_key = None

    @classmethod
    def from_url(cls, url: str) -> IGTLTracker:
        """``igtl://HOST:PORT`` -> a tracker on a new server listening there."""
        u = urlparse(url)
        if u.scheme != "igtl" or not u.hostname:
            raise InputError(f"an OpenIGTLink tracker is igtl://HOST:PORT, got {url!r}")
        return cls(IGTLServer(u.hostname, u.port or DEFAULT_PORT))

    def now(self) -> float:
        return time.time()

    def latest(self, now_s: float) -> TrackerFrame | None:
        poses = self.server.poses()
        bodies = {b: poses[d] for d, b in self.body_names.items() if d in poses}
        if not bodies:
            return None
        bodies = {b: BodyPose(b, p.timestamp_s, p.tracker_from_body, p.rms_mm, p.n_markers) for b, p in bodies.items()}
        key = tuple(sorted((b, p.timestamp_s) for b, p in bodies.items()))
        if key != self._last_key:
            self._index += 1
            self._last_key = key
        return TrackerFrame(min(p.timestamp_s for p in bodies.values()), self._index, {}, bodies)

    def close(self) -> None:
        self.server.close()


def _close(sock) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass
