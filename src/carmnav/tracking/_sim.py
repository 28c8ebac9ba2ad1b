"""A simulated optical tracker watching the mobile C-arm: ground truth from the kinematics (FK of the true joint
values, placed at ``tracker_from_base``), with the faults of a real one, all seeded.

- Gaussian marker noise (``noise_mm`` per axis, sub-mm like an NDI Polaris);
- a frame rate (``rate_hz``): frame k is captured at ``t0_s + k / rate_hz``;
- latency (``latency_s``): a frame is delivered that long after its capture;
- occlusion: the source-housing markers are out of view while the orbital joint is inside one of
  ``occluded_orbital_deg`` (the paper reports exactly this during orbital rotation), and each marker is hidden
  at random with probability ``marker_dropout`` (staff in the line of sight);
- dropouts: blocks of ``dropout_burst`` consecutive frames are lost with probability ``dropout``.

Every random draw is a function of (seed, frame index) only, so a frame is the same however often and in whatever
order it is asked for.
"""

from __future__ import annotations

import bisect

import numpy as np

from carmnav.errors import InputError
from carmnav.tracking._carm import CarmBodies, default_carm_bodies
from carmnav.tracking._tracker import TrackerFrame

__all__ = ["SimulatedTracker"]

_MAX_LOOKBACK_FRAMES = 100_000


class SimulatedTracker:
    """A seeded simulated tracker of one C-arm (see the module docstring for the fault model).

    device : :class:`carmnav.kinematics.Device`; tracker_from_base : (4, 4) where base frame 0 stands.
    q0 : (8,) true joint values at ``t0_s`` (mm, rad). bodies : marker layout (default :func:`default_carm_bodies`).
    visible_bodies : the bodies whose markers the tracker can see at all (e.g. ``()`` for a tracker that sees no
    C-arm).
    """

    def __init__(self, device, tracker_from_base, q0, bodies: CarmBodies | None = None, *, rate_hz: float = 30.0,
                 noise_mm: float = 0.25, latency_s: float = 0.03, dropout: float = 0.0, dropout_burst: int = 3,
                 marker_dropout: float = 0.0, occluded_orbital_deg=((55.0, 90.0),),
                 visible_bodies=("cart", "source"), seed: int = 0, t0_s: float = 0.0):
        for name, v, lo in (("rate_hz", rate_hz, 1e-9), ("noise_mm", noise_mm, 0.0), ("latency_s", latency_s, 0.0)):
            if not np.isfinite(v) or v < lo:
                raise InputError(f"simulated tracker: {name} must be finite and >= {lo}, got {v}")
        for name, v in (("dropout", dropout), ("marker_dropout", marker_dropout)):
            if not 0.0 <= v <= 1.0:
                raise InputError(f"simulated tracker: {name} must be a probability in [0, 1], got {v}")
        if int(dropout_burst) < 1:
            raise InputError(f"simulated tracker: dropout_burst must be >= 1 frame, got {dropout_burst}")
        self.device = device
        self.tracker_from_base = np.asarray(tracker_from_base, dtype=float)
        self.bodies = default_carm_bodies() if bodies is None else bodies
        self.rate_hz, self.noise_mm, self.latency_s = float(rate_hz), float(noise_mm), float(latency_s)
        self.dropout, self.dropout_burst = float(dropout), int(dropout_burst)
        self.marker_dropout = float(marker_dropout)
        self.occluded_orbital_rad = [tuple(np.radians(r)) for r in occluded_orbital_deg]
        self.visible_bodies = tuple(visible_bodies)
        self.seed = int(seed)
        self.t0_s = float(t0_s)
        self._times = [self.t0_s]
        self._qs = [np.array(q0, dtype=float).reshape(8)]

    # --- ground truth ----------------------------------------------------------------------------------------
    def set_joints(self, q, t_s: float) -> None:
        """The C-arm's true joints are ``q`` (8,) (mm, rad) from time ``t_s`` on (times must not decrease)."""
        if t_s < self._times[-1]:
            raise InputError(f"simulated tracker: time went back ({t_s} s < {self._times[-1]} s)")
        self._times.append(float(t_s))
        self._qs.append(np.array(q, dtype=float).reshape(8))

    def true_joints(self, t_s: float) -> np.ndarray:
        """The true joints (8,) at time ``t_s`` (the last set at or before it)."""
        i = bisect.bisect_right(self._times, t_s) - 1
        return self._qs[max(i, 0)].copy()

    def true_markers(self, q) -> dict:
        """{marker id: (3,) true centre in the tracker frame, mm} for joints q, every marker of every body."""
        fr = self.device.frames(q)
        tb = self.tracker_from_base
        t_cart = tb @ fr["cart"]
        t_housing = tb @ fr["source"] @ self.bodies.source_from_housing
        out = {}
        for body, t in ((self.bodies.cart, t_cart), (self.bodies.source, t_housing)):
            p = body.p_body @ t[:3, :3].T + t[:3, 3]
            out.update(zip(body.marker_ids, p, strict=True))
        return out

    # --- frames ----------------------------------------------------------------------------------------------
    def capture_time(self, k: int) -> float:
        return self.t0_s + k / self.rate_hz

    def dropped(self, k: int) -> bool:
        """Whether frame k is lost (its dropout block was drawn lost)."""
        if self.dropout <= 0.0:
            return False
        block = k // self.dropout_burst
        return bool(np.random.default_rng([self.seed, 1, block]).random() < self.dropout)

    def frame(self, k: int) -> TrackerFrame | None:
        """Frame k as the tracker measures it, or None when it is dropped (or k < 0)."""
        if k < 0 or self.dropped(k):
            return None
        t = self.capture_time(k)
        q = self.true_joints(t)
        rng = np.random.default_rng([self.seed, 2, k])
        hidden = set()
        if "cart" not in self.visible_bodies:
            hidden.update(self.bodies.cart.marker_ids)
        orb = q[7]
        if "source" not in self.visible_bodies or any(lo <= orb <= hi for lo, hi in self.occluded_orbital_rad):
            hidden.update(self.bodies.source.marker_ids)
        markers = {}
        for mid, p in self.true_markers(q).items():
            noise = rng.normal(scale=self.noise_mm, size=3) if self.noise_mm > 0 else np.zeros(3)
            lost = rng.random() < self.marker_dropout
            if mid in hidden or lost:
                continue
            markers[mid] = p + noise
        return TrackerFrame(t, k, markers)

    def latest(self, now_s: float) -> TrackerFrame | None:
        """The newest frame delivered by ``now_s`` (captured at or before ``now_s - latency_s``), or None."""
        k = int(np.floor((now_s - self.latency_s - self.t0_s) * self.rate_hz + 1e-9))
        for j in range(k, max(k - _MAX_LOOKBACK_FRAMES, -1), -1):
            f = self.frame(j)
            if f is not None:
                return f
        return None
