"""Where the cart starts: near the nominal spot (wheeled in, settings 1 and 2) or anywhere in the tracking volume
(setting 3). Base joints (base_x, base_y mm, base_yaw rad) relative to the room's base frame 0; the arm starts at
the device's home pose. Starts whose pose is closer than :data:`START_CLEARANCE_MM` to the table or the skin are
drawn again (seeded, so a seed always gives the same start)."""

from __future__ import annotations

import numpy as np

__all__ = ["near_start", "anywhere_start", "NEAR_SIGMA_MM", "NEAR_SIGMA_DEG", "TRACKING_BOX_MM",
           "TRACKING_YAW_DEG", "START_CLEARANCE_MM"]

NEAR_SIGMA_MM = 50.0
"""Spread (1 sd per axis) of where the cart is wheeled in around the nominal spot."""
NEAR_SIGMA_DEG = 3.0
"""Spread (1 sd) of its heading."""
TRACKING_BOX_MM = ((-900.0, 300.0), (-800.0, 800.0))
"""The cart positions the tracker sees (base_x, base_y ranges, mm, base frame 0: +x towards the table)."""
TRACKING_YAW_DEG = (-25.0, 25.0)
"""Headings of a cart anywhere in the tracking volume (deg)."""
START_CLEARANCE_MM = 20.0
"""A start closer than this to an obstacle is drawn again."""


def _draw(room, rng, sample) -> np.ndarray:
    from carmnav.motion import pose_clearance

    dev = room.device
    for _ in range(200):
        q = dev.home.copy()
        q[:3] = sample(rng)
        q = np.clip(q, dev.lower, dev.upper)
        if pose_clearance(dev, q, room.environment()).distance_mm >= START_CLEARANCE_MM:
            return q
    raise RuntimeError("no clear cart start in 200 draws: the room leaves the cart no space")


def near_start(room, seed: int) -> np.ndarray:
    """(8,) a start near the nominal cart spot (:data:`NEAR_SIGMA_MM`, :data:`NEAR_SIGMA_DEG`), arm at home."""
    s = np.array([NEAR_SIGMA_MM, NEAR_SIGMA_MM, np.radians(NEAR_SIGMA_DEG)])
    return _draw(room, np.random.default_rng([seed, 1]), lambda r: r.normal(0.0, s))


def anywhere_start(room, seed: int) -> np.ndarray:
    """(8,) a start uniform in the tracking volume (:data:`TRACKING_BOX_MM`, :data:`TRACKING_YAW_DEG`)."""
    (x0, x1), (y0, y1) = TRACKING_BOX_MM
    lo = np.array([x0, y0, np.radians(TRACKING_YAW_DEG[0])])
    hi = np.array([x1, y1, np.radians(TRACKING_YAW_DEG[1])])
    return _draw(room, np.random.default_rng([seed, 2]), lambda r: r.uniform(lo, hi))
