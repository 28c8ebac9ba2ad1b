"""Overlay figure: the X-ray in grey with the edges of the registered DRR in colour."""

from __future__ import annotations

import numpy as np

from carmnav.ct import atomic_write
from carmnav.drr import render

__all__ = ["overlay_image", "write_overlay"]


def _grey(img: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(img, [1, 99])
    return np.clip((img - lo) / max(hi - lo, 1e-12), 0, 1)


def overlay_image(xray_log: np.ndarray, drr: np.ndarray, sigma_px: float = 1.5) -> np.ndarray:
    """(rows, cols, 3) uint8: the log X-ray (rows, cols) in grey, Canny edges of ``drr`` (same shape) in green."""
    from skimage.feature import canny

    g = _grey(np.asarray(xray_log, dtype=float))
    d = _grey(np.asarray(drr, dtype=float))
    edges = canny(d, sigma=sigma_px, low_threshold=0.05, high_threshold=0.15)
    rgb = np.repeat(g[..., None], 3, axis=2)
    rgb[edges] = (0.1, 1.0, 0.2)
    return (rgb * 255 + 0.5).astype(np.uint8)


def write_overlay(path, volume, tracker_from_ct: np.ndarray, xray_log: np.ndarray, projector, max_px: int = 512,
                  *, level: int = 0):
    """Render the DRR at ``tracker_from_ct`` and write the overlay PNG (at most ``max_px`` on the long side).

    volume : a :class:`carmnav.drr.DRRVolume` or a :class:`carmnav.ct.Volume` (prepared as :func:`render` does).
    tracker_from_ct : (4, 4), CT to tracker, mm. xray_log : (rows, cols) log X-ray of ``projector``'s detector.
    level : the volume pyramid level of the DRR, rendered as :func:`carmnav.drr.render` renders a level (pixels
        2^level times the overlay's, through the volume pooled to that level) and upsampled bilinearly to the
        overlay's pixels. 0: the full-resolution volume at the overlay's pixels. ``carmnav register`` passes the
        level its finest stage compared with the X-rays, so the overlay shows the model the verdict was judged on
        at a quarter of the rays per level (docs/registration.md, Speed).
    """
    from PIL import Image

    from carmnav.registration._views import block_mean

    f = 1
    while max(projector.size_px) / f > max_px:
        f *= 2
    level = int(level)
    while level > 0 and min(projector.size_px) // f < 2 ** level * 16:  # too few DRR pixels to be worth it
        level -= 1
    g = 2 ** level
    rows, cols = (s // (f * g) * (f * g) for s in projector.size_px)
    img = block_mean(np.asarray(xray_log, dtype=float)[:rows, :cols], f)
    from dataclasses import replace

    proj = replace(projector, size_px=(rows, cols)).downsampled(f)
    drr = render(volume, tracker_from_ct, proj, method="fast", level=level)
    if g > 1:
        from scipy.ndimage import zoom

        # grid_mode: a coarse pixel covers g x g overlay pixels (render's pyramid), so the edges line up
        drr = zoom(drr, g, order=1, grid_mode=True, mode="nearest")
    rgb = overlay_image(img, drr)
    # compress_level 1: about 5x faster to write than the default 6, for a file about 10 % larger
    return atomic_write(path, lambda p: Image.fromarray(rgb).save(p, format="PNG", compress_level=1), suffix=".png")
