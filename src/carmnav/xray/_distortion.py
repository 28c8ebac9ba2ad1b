"""Image-intensifier distortion and its correction calibrated from a dot-grid image.

Distortion model (what :func:`distort_image` simulates), in detector coordinates relative to the principal point
(mm), with ``r = |p| / radius_mm``:

    p_observed = p (1 + k1 r^2 + k2 r^4) + twist r^2 J p + shift_mm,     J = [[0, -1], [1, 0]]

the pincushion of the curved input screen (k1, k2 > 0 push points outwards, more at the rim) and the
S-distortion of the Earth's (or any stray) magnetic field acting on the electrons, a rotation that grows with the
radius (twist, rad at r = 1) plus a shift.

Correction (what :func:`calibrate_dot_grid` fits, not the same functional form): two bivariate polynomials of
degree ``degree`` (default 5, 21 terms per coordinate) in the normalised coordinates, one mapping observed to
ideal positions (to correct measured points) and one ideal to observed (to dewarp an image by resampling), fitted
by linear least squares to the dots of a grid of known pitch: detect the dots (threshold, connected components,
intensity-weighted centroids), match them to the grid from the centre outwards (the fit so far predicts where the
next ring of dots lies), fit, report residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import Projector

__all__ = ["DistortionCorrection", "IIDistortion", "calibrate_dot_grid", "detect_dots", "dewarp_image",
           "distort_image", "dot_grid_mass", "read_correction", "write_correction"]


@dataclass(frozen=True)
class IIDistortion:
    """Pincushion and S-distortion of an image intensifier (see the module docstring).

    k1, k2 : radial coefficients (dimensionless). twist_rad : rotation at r = 1. shift_mm : (2,) (x, y) shift on
    the detector, mm. radius_mm : the normalising radius (the input field's radius), mm.
    """

    k1: float = 0.04
    k2: float = 0.01
    twist_rad: float = 0.01
    shift_mm: tuple[float, float] = (0.3, -0.2)
    radius_mm: float = 150.0

    def distort(self, p_mm) -> np.ndarray:
        """Observed positions (N, 2) mm of ideal detector points ``p_mm`` (N, 2) (x along u, y along v)."""
        p = np.asarray(p_mm, dtype=float)
        r2 = np.sum(p**2, axis=-1, keepdims=True) / self.radius_mm**2
        radial = p * (1.0 + self.k1 * r2 + self.k2 * r2**2)
        twist = self.twist_rad * r2 * np.stack([-p[..., 1], p[..., 0]], axis=-1)
        return radial + twist + np.asarray(self.shift_mm, dtype=float)

    def undistort(self, q_mm, iterations: int = 30) -> np.ndarray:
        """Ideal positions of observed points ``q_mm`` (N, 2) mm (fixed-point iteration of :meth:`distort`)."""
        q = np.asarray(q_mm, dtype=float)
        p = q - np.asarray(self.shift_mm, dtype=float)
        for _ in range(iterations):
            p = p + (q - self.distort(p))
        return p


def _pixel_mm(projector: Projector):
    """(rows, cols, 2) detector positions (x, y) mm of every pixel centre, relative to the principal point."""
    rows, cols = projector.size_px
    cu, cv = projector.principal_point_px
    sr, sc = projector.pixel_spacing_mm
    vv, uu = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([(uu - cu) * sc, (vv - cv) * sr], axis=-1)


def _mm_to_pixel(projector: Projector, p_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v, u) fractional pixel coordinates of detector points (..., 2) mm."""
    cu, cv = projector.principal_point_px
    sr, sc = projector.pixel_spacing_mm
    return p_mm[..., 1] / sr + cv, p_mm[..., 0] / sc + cu


def distort_image(image, projector: Projector, distortion: IIDistortion, *, fill: float = 0.0) -> np.ndarray:
    """The image an intensifier with ``distortion`` shows of the ideal ``image`` (rows, cols): each observed
    pixel samples the ideal image (bilinear) at its undistorted position."""
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, dtype=float)
    ideal = distortion.undistort(_pixel_mm(projector).reshape(-1, 2)).reshape(img.shape + (2,))
    v, u = _mm_to_pixel(projector, ideal)
    return map_coordinates(img, [v, u], order=1, mode="constant", cval=fill).astype(np.float32)


def dot_grid_mass(projector: Projector, *, pitch_mm: float = 10.0, dot_diameter_mm: float = 2.0,
                  thickness_g_per_cm2: float = 1.6, field_radius_mm: float | None = None,
                  supersample: int = 4) -> np.ndarray:
    """Mass per area (g/cm^2) of a calibration plate of round dots (e.g. 2 mm steel beads, 1.6 g/cm^2 through
    their centre, flattened to discs) on a square grid of ``pitch_mm`` centred on the principal point, lying on the
    detector (no magnification). Discs are area-weighted over ``supersample`` x ``supersample`` sub-pixels."""
    rows, cols = projector.size_px
    sr, sc = projector.pixel_spacing_mm
    cu, cv = projector.principal_point_px
    s = int(supersample)
    v = ((np.arange(rows * s) + 0.5) / s - 0.5 - cv) * sr
    u = ((np.arange(cols * s) + 0.5) / s - 0.5 - cu) * sc
    dx = u - np.round(u / pitch_mm) * pitch_mm
    dy = v - np.round(v / pitch_mm) * pitch_mm
    inside = dx[None, :] ** 2 + dy[:, None] ** 2 <= (dot_diameter_mm / 2) ** 2
    if field_radius_mm is not None:
        inside &= u[None, :] ** 2 + v[:, None] ** 2 <= field_radius_mm**2
    frac = inside.reshape(rows, s, cols, s).mean(axis=(1, 3))
    return frac * float(thickness_g_per_cm2)


def detect_dots(image, projector: Projector, *, min_area_px: int = 1, threshold: float | None = None) -> np.ndarray:
    """Centroids (N, 2) detector mm (x, y, relative to the principal point) of the bright blobs of ``image``
    (e.g. the log image of a dot grid: dots attenuate, so they are bright). Threshold: a quarter of the way from
    the median (the background) to the 99.99th percentile (the dots' peaks), and at least 6 robust sigmas of the
    background above it, unless given; weights: the values above the background."""
    from scipy import ndimage

    img = np.asarray(image, dtype=float)
    bg = float(np.median(img))
    hi = float(np.percentile(img, 99.99))
    noise = 1.4826 * float(np.median(np.abs(img - bg)))  # robust background sigma
    thr = max(bg + 0.25 * (hi - bg), bg + 6.0 * noise) if threshold is None else float(threshold)
    lab, n = ndimage.label(img > thr)
    if n == 0:
        return np.zeros((0, 2))
    idx = np.arange(1, n + 1)
    area = ndimage.sum_labels(np.ones_like(img), lab, idx)
    com = np.array(ndimage.center_of_mass(np.maximum(img - bg, 0.0), lab, idx))  # (n, 2) as (v, u)
    com = com[area >= min_area_px]  # dots cut by the field's edge stay in, biased: they show in the residual
    cu, cv = projector.principal_point_px
    sr, sc = projector.pixel_spacing_mm
    return np.column_stack([(com[:, 1] - cu) * sc, (com[:, 0] - cv) * sr])


def _terms(p: np.ndarray, degree: int) -> np.ndarray:
    """Bivariate monomials x^i y^j, i + j <= degree, of normalised points (N, 2): (N, n_terms)."""
    x, y = p[:, 0], p[:, 1]
    return np.stack([x**i * y**(d - i) for d in range(degree + 1) for i in range(d + 1)], axis=1)


def _n_terms(degree: int) -> int:
    return (degree + 1) * (degree + 2) // 2


@dataclass(frozen=True, eq=False)
class DistortionCorrection:
    """A fitted intensifier correction. to_ideal, to_observed : (n_terms, 2) polynomial coefficients on
    coordinates divided by ``scale_mm``. residual_mm : RMS distance (mm) between the corrected dot centroids and
    their grid positions. n_dots : dots used. degree : polynomial degree."""

    to_ideal: np.ndarray
    to_observed: np.ndarray
    scale_mm: float
    degree: int
    residual_mm: float
    max_residual_mm: float
    n_dots: int

    def correct(self, q_mm) -> np.ndarray:
        """Ideal detector positions (N, 2) mm of observed ones."""
        q = np.atleast_2d(np.asarray(q_mm, dtype=float)) / self.scale_mm
        return _terms(q, self.degree) @ self.to_ideal * self.scale_mm

    def distort(self, p_mm) -> np.ndarray:
        """Observed detector positions (N, 2) mm of ideal ones (the fitted forward map)."""
        p = np.atleast_2d(np.asarray(p_mm, dtype=float)) / self.scale_mm
        return _terms(p, self.degree) @ self.to_observed * self.scale_mm


def _fit(src: np.ndarray, dst: np.ndarray, degree: int, scale: float) -> np.ndarray:
    a = _terms(src / scale, degree)
    coef, *_ = np.linalg.lstsq(a, dst / scale, rcond=None)
    return coef


def calibrate_dot_grid(image, projector: Projector, *, pitch_mm: float = 10.0, degree: int = 5,
                       min_dots: int | None = None, **detect_options) -> DistortionCorrection:
    """Fit the correction of an intensifier from its image of a dot grid of ``pitch_mm`` centred on the principal
    point (the log image of :func:`dot_grid_mass` through the physics model, or a real grid image).

    Matching grows from the centre: the dot nearest the principal point is grid node (0, 0); the nodes within a
    radius are matched to the nearest detected dot (within 0.4 pitch) of their predicted position, a polynomial of
    the degree the matched dots support is fitted, and the radius grows until every node is tried.
    Raises InputError when fewer than ``min_dots`` (default: twice the polynomial's terms) dots match.
    """
    degree = int(degree)
    if degree < 1 or degree > 9:
        raise InputError(f"distortion polynomial degree must be 1-9, got {degree}")
    pitch = float(pitch_mm)
    if not (np.isfinite(pitch) and pitch > 0):
        raise InputError(f"dot grid pitch must be positive, got {pitch_mm}")
    need = 2 * _n_terms(degree) if min_dots is None else int(min_dots)
    dots = detect_dots(image, projector, **detect_options)
    if len(dots) < need:
        raise InputError(f"the grid image has {len(dots)} dots; fitting a degree-{degree} distortion needs at "
                         f"least {need} (a denser or larger grid, or a lower degree)")
    ext = np.abs(dots).max()
    scale = float(ext)
    n = int(np.ceil(ext / pitch)) + 1
    gi, gj = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    nodes = np.column_stack([gi.ravel(), gj.ravel()]).astype(float) * pitch
    order = np.argsort(np.hypot(nodes[:, 0], nodes[:, 1]))
    nodes = nodes[order]
    from scipy.spatial import cKDTree

    tree = cKDTree(dots)
    centre = dots[np.argmin(np.hypot(dots[:, 0], dots[:, 1]))]
    matched = np.full(len(nodes), -1)
    radius = 2.5 * pitch
    fwd = None
    while True:
        cand = np.nonzero(np.hypot(nodes[:, 0], nodes[:, 1]) <= radius)[0]
        if fwd is None:
            pred = nodes[cand] + centre  # near the centre: a shift only
        else:
            pred = _terms(nodes[cand] / scale, fwd[1]) @ fwd[0] * scale
        d, k = tree.query(pred, distance_upper_bound=0.4 * pitch)
        ok = np.nonzero(np.isfinite(d))[0]
        ok = ok[np.argsort(d[ok], kind="stable")]
        _, first = np.unique(k[ok], return_index=True)  # one node per dot: the best predicted one
        ok = ok[first]
        matched[:] = -1
        matched[cand[ok]] = k[ok]
        sel = matched >= 0
        m = int(sel.sum())
        deg = max(1, min(degree, int((np.sqrt(8 * m / 2 + 1) - 3) // 2)))  # at least 2 dots per term
        fwd = (_fit(nodes[sel], dots[matched[sel]], deg, scale), deg)
        if radius > np.hypot(*np.abs(nodes).max(axis=0)):
            break
        radius += pitch
    sel = matched >= 0
    if int(sel.sum()) < need:
        raise InputError(f"only {int(sel.sum())} grid dots could be matched to the {pitch:g} mm grid; a "
                         f"degree-{degree} fit needs {need} (check the pitch and that the grid is centred on the "
                         "principal point)")
    if int(sel.sum()) < 0.5 * len(dots):
        raise InputError(f"only {int(sel.sum())} of the {len(dots)} detected dots lie on a {pitch:g} mm grid; check "
                         "the pitch")
    obs, ideal = dots[matched[sel]], nodes[sel]
    to_ideal = _fit(obs, ideal, degree, scale)
    to_obs = _fit(ideal, obs, degree, scale)
    res = np.hypot(*(_terms(obs / scale, degree) @ to_ideal * scale - ideal).T)
    return DistortionCorrection(to_ideal, to_obs, scale, degree, float(np.sqrt(np.mean(res**2))),
                                float(res.max()), len(obs))


def dewarp_image(image, projector: Projector, correction: DistortionCorrection, *, fill: float = 0.0) -> np.ndarray:
    """The distortion-corrected image: each ideal pixel samples the observed ``image`` (bilinear) where the
    fitted forward map puts it."""
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, dtype=float)
    obs = correction.distort(_pixel_mm(projector).reshape(-1, 2)).reshape(img.shape + (2,))
    v, u = _mm_to_pixel(projector, obs)
    return map_coordinates(img, [v, u], order=1, mode="constant", cval=fill).astype(np.float32)


def write_correction(path, correction: DistortionCorrection):
    """Write a correction as JSON (version 1; coefficients on coordinates divided by ``scale_mm``, mm)."""
    from carmnav.io import write_json

    return write_json(path, {"kind": "ii_distortion_correction", "degree": correction.degree,
                             "scale_mm": correction.scale_mm, "to_ideal": correction.to_ideal,
                             "to_observed": correction.to_observed, "residual_mm": correction.residual_mm,
                             "max_residual_mm": correction.max_residual_mm, "n_dots": correction.n_dots})


def read_correction(path) -> DistortionCorrection:
    """Read a correction written by :func:`write_correction`."""
    from carmnav.errors import FormatError
    from carmnav.io import read_json

    d = read_json(path, "distortion correction")
    if d.get("kind") != "ii_distortion_correction":
        raise FormatError(f"{path}: not an image-intensifier distortion correction (kind {d.get('kind')!r})")
    try:
        deg = int(d["degree"])
        a, b = np.asarray(d["to_ideal"], dtype=float), np.asarray(d["to_observed"], dtype=float)
        if a.shape != (_n_terms(deg), 2) or b.shape != a.shape:
            raise ValueError(f"coefficients of shape {a.shape}, {b.shape} for degree {deg}")
        return DistortionCorrection(a, b, float(d["scale_mm"]), deg, float(d["residual_mm"]),
                                    float(d["max_residual_mm"]), int(d["n_dots"]))
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(f"{path}: malformed distortion correction ({e})") from None
