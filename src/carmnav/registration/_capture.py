"""Wider capture range: candidate starts from a search of the target's image over shifts and in-plane turns.

A registration from a start 20-30 mm / 15 deg off often ends in a wrong optimum: one vertebra off along the spine
(the vertebrae look alike) or turned. Local descent cannot leave such an optimum, a random restart rarely lands
in the right basin. This module searches the whole detector instead: the DRR of the target region (its box
projected at a pose) is a template; its normalised cross-correlation (NCC) with each X-ray at every pixel shift
is one FFT; the shifts of all views are joined into 3-D translations of the target (a lattice of translations
scored by the sum of the views' NCC at the pixel shifts they project to; one view: the lattice lies in the plane
through the target perpendicular to the beam, since depth does not show as a shift) and repeated for a few turns
about the first view's beam through the target. The best local maxima, distinct in translation, are the candidate
starts; :func:`carmnav.registration.register` runs the pipeline from them when its first run fails its verdict
and keeps the best by similarity.
"""

from __future__ import annotations

import numpy as np

from carmnav.drr import DRRVolume, render
from carmnav.geometry import apply
from carmnav.registration._pose import perturb
from carmnav.registration._views import block_mean

__all__ = ["TURNS_RAD", "ncc_map", "start_candidates"]

TURNS_RAD = (-0.21, -0.105, 0.0, 0.105, 0.21)
"""The turns about the first view's beam searched by default, rad (-12, -6, 0, 6, 12 deg: the starts of the
capture range are within 15 deg; one step, 6 deg, is well inside a local descent's reach)."""


def _box_sum(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Sums of ``a`` over every h x w window that fits (valid positions), from the summed-area table."""
    c = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    c[1:, 1:] = np.cumsum(np.cumsum(a, 0), 1)
    return c[h:, w:] - c[:-h, w:] - c[h:, :-w] + c[:-h, :-w]


def ncc_map(image: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation of ``template`` (h, w) with ``image`` (H, W) at every position where it fits:
    (H - h + 1, W - w + 1), element [y, x] for the template's corner at image pixel (x, y). Values in [-1, 1]; 0
    where the image window or the template is flat. (Lewis 1995: one FFT correlation, window sums from
    summed-area tables.)"""
    from scipy.signal import fftconvolve

    x = np.asarray(image, dtype=np.float64)
    t = np.asarray(template, dtype=np.float64)
    h, w = t.shape
    if h > x.shape[0] or w > x.shape[1] or h < 2 or w < 2:
        raise ValueError(f"template {t.shape} must be at least 2 x 2 and fit in the image {x.shape}")
    t = t - t.mean()
    t_norm = np.sqrt((t * t).sum())
    num = fftconvolve(x, t[::-1, ::-1], mode="valid")
    s1 = _box_sum(x, h, w)
    var = np.maximum(_box_sum(x * x, h, w) - s1 * s1 / (h * w), 0.0)
    den = np.sqrt(var) * t_norm
    floor = 1e-9 * max(float(den.max()), 1e-300)
    return np.where(den > floor, num / np.maximum(den, floor), 0.0)


def _view_map(dv: DRRVolume, image: np.ndarray, projector, pose: np.ndarray, box_ct: np.ndarray, level: int):
    """(projector at the level, NCC map of the target's DRR window against the image, the window's corner (u, v)
    in pixels of the level) or None when the target's window does not lie on the detector."""
    f = 2 ** level
    drr = render(dv, pose, projector, level=level)
    a = np.asarray(image, dtype=np.float64)
    x = block_mean(a[: a.shape[0] // f * f, : a.shape[1] // f * f], f)[: drr.shape[0], : drr.shape[1]]
    p = projector.downsampled(f)
    uv = p.project(apply(pose, box_ct))
    if not np.all(np.isfinite(uv)):
        return None
    lo = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 2, 0)
    hi = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 2, [drr.shape[1], drr.shape[0]])
    if np.any(hi - lo < 4) or np.any(hi - lo >= [x.shape[1], x.shape[0]]):
        return None
    window = drr[lo[1]:hi[1], lo[0]:hi[0]]
    if not np.ptp(window) > 0:
        return None
    return p, ncc_map(x, window), lo.astype(float)


def _lattice(views, step: float, max_mm: float) -> tuple[np.ndarray, tuple]:
    """Translations (N, 3), mm, on a lattice of ``step`` within +-max_mm per axis: 3-D for two or more views; in the
    plane perpendicular to the first view's beam for one. Returns (shifts, lattice shape)."""
    n = int(np.ceil(max_mm / step))
    ax = np.arange(-n, n + 1) * step
    if len(views) == 1:
        b = views[0][1].beam_direction
        e1 = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(b, e1)
        g = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
        return g[:, :1] * e1 + g[:, 1:] * e2, (len(ax), len(ax))
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    return g, (len(ax),) * 3


def _scores(maps, centre: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Sum over views of the NCC at the pixel shift that each translation of the target projects to (bilinear;
    -1 off the map)."""
    from scipy.ndimage import map_coordinates

    score = np.zeros(len(shifts))
    for p, m, corner in maps:
        q = corner + p.project(centre + shifts) - p.project(centre[None])[0]
        score += map_coordinates(m, [q[:, 1], q[:, 0]], order=1, mode="constant", cval=-1.0)
    return score


def start_candidates(dv: DRRVolume, views, pose: np.ndarray, box_ct: np.ndarray, *, n: int = 3, level: int = 1,
                     max_translation_mm: float = 60.0, turns_rad=TURNS_RAD,
                     min_separation_mm: float = 10.0) -> list[tuple[np.ndarray, float]]:
    """Up to ``n`` candidate starts (tracker_from_ct (4, 4), score) for a registration of ``dv`` to ``views`` from
    ``pose``, best first.

    dv : the prepared volume registration renders. views : [(log image (rows, cols), Projector)], full detectors.
    pose : tracker_from_ct (4, 4) about which to search. box_ct : (M, 3) points of the target region in the CT
        frame, mm (its box corners): the DRR window that is the template, and the centre the lattice moves.
    level : pyramid level of the images searched (1: half resolution). max_translation_mm : the lattice's half
        width per axis, mm; its step is one pixel of the level at the target. turns_rad : turns about the first
        view's beam through the target centre, rad (each renders the template anew in every view).
    min_separation_mm : candidates closer than this in translation (tracker frame) to a better one are dropped.
    The score is the sum of the views' NCC (in [-V, V]); it ranks, it does not judge: the registration from each
    start, and its verdict, decide."""
    from scipy.ndimage import maximum_filter

    box_ct = np.asarray(box_ct, dtype=np.float64)
    centre_ct = box_ct.mean(axis=0)
    beam0 = views[0][1].beam_direction
    c = apply(pose, centre_ct[None])[0]
    found = []
    for turn in turns_rad or (0.0,):
        pose_t = perturb(pose, np.r_[float(turn) * beam0, 0.0, 0.0, 0.0], c)  # turned about the target centre
        maps = [_view_map(dv, img, proj, pose_t, box_ct, level) for img, proj in views]
        if any(m is None for m in maps):
            continue
        step = min(float(np.max(p.pixel_spacing_mm)) / float(p.magnification_at(c)[0]) for p, _, _ in maps)
        shifts, shape = _lattice(views, step, max_translation_mm)
        score = _scores(maps, c, shifts).reshape(shape)
        peak = score == maximum_filter(score, size=5, mode="constant", cval=-np.inf)
        found += [(float(score.flat[i]), shifts[i], float(turn)) for i in np.flatnonzero(peak.ravel())]
    found.sort(key=lambda f: -f[0])
    out: list[tuple[np.ndarray, float]] = []
    kept: list[np.ndarray] = []
    for score_i, shift, turn in found:
        if all(np.linalg.norm(shift - k) >= min_separation_mm for k in kept):
            kept.append(shift)
            out.append((perturb(pose, np.r_[turn * beam0, shift], c), score_i))
            if len(out) == n:
                break
    return out
