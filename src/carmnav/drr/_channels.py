"""Several prepared volumes of one CT grid rendered along the same rays in one walk (the "fast" method).

:class:`ChannelVolume` puts level-0 :class:`DRRVolume` s whose grids differ only by their crop (e.g. the partial
densities of :func:`carmnav.xray.decompose`) on the union of their boxes, one channel each, and caches per ray axis
the interleaved layout and its block cumulative sums; :func:`render_channels` casts them with
``_kernels_mc.cast_kernel_channels``: one traversal per ray instead of one per volume, the same line integrals up
to float rounding (each channel is zero outside its own box: the crop keeps one voxel of zeros, checked here).
"""

from __future__ import annotations

import threading

import numba
import numpy as np

from carmnav.drr._kernels import PAD, PREFIX_BLOCK
from carmnav.drr._kernels_mc import NCH, cast_kernel_channels
from carmnav.drr._prepare import DRRVolume, _perm
from carmnav.drr._prepare_kernels import fill_layout, prefix_tables
from carmnav.drr._render import (
    PARALLEL_CHUNK_TILES,
    _dominant_axis,
    _permuted,
    _poses,
    _rows_inner,
    _voxel_from_source,
    ray_parameters,
)
from carmnav.errors import GeometryError, InputError
from carmnav.geometry import MAX_DETECTOR_PIXELS, Projector

__all__ = ["ChannelVolume", "render_channels"]


def _grid_offset(ref: np.ndarray, other: np.ndarray) -> np.ndarray | None:
    """Integer voxel offset of ``other``'s grid in ``ref``'s (3,), or None when they are not one grid."""
    if not np.allclose(ref[:3, :3], other[:3, :3], rtol=0, atol=1e-9 * np.abs(ref[:3, :3]).max()):
        return None
    d = np.linalg.solve(ref[:3, :3], other[:3, 3] - ref[:3, 3])
    r = np.round(d)
    return r.astype(np.int64) if np.allclose(d, r, atol=1e-6) else None


def _zero_faces_inside(mu: np.ndarray, lo, hi, ulo, uhi) -> bool:
    """Whether ``mu`` (box [lo, hi) in the common grid) is zero on every face that lies inside the union box."""
    for ax in range(3):
        if lo[ax] > ulo[ax] and np.any(np.take(mu, 0, axis=ax)):
            return False
        if hi[ax] < uhi[ax] and np.any(np.take(mu, mu.shape[ax] - 1, axis=ax)):
            return False
    return True


class ChannelVolume:
    """Level-0 volumes of one grid (crops of it) as the channels of one volume on the union of their boxes.

    names : the channel names, in order. ct_from_voxel : 4x4 affine of the union grid to the CT frame (RAS+ mm).
    shape : the union box (I, J, K). ``ChannelVolume.of(volumes)`` returns None when they do not share a grid.
    """

    def __init__(self, volumes: dict, lo: dict, ulo: np.ndarray, uhi: np.ndarray, ct_from_voxel: np.ndarray):
        self.names = tuple(volumes)
        self._volumes = dict(volumes)
        self._lo = lo
        self._ulo, self._uhi = ulo, uhi
        self.shape = tuple(int(x) for x in uhi - ulo)
        self.ct_from_voxel = ct_from_voxel
        self.voxel_from_ct = np.linalg.inv(ct_from_voxel)
        self._cache: dict = {}
        self._lock = threading.Lock()

    @classmethod
    def of(cls, volumes: dict) -> ChannelVolume | None:
        vols = dict(volumes)
        if not vols or any(not isinstance(v, DRRVolume) or v.level != 0 for v in vols.values()):
            return None
        ref = next(iter(vols.values())).ct_from_voxel
        lo = {}
        for name, v in vols.items():
            d = _grid_offset(ref, v.ct_from_voxel)
            if d is None:
                return None
            lo[name] = d
        ulo = np.min([lo[n] for n in vols], axis=0)
        uhi = np.max([lo[n] + np.array(vols[n].shape) for n in vols], axis=0)
        for name, v in vols.items():
            if not _zero_faces_inside(v.mu, lo[name], lo[name] + np.array(v.shape), ulo, uhi):
                return None
        shift = np.eye(4)
        shift[:3, 3] = ulo
        return cls(vols, lo, ulo, uhi, ref @ shift)

    def layout(self, axis: int) -> tuple:
        """(groups, perm): per group of ``NCH`` channels the (vol, local, blocks) of ``_kernels_mc`` with voxel
        ``axis`` contiguous (a short last group padded with zero channels); cached per axis."""
        perm = _perm(axis)
        with self._lock:
            hit = self._cache.get(perm)
            if hit is None:
                names = self.names
                hit = ([self._build(names[g:g + NCH], perm) for g in range(0, len(names), NCH)], perm)
                self._cache[perm] = hit
        return hit

    def _channel(self, name: str, perm, out: np.ndarray) -> None:
        """Fill ``out`` (the padded union layout of one channel) with volume ``name`` (zero outside its box)."""
        n = np.array(self.shape)
        v = self._volumes[name]
        v.mu  # noqa: B018 - a prepared volume's source is then a layout of mu (never HU)
        src = v._source
        offs = []
        for ax in perm:
            u = np.clip(np.arange(n[ax] + 2 * PAD) - PAD, 0, n[ax] - 1)  # union edge padding
            m = np.clip(u + self._ulo[ax] - self._lo[name][ax], 0, v.shape[ax] - 1)  # its zero faces beyond
            offs.append(np.ascontiguousarray((src.lo[ax] + m) * src.strides[ax], dtype=np.int64))
        mask, use_mask, convert, mw, use_thr, thr, use_range, lo, hi = src.params()
        fill_layout(src.flat, offs[0], offs[1], offs[2], mask, use_mask, convert, mw, use_thr, thr, use_range,
                    lo, hi, out)

    def _build(self, names, perm) -> tuple:
        n = np.array(self.shape)
        dims = tuple(int(n[v]) + 2 * PAD for v in perm)
        vol = np.zeros(dims + (NCH,), dtype=np.float32)
        local = np.zeros(dims + (NCH,), dtype=np.float32)
        blocks = np.zeros(dims[:2] + (-(-dims[2] // PREFIX_BLOCK), NCH), dtype=np.float64)
        one = np.empty(dims, dtype=np.float32)
        for c, name in enumerate(names):
            self._channel(name, perm, one)
            vol[..., c] = one
            lc, bc = prefix_tables(one, blocked=True)  # the format _kernels_mc reads
            local[..., c] = lc
            blocks[..., c] = bc
        for a in (vol, local, blocks):
            a.setflags(write=False)
        return vol, local, blocks


def render_channels(cv: ChannelVolume, tracker_from_ct, projector: Projector) -> dict:
    """{name: (rows, cols) float32} line integrals of every channel (the "fast" method) for one pose."""
    if not isinstance(projector, Projector):
        raise InputError(f"projector must be a carmnav.geometry.Projector, got {type(projector).__name__}")
    poses = _poses(tracker_from_ct)
    if len(poses) != 1:
        raise InputError("render_channels() renders one pose")
    rows, cols = projector.size_px
    if rows * cols * NCH > MAX_DETECTOR_PIXELS:
        raise GeometryError(f"{rows}x{cols} pixels in {NCH} channels exceed the {MAX_DETECTOR_PIXELS} pixel limit "
                            "of one call")
    voxel_from_source = _voxel_from_source(cv, poses, projector)
    src, a0, a1, a2, geom = ray_parameters(voxel_from_source, projector)
    groups, perm = cv.layout(_dominant_axis(voxel_from_source))
    src, a0, a1, a2 = _permuted(perm, src, a0, a1, a2)
    out = np.empty((1, NCH, rows, cols), dtype=np.float32)
    images = {}
    old_chunk = numba.set_parallel_chunksize(PARALLEL_CHUNK_TILES)
    try:
        for g, (vol, local, blocks) in enumerate(groups):
            cast_kernel_channels(vol, local, blocks, src, a0, a1, a2, geom, _rows_inner(a0, a1), out)
            for c, name in enumerate(cv.names[g * NCH:(g + 1) * NCH]):
                images[name] = out[0, c].copy()
    finally:
        numba.set_parallel_chunksize(old_chunk)
    return images
