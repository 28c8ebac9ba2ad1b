"""X-ray views for registration: input checks, the ROI crop and the image pyramid.

A view is a log-converted X-ray (line integrals, (rows, cols)) with its posed :class:`Projector` and an optional
boolean mask (False: collimated or overlaid pixels to ignore). Registration crops each view to the window where
the target region projects (plus a margin) and block-averages it into pyramid levels; the projector of a level is
``crop.downsampled(2**level)``, whose pixel centres are exactly the centres of the averaged blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from carmnav.errors import GeometryError, InputError
from carmnav.geometry import Projector

__all__ = ["View", "as_views", "crop_view", "block_mean", "quantisation"]


@dataclass(frozen=True, eq=False)
class View:
    """image : (rows, cols) float64 line integrals (log-converted); projector posed in the tracker frame;
    mask : (rows, cols) bool, True where pixels count."""

    image: np.ndarray
    projector: Projector
    mask: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape


def _one_view(x, k: int) -> View:
    mask = None
    if hasattr(x, "projector") and hasattr(x, "image"):  # carmnav.io.XRay (or a View)
        proj = x.projector
        img = x.line_integral() if hasattr(x, "line_integral") else x.image
        mask = getattr(x, "mask", None)
    elif isinstance(x, tuple | list) and len(x) in (2, 3):
        img, proj = x[0], x[1]
        mask = x[2] if len(x) == 3 else None
    else:
        raise InputError(f"X-ray {k}: give a carmnav.io.XRay or a tuple (image, projector[, mask]), "
                         f"got {type(x).__name__}")
    if not isinstance(proj, Projector):
        raise InputError(f"X-ray {k}: the geometry must be a carmnav.geometry.Projector, got {type(proj).__name__}")
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 2:
        raise InputError(f"X-ray {k}: the image must be 2D (rows, cols), got shape {img.shape}")
    if img.shape != proj.size_px:
        raise GeometryError(f"X-ray {k}: the image is {img.shape[0]}x{img.shape[1]} pixels but its geometry says "
                            f"{proj.size_px[0]}x{proj.size_px[1]} (size_px); make them agree")
    bad = ~np.isfinite(img)
    if bad.any():
        raise InputError(f"X-ray {k}: {int(bad.sum())} pixels are NaN or infinite; replace them or mask them out "
                         "(set them to a finite value and pass a mask that is False there)")
    if mask is None:
        mask = np.ones(img.shape, dtype=bool)
    else:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != img.shape:
            raise InputError(f"X-ray {k}: mask shape {mask.shape} does not match the image shape {img.shape}")
        if not mask.any():
            raise InputError(f"X-ray {k}: the mask excludes every pixel")
    vals = img[mask]
    if np.ptp(vals) <= 1e-9 * max(1.0, float(np.abs(vals).max())):
        raise InputError(f"X-ray {k}: the image is constant ({vals[0]:g}) where it counts; nothing to register "
                         "(check the file: an unexposed or saturated image?)")
    return View(img, proj, mask)


def as_views(xrays) -> list[View]:
    """Views from one X-ray or a sequence of them (carmnav.io.XRay, or (image, projector[, mask]) tuples)."""
    if hasattr(xrays, "projector") or (isinstance(xrays, tuple) and len(xrays) in (2, 3)
                                       and isinstance(xrays[1], Projector)):
        xrays = [xrays]
    xrays = list(xrays)
    if not xrays:
        raise InputError("registration needs at least one X-ray")
    return [_one_view(x, k) for k, x in enumerate(xrays)]


def block_mean(a: np.ndarray, f: int) -> np.ndarray:
    """Mean over f x f blocks of (rows, cols) (rows and cols multiples of f)."""
    if f == 1:
        return a
    r, c = a.shape
    return a.reshape(r // f, f, c // f, f).mean(axis=(1, 3))


def crop_view(view: View, p_tracker: np.ndarray, margin_mm: float, multiple: int) -> View:
    """The view cropped to the box around the projections of ``p_tracker`` (N, 3) plus ``margin_mm`` (at the
    detector), with origin and size multiples of ``multiple`` (so pyramid levels nest). Raises GeometryError when
    the points do not project onto the detector."""
    proj = view.projector
    uv = proj.project(p_tracker)
    ok = np.all(np.isfinite(uv), axis=1)
    rows, cols = proj.size_px
    if not ok.any():
        raise GeometryError("the target region lies behind the X-ray source at the initial pose; check "
                            "tracker_from_source and the initial tracker_from_ct")
    uv = uv[ok]
    m_u = margin_mm / proj.pixel_spacing_mm[1]
    m_v = margin_mm / proj.pixel_spacing_mm[0]
    u0, u1 = uv[:, 0].min() - m_u, uv[:, 0].max() + m_u
    v0, v1 = uv[:, 1].min() - m_v, uv[:, 1].max() + m_v
    u0, v0 = max(0, int(np.floor(u0))), max(0, int(np.floor(v0)))
    u1, v1 = min(cols, int(np.ceil(u1)) + 1), min(rows, int(np.ceil(v1)) + 1)
    if u1 - u0 < 2 * multiple or v1 - v0 < 2 * multiple:
        raise GeometryError(
            f"the target region projects outside the detector ({rows}x{cols} px) at the initial pose: the "
            "detector sees none of it; check the X-ray geometry (tracker_from_source) and the initial pose")
    u0 -= u0 % multiple
    v0 -= v0 % multiple
    w = (u1 - u0) // multiple * multiple
    h = (v1 - v0) // multiple * multiple
    cu, cv = proj.principal_point_px
    sub = replace(proj, size_px=(h, w), principal_point_px=(cu - u0, cv - v0))
    return View(view.image[v0:v0 + h, u0:u0 + w], sub, view.mask[v0:v0 + h, u0:u0 + w])


def view_level(view: View, level: int) -> View:
    """Pyramid level of a cropped view: block means of 2^level pixels (mask: blocks fully inside)."""
    f = 2 ** int(level)
    if f == 1:
        return view
    img = block_mean(view.image, f)
    mask = block_mean(view.mask.astype(np.float64), f) > 0.999
    return View(img, view.projector.downsampled(f), mask)


def quantisation(view: View) -> dict:
    """How coarsely ``view``'s image is quantised against its pixel noise, over its mask.

    levels : number of distinct values; step : the median gap between neighbouring distinct values (one grey
    level); noise : the pixel noise std, 1.4826 * MAD of the row-wise second difference / sqrt(6) (robust to edges;
    exact for white noise); undithered : ``noise < step``: the noise does not dither the quantisation, so the
    quantisation error is a deterministic, image-correlated error (an 8-bit PNG of a noise-free DRR), which no
    noise model of the residual describes."""
    x = np.asarray(view.image, dtype=np.float64)
    m = np.asarray(view.mask, dtype=bool)
    u = np.unique(x[m])
    step = float(np.median(np.diff(u))) if len(u) > 1 else 0.0
    ok = m[:, 2:] & m[:, 1:-1] & m[:, :-2]
    d2 = (x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2])[ok]
    noise = float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0)) if d2.size else 0.0
    return {"levels": int(len(u)), "step": step, "noise": noise, "undithered": bool(noise < step)}
