"""The two images the experiment compares, and their similarity.

- :func:`take_xray`: the X-ray the C-arm takes where it TRULY is: forward kinematics of the true joints, the CT at
  its TRUE pose, the physical model of :mod:`carmnav.xray` (polychromatic spectrum, scatter and grid, CsI detector,
  quantum and electronic noise). Its log image ``-log(I / I_flat)`` is compared.
- :func:`floating_image`: the image the plan promised: the DRR (:func:`carmnav.drr.render`, line integrals) of the
  CT at the REGISTERED pose, seen from the PLANNED source pose.
- :func:`image_cc`: Pearson's correlation coefficient of the two log-domain images over every detector pixel.

The two share neither the forward model (physics against line integrals) nor the CT pose (truth against the
registration), so even a perfectly placed C-arm gives CC < 1.
"""

from __future__ import annotations

import numpy as np

from carmnav.errors import InputError

__all__ = ["take_xray", "floating_image", "image_cc"]


def take_xray(room, q_true, *, tracker_from_base=None, seed: int = 0) -> np.ndarray:
    """The log image (rows, cols) float32 of one physical exposure at the true joints q_true (8,) (mm, rad), the
    base frame 0 at ``tracker_from_base`` (default the room's); ``seed`` the quantum noise."""
    from carmnav.xray import simulate_xray_physics

    proj = room.projector(room.tracker_from_source(q_true, tracker_from_base))
    return np.asarray(simulate_xray_physics(room.materials, room.tracker_from_ct, proj, room.physics, rng=seed).log)


def xray_at_source(room, tracker_from_source, *, seed: int = 0) -> np.ndarray:
    """As :func:`take_xray` for a source pose (4, 4) given directly (the tracker frame)."""
    from carmnav.xray import simulate_xray_physics

    proj = room.projector(tracker_from_source)
    return np.asarray(simulate_xray_physics(room.materials, room.tracker_from_ct, proj, room.physics, rng=seed).log)


def floating_image(room, tracker_from_ct_registered, tracker_from_source_planned) -> np.ndarray:
    """The DRR (rows, cols) float32 of the CT at the registered pose (4, 4) from the planned source pose (4, 4)."""
    from carmnav.drr import render

    return render(room.phantom.volume, np.asarray(tracker_from_ct_registered, float),
                  room.projector(tracker_from_source_planned))


def image_cc(a, b) -> float:
    """Pearson's correlation coefficient of two images of one shape over all their pixels (1: equal up to an
    affine change of grey levels). A constant image has no correlation: InputError."""
    x, y = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if x.shape != y.shape:
        raise InputError(f"images to compare must have one shape, got {np.shape(a)} and {np.shape(b)}")
    x, y = x - x.mean(), y - y.mean()
    den = np.sqrt((x @ x) * (y @ y))
    if not den > 0:
        raise InputError("an image to compare is constant: its correlation coefficient is undefined")
    return float((x @ y) / den)
