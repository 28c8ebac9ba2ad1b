"""Helpers for the DRR tests: posed projectors, oblique grids and analytic chords."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav.ct import Volume
from carmnav.geometry import Projector, beam_frame, from_euler, make_transform

CHEST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "chest-ct" / "ct.nii.gz"


def look_at(target_ct, direction, distance_mm: float, *, sdd_mm: float = 1000.0, size=(32, 32), spacing=2.0,
            roll_rad: float = 0.0, rotation=None) -> Projector:
    """A projector whose central beam runs along ``direction`` and passes through ``target_ct`` (tracker = ct)."""
    r = beam_frame(direction, roll_rad) if rotation is None else np.asarray(rotation, dtype=float)
    src = np.asarray(target_ct, dtype=float) - distance_mm * r[:, 2]
    sp = (spacing, spacing) if np.isscalar(spacing) else tuple(spacing)
    return Projector(sdd_mm, tuple(size), sp, tracker_from_source=make_transform(r, src))


def oblique_affine(shape, spacing, angles=(0.3, -0.2, 0.5), centre=(5.0, -3.0, 2.0)) -> np.ndarray:
    """A rotated, anisotropic ct_from_voxel whose grid is centred on ``centre`` (mm)."""
    rot = from_euler("xyz", angles)[:3, :3]
    a = np.eye(4)
    a[:3, :3] = rot @ np.diag(spacing)
    a[:3, 3] = np.asarray(centre) - a[:3, :3] @ ((np.array(shape) - 1) / 2.0)
    return a


def box_chords_mm(volume: Volume, projector: Projector) -> np.ndarray:
    """Analytic mm length of each source-to-pixel segment inside the volume's box (rows, cols).

    Independent of the kernels: the rays are intersected with the box in its own mm frame (slab method on the
    box's faces), from the Projector's own ray directions.
    """
    a = volume.ct_from_voxel
    sp = np.linalg.norm(a[:3, :3], axis=0)
    rot = a[:3, :3] / sp  # box axes (orthonormal columns) in the CT frame
    corner = a[:3, 3] - rot @ (0.5 * sp)  # CT position of the box corner at voxel (-0.5, -0.5, -0.5)
    ext = np.array(volume.shape) * sp
    o, d = projector.rays()
    pix = projector.pixel_to_detector(projector.pixel_grid().reshape(-1, 2))
    seg = np.linalg.norm(pix - o, axis=1)
    o_box = rot.T @ (o - corner)
    d_box = d @ rot
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (0.0 - o_box) / d_box
        tb = (ext - o_box) / d_box
    t_lo = np.nanmax(np.where(np.isfinite(ta), np.minimum(ta, tb), -np.inf), axis=1)
    t_hi = np.nanmin(np.where(np.isfinite(ta), np.maximum(ta, tb), np.inf), axis=1)
    parallel_out = np.any(~np.isfinite(ta) & ((o_box < 0) | (o_box > ext)), axis=1)
    t_lo = np.maximum(t_lo, 0.0)
    t_hi = np.minimum(t_hi, seg)
    chord = np.clip(t_hi - t_lo, 0.0, None)
    chord[parallel_out] = 0.0
    return chord.reshape(projector.size_px)


def ncc(a, b) -> float:
    a = np.asarray(a, float).ravel() - np.mean(a)
    b = np.asarray(b, float).ravel() - np.mean(b)
    return float(a @ b / np.sqrt((a @ a) * (b @ b)))
