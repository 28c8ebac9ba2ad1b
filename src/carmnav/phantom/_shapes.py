"""Signed distance functions (mm; negative inside) of the primitive shapes the phantom is built from."""

from __future__ import annotations

import numpy as np


def elliptic_cylinder(x, y, z, rx: float, ry: float, half_height: float) -> np.ndarray:
    """Approximate SDF of an elliptic cylinder along z centred at the origin (exact on the axes)."""
    radial = (np.sqrt((x / rx) ** 2 + (y / ry) ** 2) - 1.0) * min(rx, ry)
    return np.maximum(radial, np.abs(z) - half_height)


def capsule(x, y, z, a, b, radius: float) -> np.ndarray:
    """Exact SDF of the capsule around segment a-b (points (3,)) of ``radius``."""
    a = np.asarray(a, dtype=float)
    ab = np.asarray(b, dtype=float) - a
    px, py, pz = x - a[0], y - a[1], z - a[2]
    t = np.clip((px * ab[0] + py * ab[1] + pz * ab[2]) / (ab @ ab), 0.0, 1.0)
    dx, dy, dz = px - t * ab[0], py - t * ab[1], pz - t * ab[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - radius


def half_ring(x, y, z, r_in: float, r_out: float, half_height: float, y_max: float) -> np.ndarray:
    """SDF of an annulus about the z axis (radii r_in..r_out), cut to |z| <= half_height and y <= y_max."""
    r = np.sqrt(x * x + y * y)
    ring = np.maximum(r - r_out, r_in - r)
    return np.maximum(np.maximum(ring, np.abs(z) - half_height), y - y_max)


def superellipse_cylinder(x, y, z, a: float, b: float, half_height: float, power: float = 4.0) -> np.ndarray:
    """Approximate SDF of a rounded-box cylinder |x/a|^p + |y/b|^p <= 1 along z."""
    f = (np.abs(x / a) ** power + np.abs(y / b) ** power) ** (1.0 / power)
    radial = (f - 1.0) * min(a, b)
    return np.maximum(radial, np.abs(z) - half_height)


def superellipse_point(theta: float, a: float, b: float, power: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Point (x, y) and unit outward normal on the superellipse boundary at polar angle ``theta``."""
    c, s = np.cos(theta), np.sin(theta)
    r = (np.abs(c / a) ** power + np.abs(s / b) ** power) ** (-1.0 / power)
    x, y = r * c, r * s
    g = np.array([np.sign(x) * np.abs(x) ** (power - 1) / a**power, np.sign(y) * np.abs(y) ** (power - 1) / b**power])
    return np.array([x, y]), g / np.linalg.norm(g)
