"""Projective geometry of the C-arm imager.

Source frame: origin at the focal spot, +z along the central beam towards the detector, +x along detector
columns (increasing u), +y along detector rows (increasing v). The detector plane is ``z = sdd_mm``.

Pixel convention: pixel (u, v) is column u, row v of the image array ``image[v, u]``; pixel centres sit at
integer (u, v); (0, 0) is the centre of the first pixel in memory. The pixel centre (u, v) lies at source-frame
point ``((u - cu) * col_spacing, (v - cv) * row_spacing, sdd)`` with principal point (cu, cv) (default: the
detector centre, ``((cols - 1) / 2, (rows - 1) / 2)``). A point on the central beam therefore projects onto the
principal point.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from carmnav.errors import GeometryError
from carmnav.geometry._transforms import apply, check_rigid, invert

__all__ = ["Projector", "MAX_DETECTOR_PIXELS"]

MAX_DETECTOR_PIXELS = 8192 * 8192


def _floats(value, what: str, n: int | None):
    """``float(value)`` (n None) or a tuple of n floats, with a :class:`GeometryError` when it is neither."""
    try:
        if n is None:
            return float(value)
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        want = "a number" if n is None else f"{n} numbers"
        raise GeometryError(f"{what} must be {want}, got {value!r}") from None
    if len(out) != n:
        raise GeometryError(f"{what} must be {n} numbers, got {value!r}")
    return out


@dataclass(frozen=True)
class Projector:
    """A pinhole X-ray imager posed in the tracker frame.

    sdd_mm : source-to-detector distance, mm (> 0).
    size_px : (rows, cols).
    pixel_spacing_mm : (row spacing, column spacing), mm.
    principal_point_px : (u, v), pixels; None means the detector centre.
    tracker_from_source : 4x4 rigid pose of the source.
    """

    sdd_mm: float
    size_px: tuple[int, int]
    pixel_spacing_mm: tuple[float, float]
    principal_point_px: tuple[float, float] | None = None
    tracker_from_source: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        sdd = _floats(self.sdd_mm, "source-to-detector distance", None)
        if not np.isfinite(sdd) or sdd <= 0:
            raise GeometryError(f"source-to-detector distance must be a positive number of mm, got {self.sdd_mm}")
        try:
            rows, cols = (int(s) for s in self.size_px)
            integral = all(float(s) == int(s) for s in self.size_px)
        except (TypeError, ValueError, OverflowError):
            raise GeometryError(f"detector size must be (rows, cols), got {self.size_px}") from None
        if not integral:
            raise GeometryError(f"detector size must be whole numbers of pixels (rows, cols), got {self.size_px}")
        if rows < 1 or cols < 1:
            raise GeometryError(f"detector size must be at least 1x1 pixels, got {rows}x{cols}")
        if rows * cols > MAX_DETECTOR_PIXELS:
            raise GeometryError(
                f"detector of {rows}x{cols} pixels is larger than the {MAX_DETECTOR_PIXELS} pixel limit; "
                "use a smaller size or a coarser spacing"
            )
        sp = _floats(self.pixel_spacing_mm, "pixel spacing", 2)
        if len(sp) != 2 or not all(np.isfinite(s) and s > 0 for s in sp):
            raise GeometryError(f"pixel spacing must be two positive numbers of mm, got {self.pixel_spacing_mm}")
        pp = self.principal_point_px
        if pp is None:
            pp = ((cols - 1) / 2.0, (rows - 1) / 2.0)
        pp = _floats(pp, "principal point", 2)
        if len(pp) != 2 or not all(np.isfinite(pp)):
            raise GeometryError(f"principal point must be two finite numbers (u, v), got {pp}")
        pose = check_rigid(self.tracker_from_source, "tracker_from_source")
        object.__setattr__(self, "sdd_mm", sdd)
        object.__setattr__(self, "size_px", (rows, cols))
        object.__setattr__(self, "pixel_spacing_mm", sp)
        object.__setattr__(self, "principal_point_px", pp)
        object.__setattr__(self, "tracker_from_source", pose)

    # --- derived geometry -------------------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        return self.size_px[0]

    @property
    def cols(self) -> int:
        return self.size_px[1]

    @property
    def source_from_tracker(self) -> np.ndarray:
        return invert(self.tracker_from_source)

    @property
    def source_position(self) -> np.ndarray:
        """Focal spot in the tracker frame, mm."""
        return self.tracker_from_source[:3, 3].copy()

    @property
    def beam_direction(self) -> np.ndarray:
        """Unit central-beam direction in the tracker frame."""
        return self.tracker_from_source[:3, 2].copy()

    @property
    def detector_extent_mm(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the detector's outer pixel edges in the source frame at z = sdd."""
        cu, cv = self.principal_point_px
        sr, sc = self.pixel_spacing_mm
        return (
            (-0.5 - cu) * sc,
            (self.cols - 0.5 - cu) * sc,
            (-0.5 - cv) * sr,
            (self.rows - 0.5 - cv) * sr,
        )

    def with_pose(self, tracker_from_source: np.ndarray) -> Projector:
        """The same imager at another pose."""
        return replace(self, tracker_from_source=np.asarray(tracker_from_source, dtype=float))

    def downsampled(self, factor: int) -> Projector:
        """The same field of view with ``factor`` times fewer pixels along each axis (pyramid level)."""
        factor = int(factor)
        if factor < 1:
            raise GeometryError(f"downsampling factor must be >= 1, got {factor}")
        rows = max(1, self.rows // factor)
        cols = max(1, self.cols // factor)
        sr = self.pixel_spacing_mm[0] * self.rows / rows
        sc = self.pixel_spacing_mm[1] * self.cols / cols
        cu, cv = self.principal_point_px
        # Keep the physical principal point: edges stay where they are.
        u_mm = (cu + 0.5) * self.pixel_spacing_mm[1]
        v_mm = (cv + 0.5) * self.pixel_spacing_mm[0]
        return replace(
            self,
            size_px=(rows, cols),
            pixel_spacing_mm=(sr, sc),
            principal_point_px=(u_mm / sc - 0.5, v_mm / sr - 0.5),
        )

    def intrinsic_matrix(self) -> np.ndarray:
        """3x3 ``K`` mapping source-frame points to homogeneous pixels (u, v, 1)."""
        cu, cv = self.principal_point_px
        sr, sc = self.pixel_spacing_mm
        return np.array([[self.sdd_mm / sc, 0, cu], [0, self.sdd_mm / sr, cv], [0, 0, 1.0]])

    def projection_matrix(self) -> np.ndarray:
        """3x4 ``image_from_tracker``: ``[u w, v w, w] = P @ [x, y, z, 1]`` for tracker points."""
        return self.intrinsic_matrix() @ self.source_from_tracker[:3, :]

    # --- points and rays --------------------------------------------------------------------------------------
    def project(self, p_tracker) -> np.ndarray:
        """Pixels (N, 2) as (u, v) of tracker-frame points (N, 3), mm. Points behind the source give NaN."""
        p = np.atleast_2d(np.asarray(p_tracker, dtype=float))
        h = np.c_[p, np.ones(len(p))] @ self.projection_matrix().T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = h[:, :2] / h[:, 2:3]
        uv[h[:, 2] <= 0] = np.nan
        return uv

    def pixel_to_detector_source(self, uv) -> np.ndarray:
        """Source-frame points (N, 3) on the detector plane for pixels (N, 2) (u, v)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        cu, cv = self.principal_point_px
        sr, sc = self.pixel_spacing_mm
        return np.c_[(uv[:, 0] - cu) * sc, (uv[:, 1] - cv) * sr, np.full(len(uv), self.sdd_mm)]

    def pixel_to_detector(self, uv) -> np.ndarray:
        """Tracker-frame points (N, 3), mm, on the detector for pixels (N, 2)."""
        return apply(self.tracker_from_source, self.pixel_to_detector_source(uv))

    def rays(self, uv=None) -> tuple[np.ndarray, np.ndarray]:
        """Ray origin (3,) (the source, tracker frame) and unit directions (N, 3) through pixels ``uv``.

        Without ``uv``, all pixel centres in memory order (row-major: v slow, u fast), N = rows * cols.
        """
        if uv is None:
            uv = self.pixel_grid().reshape(-1, 2)
        d = self.pixel_to_detector(uv) - self.source_position
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.source_position, d

    def pixel_grid(self) -> np.ndarray:
        """(rows, cols, 2) array of (u, v) pixel centres."""
        v, u = np.mgrid[0 : self.rows, 0 : self.cols].astype(float)
        return np.stack([u, v], axis=-1)

    def detector_corners(self) -> np.ndarray:
        """(4, 3) tracker-frame corners of the detector's outer edge (x_min y_min, x_max y_min, x_max y_max,
        x_min y_max)."""
        x0, x1, y0, y1 = self.detector_extent_mm
        c = np.array([[x0, y0, self.sdd_mm], [x1, y0, self.sdd_mm], [x1, y1, self.sdd_mm], [x0, y1, self.sdd_mm]])
        return apply(self.tracker_from_source, c)

    def magnification_at(self, p_tracker) -> np.ndarray:
        """Magnification sdd / depth of tracker points (N, 3)."""
        p = np.atleast_2d(np.asarray(p_tracker, dtype=float))
        depth = (p - self.source_position) @ self.beam_direction
        return self.sdd_mm / depth
