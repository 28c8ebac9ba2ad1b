"""An OpenIGTLink *client* tracker: carmnav connects to a server (PLUS, 3D Slicer's OpenIGTLinkIF in server mode,
a pyigtl server) that streams the C-arm's poses as TRANSFORM (or POSITION) messages.

:class:`IGTLClientTracker` is a :class:`carmnav.tracking.Tracker`: ``latest(now_s)`` gives the newest poses of the
C-arm bodies (``CartToTracker`` -> cart, ``HousingToTracker`` -> source housing, as
:data:`carmnav.tracking.igtl.DEFAULT_BODY_NAMES`) in one :class:`carmnav.tracking.TrackerFrame`. (Its mirror image,
carmnav as the server PLUS or Slicer connect to, is :class:`carmnav.tracking.igtl.IGTLTracker`.)

Timestamps: a pose is stamped on the local Unix clock (``time.time()``, :meth:`IGTLClientTracker.now`) with the
*earlier* of the sender's timestamp and the time it arrived (the receipt time when the sender leaves it 0). So a
pose is never fresher than its arrival, a sender clock running ahead cannot make old data look new, and after a
disconnect the poses keep their old stamps: they go stale, they are never shown as current. A frame's timestamp is
that of its *oldest* body.

Safety: a header whose body exceeds ``max_body_bytes``, or that is not an OpenIGTLink header, closes the
connection (the stream cannot be trusted after it); a body failing its CRC64, of the wrong size or with a
non-rigid or non-finite matrix is dropped and counted (``stats``); a message that stalls for ``body_timeout_s``
or a lost connection closes it. In every case the client reconnects every ``reconnect_s`` until :meth:`close`.
At most 64 device names are kept. Frames: the sender's tracker frame, mm.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from urllib.parse import urlparse

import numpy as np

from carmnav.errors import InputError
from carmnav.tracking._bodies import BodyPose
from carmnav.tracking._tracker import TrackerFrame
from carmnav.tracking.igtl import (
    _HEADER,
    _MAX_DEVICES,
    DEFAULT_BODY_NAMES,
    DEFAULT_PORT,
    MAX_BODY_BYTES,
    _close,
    _pyigtl,
    _Stats,
    decode_pose,
    recv_exact,
)

__all__ = ["IGTLClientTracker", "decode_pose", "parse_url"]


def parse_url(url: str) -> tuple[str, int]:
    """``igtl://HOST:PORT`` -> (host, port); the port defaults to 18944. InputError for anything else."""
    u = urlparse(str(url))
    try:
        port = u.port or DEFAULT_PORT
    except ValueError:
        port = None
    if u.scheme != "igtl" or not u.hostname or port is None or u.path not in ("", "/"):
        raise InputError(f"an OpenIGTLink server is igtl://HOST:PORT (e.g. igtl://127.0.0.1:18944), got {url!r}")
    return u.hostname, port


class IGTLClientTracker:
    """A :class:`carmnav.tracking.Tracker` fed by an OpenIGTLink server carmnav connects to (module docstring).

    host, port : the server (default 127.0.0.1:18944, PLUS's and Slicer's default port).
    body_names : {device name: body name} (default :data:`carmnav.tracking.igtl.DEFAULT_BODY_NAMES`).
    max_body_bytes : the largest message body accepted (bytes; a larger announcement closes the connection).
    reconnect_s : the wait between connection attempts (s). body_timeout_s : a message stalled this long closes the
    connection. Counters: ``connections`` (made), ``stats`` (received, rejected with reasons, dropped connections).
    The receiving thread starts at once; :meth:`close` stops it.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, body_names=None,
                 max_body_bytes: int = MAX_BODY_BYTES, reconnect_s: float = 0.5, body_timeout_s: float = 5.0):
        self._crc64 = _pyigtl().messages.CRC64
        if not 0 < int(port) < 65536:
            raise InputError(f"OpenIGTLink port must be in 1..65535, got {port}")
        if not (reconnect_s > 0 and body_timeout_s > 0 and max_body_bytes > 0):
            raise InputError("reconnect_s, body_timeout_s and max_body_bytes must be positive")
        self.host, self.port = str(host), int(port)
        self.body_names = dict(DEFAULT_BODY_NAMES if body_names is None else body_names)
        self.max_body_bytes, self.reconnect_s, self.body_timeout_s = int(max_body_bytes), reconnect_s, body_timeout_s
        self.rate_hz = 30.0
        self.stats = _Stats()
        self.connections = 0
        self.connected = False
        self.last_error = "not connected yet"
        self._poses: dict[str, BodyPose] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._index, self._last_key = 0, None
        self._thread = threading.Thread(target=self._run, name="igtl-client", daemon=True)
        self._thread.start()

    @classmethod
    def from_url(cls, url: str, **kwargs) -> IGTLClientTracker:
        """``igtl://HOST:PORT`` (port default 18944) -> a client tracker connecting there (:func:`parse_url`)."""
        return cls(*parse_url(url), **kwargs)

    # --- the Tracker interface -------------------------------------------------------------------------------
    def now(self) -> float:
        """The clock of the frames: Unix time, s."""
        return time.time()

    def latest(self, now_s: float) -> TrackerFrame | None:
        """The newest pose of each C-arm body received so far (None before the first); a frame's timestamp is
        its oldest body's, so it goes stale when any body stops arriving."""
        with self._lock:
            poses = dict(self._poses)
        bodies = {b: BodyPose(b, poses[d].timestamp_s, poses[d].tracker_from_body, 0.0, 0)
                  for d, b in self.body_names.items() if d in poses}
        if not bodies:
            return None
        key = tuple(sorted((b, p.timestamp_s) for b, p in bodies.items()))
        with self._lock:
            if key != self._last_key:
                self._index += 1
                self._last_key = key
            index = self._index
        return TrackerFrame(min(p.timestamp_s for p in bodies.values()), index, {}, bodies)

    def poses(self) -> dict[str, BodyPose]:
        """The newest pose received per device name."""
        with self._lock:
            return dict(self._poses)

    def status(self) -> str:
        """One line: connected to the server, or why not (the client keeps retrying)."""
        if self.connected:
            return f"OpenIGTLink: connected to {self.host}:{self.port}"
        return (f"OpenIGTLink: not connected to {self.host}:{self.port} ({self.last_error}); retrying every "
                f"{self.reconnect_s:g} s")

    def close(self) -> None:
        """Stop receiving (and close the connection)."""
        self._stop.set()
        self._thread.join(timeout=3.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- receiving -------------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=1.0)
            except OSError as e:
                self.last_error = e.strerror or str(e) or type(e).__name__
                self._stop.wait(self.reconnect_s)
                continue
            self.connections += 1
            self.connected = True
            try:
                why = self._receive(sock)
            finally:
                self.connected = False
                _close(sock)
            self.stats.dropped_clients += 1
            self.last_error = why
            if why != "closed by carmnav":
                self.stats.reject(why)
            self._stop.wait(self.reconnect_s)

    def _recv_exact(self, sock, n: int, started: bool) -> bytes | None:
        return recv_exact(sock, n, started, self._stop, self.body_timeout_s)

    def _receive(self, sock) -> str:
        """Read messages until the connection ends; returns why it ended."""
        while True:
            head = self._recv_exact(sock, _HEADER.size, False)
            if head is None:
                return "closed by carmnav" if self._stop.is_set() else "the server closed the connection"
            version, mtype, dname, ts1, ts2, size, crc = _HEADER.unpack(head)
            try:
                mtype, dname = mtype.rstrip(b"\0").decode("ascii"), dname.rstrip(b"\0").decode("ascii")
            except UnicodeDecodeError:
                return "header is not ASCII (not OpenIGTLink)"
            if version not in (1, 2) or not mtype or not mtype.isprintable():
                return f"bad header (version {version}, type {mtype!r})"
            if size > self.max_body_bytes:
                return f"{mtype} body of {size} bytes exceeds the {self.max_body_bytes}-byte limit"
            body = self._recv_exact(sock, int(size), True) if size else b""
            if body is None:
                return ("closed by carmnav" if self._stop.is_set()
                        else f"{mtype} message truncated ({size} bytes announced)")
            received = time.time()
            if self._crc64(body) != crc:
                self.stats.reject(f"{mtype} {dname!r}: CRC mismatch")
                continue
            try:
                m = decode_pose(version, mtype, body)
            except (ValueError, struct.error) as e:
                self.stats.reject(f"{mtype} {dname!r}: {e}")
                continue
            if m is None:
                continue  # other message types are accepted and ignored
            self._keep(dname, m, ts1, ts2, received)

    def _keep(self, name: str, matrix: np.ndarray, ts1: int, ts2: int, received: float) -> None:
        from pyigtl.messages import _igtl_frac_to_nanosec

        sent = ts1 + _igtl_frac_to_nanosec(ts2) * 1e-9
        stamp = received if ts1 == 0 else min(sent, received)  # never fresher than its arrival
        with self._lock:
            if name not in self._poses and len(self._poses) >= _MAX_DEVICES:
                self.stats.reject(f"more than {_MAX_DEVICES} device names; {name!r} ignored")
                return
            self.stats.received += 1
            self._poses[name] = BodyPose(name, float(stamp), matrix, 0.0, 0)
