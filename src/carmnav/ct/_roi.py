"""Regions of interest from label maps: centre, principal axes and bounding box in the CT frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.ct._volume import LabelMap
from carmnav.errors import LabelError

__all__ = ["ROI", "roi"]


@dataclass(frozen=True)
class ROI:
    """A labelled structure.

    name : structure name.
    centre_ct : (3,) centroid, mm, CT frame.
    axes_ct : (3, 3) principal axes as columns, unit, sorted by decreasing extent (column 0 the longest).
    std_mm : (3,) standard deviation of the voxel positions along each axis, mm.
    bbox_min_ct, bbox_max_ct : (3,) axis-aligned box (CT frame) of the voxel centres, mm.
    n_voxels : number of voxels; volume_mm3 their total volume.
    """

    name: str
    centre_ct: np.ndarray
    axes_ct: np.ndarray
    std_mm: np.ndarray
    bbox_min_ct: np.ndarray
    bbox_max_ct: np.ndarray
    n_voxels: int
    volume_mm3: float


def roi(label_map: LabelMap, name: str | int) -> ROI:
    """The ROI of a named (or numbered) label. Raises :class:`LabelError` if unknown or absent."""
    label_id = label_map.id_of(name) if isinstance(name, str) else int(name)
    ijk = np.argwhere(label_map.labels == label_id)
    if len(ijk) == 0:
        if label_id in label_map.names:
            raise LabelError(f"label {name!r} (id {label_id}) is in the table but has no voxels in this label map")
        present = sorted(label_map.present())
        raise LabelError(f"label id {label_id} is neither named in the table nor present in this label map; "
                         f"ids present: {present[:20]}{' ...' if len(present) > 20 else ''}")
    from carmnav.geometry import apply  # here, so that importing carmnav.ct does not load scipy

    p = apply(label_map.ct_from_voxel, ijk.astype(float))
    centre = p.mean(axis=0)
    q = p - centre
    cov = q.T @ q / max(len(p) - 1, 1)
    evals, evecs = np.linalg.eigh(cov)
    order = np.argsort(evals)[::-1]
    evecs = evecs[:, order]
    # Deterministic signs: each axis points to the positive side of its dominant CT component.
    for c in range(3):
        k = int(np.argmax(np.abs(evecs[:, c])))
        if evecs[k, c] < 0:
            evecs[:, c] *= -1
    if np.linalg.det(evecs) < 0:
        evecs[:, 2] *= -1
    voxel_mm3 = float(abs(np.linalg.det(label_map.ct_from_voxel[:3, :3])))
    return ROI(
        name=label_map.names.get(label_id, str(name)),
        centre_ct=centre,
        axes_ct=evecs,
        std_mm=np.sqrt(np.maximum(evals[order], 0)),
        bbox_min_ct=p.min(axis=0),
        bbox_max_ct=p.max(axis=0),
        n_voxels=len(p),
        volume_mm3=voxel_mm3 * len(p),
    )
