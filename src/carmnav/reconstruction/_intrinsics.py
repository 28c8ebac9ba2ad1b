"""Camera intrinsics (OpenCV pinhole with Brown-Conrady k1, k2, p1, p2) and the tracked camera poses file.

Pixel convention (docs/conventions.md): OpenCV's, pixel centres at integers, ``image[v, u]``; COLMAP puts pixel
centres at half-integers, so ``cx_colmap = cx + 0.5`` (:meth:`Intrinsics.colmap_params`). Camera frame: OpenCV
(+x right, +y down, +z forward), mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carmnav.errors import FormatError, InputError
from carmnav.io import parse_matrix, read_json, write_json

__all__ = ["Intrinsics", "read_intrinsics", "write_intrinsics", "read_camera_poses", "write_camera_poses"]

MODELS = ("PINHOLE", "OPENCV")


@dataclass(frozen=True)
class Intrinsics:
    """width, height : image size, px; fx, fy : focal lengths, px; cx, cy : principal point, px (OpenCV
    convention, the centre of a W-wide image is at (W - 1) / 2); distortion : (k1, k2, p1, p2), zeros for
    PINHOLE."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        vals = [self.fx, self.fy, self.cx, self.cy, *self.distortion]
        if not all(np.isfinite(v) for v in vals) or len(self.distortion) != 4:
            raise InputError("intrinsics must be finite numbers with distortion [k1, k2, p1, p2]")
        if self.width < 16 or self.height < 16 or self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics: need width, height >= 16 and fx, fy > 0, got {self.width}x{self.height}, "
                             f"fx={self.fx}, fy={self.fy}")

    @property
    def model(self) -> str:
        return "OPENCV" if any(self.distortion) else "PINHOLE"

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (OpenCV convention)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def colmap_params(self) -> list[float]:
        """COLMAP OPENCV camera parameters fx, fy, cx, cy, k1, k2, p1, p2 (principal point shifted by +0.5)."""
        return [self.fx, self.fy, self.cx + 0.5, self.cy + 0.5, *map(float, self.distortion)]

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted image coordinates (N, 2) -> distorted ones (N, 2) (Brown-Conrady)."""
        k1, k2, p1, p2 = self.distortion
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.column_stack([xd, yd])

    def undistort(self, xy_d: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Inverse of :meth:`distort` by fixed-point iteration (converges for the mild lenses modelled here)."""
        xy_d = np.asarray(xy_d, dtype=float)
        xy = xy_d.copy()
        for _ in range(iterations):
            err = self.distort(xy) - xy_d
            xy = xy - err
        return xy

    def project(self, p_camera) -> np.ndarray:
        """p_camera : (N, 3) points in the camera frame, mm (z > 0) -> (N, 2) pixels (u, v), OpenCV convention."""
        p = np.atleast_2d(np.asarray(p_camera, dtype=float))
        xy = self.distort(p[:, :2] / p[:, 2:3])
        return np.column_stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy])

    def rays(self, uv) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit ray directions in the camera frame."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        xy = self.undistort(np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy]))
        d = np.column_stack([xy, np.ones(len(xy))])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def undistort_pixels(self, uv) -> np.ndarray:
        """(N, 2) distorted pixels -> the pixels an ideal pinhole camera with K would see."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        xy = self.undistort(np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy]))
        return np.column_stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy])

    def to_dict(self) -> dict:
        return {"model": "OPENCV", "width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
                "distortion": [float(d) for d in self.distortion]}


def intrinsics_from_dict(data: dict, where: str = "intrinsics") -> Intrinsics:
    """An :class:`Intrinsics` from the JSON layout of docs/conventions.md."""
    model = data.get("model")
    if model not in MODELS:
        raise FormatError(f"{where}: model must be one of {', '.join(MODELS)}, got {model!r}")
    try:
        dist = tuple(float(d) for d in data.get("distortion", [0, 0, 0, 0])) if model == "OPENCV" else (0.0,) * 4
        if len(dist) != 4:
            raise ValueError
        return Intrinsics(int(data["width"]), int(data["height"]), float(data["fx"]), float(data["fy"]),
                          float(data["cx"]), float(data["cy"]), dist)
    except KeyError as e:
        raise FormatError(f"{where}: missing key {e.args[0]!r}") from None
    except (TypeError, ValueError):
        raise FormatError(f"{where}: width, height, fx, fy, cx, cy must be numbers and distortion "
                          "[k1, k2, p1, p2]") from None


def read_intrinsics(path) -> Intrinsics:
    return intrinsics_from_dict(read_json(path, "camera intrinsics file"), str(path))


def write_intrinsics(path, intrinsics: Intrinsics) -> Path:
    return write_json(path, intrinsics.to_dict())


def read_camera_poses(path) -> tuple[list[str], np.ndarray]:
    """File names and ``tracker_from_camera`` (N, 4, 4) of a tracked camera poses file."""
    data = read_json(path, "camera poses file")
    if data.get("frame", "tracker") != "tracker":
        raise FormatError(f"{path}: camera poses must be in the tracker frame, got frame {data.get('frame')!r}")
    images = data.get("images")
    if not isinstance(images, list) or not images:
        raise FormatError(f"{path}: 'images' must be a non-empty list of {{'file', 'tracker_from_camera'}}")
    names, poses = [], []
    for i, entry in enumerate(images):
        if not isinstance(entry, dict) or "file" not in entry or "tracker_from_camera" not in entry:
            raise FormatError(f"{path}: images[{i}] needs 'file' and 'tracker_from_camera'")
        names.append(str(entry["file"]))
        poses.append(parse_matrix(entry["tracker_from_camera"], f"{path}: images[{i}].tracker_from_camera"))
    return names, np.array(poses)


def write_camera_poses(path, names, tracker_from_camera) -> Path:
    return write_json(path, {"frame": "tracker", "images": [
        {"file": n, "tracker_from_camera": np.asarray(t).tolist()} for n, t in zip(names, tracker_from_camera,
                                                                                   strict=True)]})
