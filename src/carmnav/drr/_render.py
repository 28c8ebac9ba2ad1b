"""``render``: DRRs (line integrals of mu) of a CT volume seen by a posed :class:`Projector`.

The rays are moved into voxel space once per pose (``voxel_from_source = voxel_from_ct @ ct_from_tracker @
tracker_from_source``), then cast by a compiled kernel (``carmnav.drr._kernels``). One private helper per step.
"""

from __future__ import annotations

import numba
import numpy as np

from carmnav.ct import MU_WATER_PER_MM, Volume
from carmnav.drr._kernels import METHOD_JOSEPH, METHOD_RUNS, METHOD_SIDDON, cast_kernel
from carmnav.drr._prepare import DRRVolume, prepare
from carmnav.errors import GeometryError, InputError
from carmnav.geometry import MAX_DETECTOR_PIXELS, Projector, check_rigid

__all__ = ["render", "METHODS", "ray_parameters"]

PARALLEL_CHUNK_TILES = 4
_NO_LOCAL = np.zeros((1, 1, 1), dtype=np.float32)
_NO_BLOCKS = np.zeros((1, 1, 1))
_NO_LOCAL.setflags(write=False)  # same numba types as the real prefix tables: one compiled specialisation
_NO_BLOCKS.setflags(write=False)
_NO_SPANS = np.zeros((1, 1), dtype=np.int64)
METHODS = {"fast": METHOD_RUNS, "runs": METHOD_RUNS, "joseph": METHOD_JOSEPH, "exact": METHOD_SIDDON,
           "siddon": METHOD_SIDDON}


def _as_drr_volume(volume, mask, labels, hu_threshold, hu_range, mu_water_per_mm) -> DRRVolume:
    """The prepared volume: ``volume`` itself, or :func:`prepare` of it (kept in the Volume's own cache, keyed by
    the options' values; a mask array is prepared each call: use prepare() to reuse it)."""
    if isinstance(volume, DRRVolume):
        if mask is not None or labels is not None or hu_threshold is not None or hu_range is not None:
            raise InputError("mask, labels, hu_threshold and hu_range belong to prepare(); this volume is prepared")
        return volume
    if not isinstance(volume, Volume):
        raise InputError(f"render() needs a carmnav.ct.Volume or a prepared DRRVolume, got {type(volume).__name__}")
    return prepare(volume, mask=mask, labels=labels, hu_threshold=hu_threshold, hu_range=hu_range,
                   mu_water_per_mm=mu_water_per_mm, cache=True)


def _poses(tracker_from_ct) -> np.ndarray:
    """(B, 4, 4) rigid ``tracker_from_ct`` from one (4, 4) or a batch (B, 4, 4)."""
    t = np.asarray(tracker_from_ct, dtype=float)
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[1:] != (4, 4) or len(t) == 0:
        raise GeometryError(f"tracker_from_ct must be 4x4 or a batch (B, 4, 4), got shape {t.shape}")
    return np.stack([check_rigid(m, "tracker_from_ct") for m in t])


def _voxel_from_source(vol: DRRVolume, tracker_from_ct: np.ndarray, projector: Projector) -> np.ndarray:
    """(B, 4, 4) ``voxel_from_source = voxel_from_ct @ ct_from_tracker @ tracker_from_source``."""
    ct_from_tracker = np.linalg.inv(tracker_from_ct)
    return vol.voxel_from_ct @ ct_from_tracker @ projector.tracker_from_source


def ray_parameters(voxel_from_source: np.ndarray, projector: Projector):
    """Kernel ray description (see ``_kernels``): src, a0, a1, a2 (B, 3) voxel coordinates and geom (5,).

    The ray to pixel (u, v) runs from ``src`` to ``src + u * a0 + v * a1 + a2`` (the pixel centre on the
    detector, ``((u - cu) * sc, (v - cv) * sr, sdd)`` in the source frame).
    """
    cu, cv = projector.principal_point_px
    sr, sc = projector.pixel_spacing_mm
    rot = voxel_from_source[:, :3, :3]
    src = np.ascontiguousarray(voxel_from_source[:, :3, 3])
    a0 = np.ascontiguousarray(rot[:, :, 0] * sc)
    a1 = np.ascontiguousarray(rot[:, :, 1] * sr)
    a2 = np.ascontiguousarray(rot @ np.array([-cu * sc, -cv * sr, projector.sdd_mm]))
    geom = np.array([cu, cv, sc, sr, projector.sdd_mm], dtype=float)
    return src, a0, a1, a2, geom


def _dominant_axis(voxel_from_source: np.ndarray) -> int:
    """Voxel axis along which the central beams (source +z, in voxel units) of the batch mostly run."""
    beam = np.abs(voxel_from_source[:, :3, 2])
    beam /= np.linalg.norm(beam, axis=1, keepdims=True)
    return int(np.argmax(beam.sum(axis=0)))


def _rows_inner(a0: np.ndarray, a1: np.ndarray) -> bool:
    """Whether neighbouring rays along v (rows) are closer, across the contiguous voxel axis, than along u."""
    return bool(np.linalg.norm(a1[:, :2]) < np.linalg.norm(a0[:, :2]))


def _permuted(perm, src, a0, a1, a2):
    """The ray description in the coordinates of ``mu.transpose(perm)``."""
    p = list(perm)
    return tuple(np.ascontiguousarray(x[:, p]) for x in (src, a0, a1, a2))


def render(
    volume,
    tracker_from_ct,
    projector: Projector,
    *,
    method: str = "fast",
    level: int = 0,
    mask=None,
    labels=None,
    hu_threshold: float | None = None,
    hu_range: tuple[float, float] | None = None,
    mu_water_per_mm: float = MU_WATER_PER_MM,
    contiguous_ray_axis: bool = True,
) -> np.ndarray:
    """Digitally reconstructed radiograph: line integrals of mu through ``volume`` for every detector pixel.

    volume : :class:`carmnav.ct.Volume` (HU) or a :class:`DRRVolume` from :func:`prepare` (reuse it across calls:
        registration should prepare once). The preparation of a Volume is cached on it unless ``mask`` is an array.
    tracker_from_ct : (4, 4) rigid pose of the CT in the tracker frame, or a batch (B, 4, 4).
    projector : the imager, posed by ``projector.tracker_from_source``; pixel (u, v) is ``image[v, u]``.
    method : "fast" (alias "runs": the exact radiological path walked along the dominant ray axis in voxel-column
        runs, each summed in O(1) from cumulative sums; the default), "joseph" (slice stepping with bilinear
        interpolation, one sample per slice: the integral of the interpolated volume, smoother) or "exact" (alias
        "siddon": incremental Siddon over all three axes, the test oracle, a few times slower).
    level : pyramid level; level L renders ``projector.downsampled(2**L)`` through the volume pooled to level L.
    mask, labels, hu_threshold, hu_range, mu_water_per_mm : as :func:`prepare` (only with a Volume).
    contiguous_ray_axis : cast through a cached copy of mu laid out with the rays' dominant voxel axis contiguous
        (faster; same result).

    Returns float32 (rows, cols), or (B, rows, cols) for a batch of poses; dimensionless line integrals (mu in 1/mm
    times mm). Rays start at the source (which may be inside the volume) and end at the detector.
    """
    if method not in METHODS:
        raise InputError(f"unknown DRR method {method!r}; use one of {', '.join(sorted(METHODS))}")
    if not isinstance(projector, Projector):
        raise InputError(f"projector must be a carmnav.geometry.Projector, got {type(projector).__name__}")
    single = np.asarray(tracker_from_ct).ndim == 2
    poses = _poses(tracker_from_ct)
    vol = _as_drr_volume(volume, mask, labels, hu_threshold, hu_range, mu_water_per_mm)
    if level:
        vol = vol.at_level(level)
        projector = projector.downsampled(2 ** int(level))
    rows, cols = projector.size_px
    if len(poses) * rows * cols > MAX_DETECTOR_PIXELS:
        raise GeometryError(
            f"{len(poses)} poses of {rows}x{cols} pixels exceed the {MAX_DETECTOR_PIXELS} pixel limit of one call; "
            "render fewer poses per call or smaller images"
        )
    voxel_from_source = _voxel_from_source(vol, poses, projector)
    src, a0, a1, a2, geom = ray_parameters(voxel_from_source, projector)
    lay = vol.layout(_dominant_axis(voxel_from_source) if contiguous_ray_axis else None)
    src, a0, a1, a2 = _permuted(lay.perm, src, a0, a1, a2)
    out = np.empty((len(poses), rows, cols), dtype=np.float32)
    old_chunk = numba.set_parallel_chunksize(PARALLEL_CHUNK_TILES)  # dynamic scheduling: tiles differ in cost
    try:
        code = METHODS[method]
        local, blocks = lay.prefix if code == METHOD_RUNS else (_NO_LOCAL, _NO_BLOCKS)  # only what it reads
        first, last = (lay.cell_first, lay.cell_last) if code == METHOD_JOSEPH else (_NO_SPANS, _NO_SPANS)
        cast_kernel(code, lay.mu, local, blocks, first, last, src, a0, a1, a2, geom, _rows_inner(a0, a1), out)
    finally:
        numba.set_parallel_chunksize(old_chunk)
    return out[0] if single else out
