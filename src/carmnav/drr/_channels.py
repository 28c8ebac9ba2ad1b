"""Several prepared volumes of one CT grid rendered along the same rays in one walk (the "fast" method).

:class:`ChannelVolume` puts level-0 :class:`DRRVolume` s whose grids differ only by their crop (e.g. the partial
densities of :func:`carmnav.xray.decompose`) on the union of their boxes, one channel each (each channel is zero
outside its own box: the crop keeps one voxel of zeros, checked here). :func:`render_channels` casts them in one
traversal per ray instead of one per volume, the same line integrals up to float rounding, in one of two ways:

- when no voxel holds two nonzero channels (materials by hard HU thresholds, label materials replacing them:
  :meth:`ChannelVolume.disjoint`), the material table (:meth:`ChannelVolume.material_table`,
  ``_kernels_mc.cast_kernel_materials``): one float64 cumulative sum of the total per voxel, 8 bytes, whose low
  bits carry the voxel's material and the count of material changes along its column; a column run within one
  material (nearly all of them) costs what a DRR's run costs, and goes to that material;
- otherwise the channel walk (:meth:`ChannelVolume.layout`, ``_kernels_mc.cast_kernel_channels``): the channels
  interleaved in groups of three, their block cumulative sums per channel, every run read for every channel
  (about the cost of one render per channel).
"""

from __future__ import annotations

import threading

import numba
import numpy as np

from carmnav.drr._kernels import PAD, PREFIX_BLOCK
from carmnav.drr._kernels_mc import (
    MAX_COLUMN,
    MAX_MATERIALS,
    NCH,
    add_material,
    cast_kernel_channels,
    cast_kernel_materials,
    pack_material_table,
)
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


def _inner_box(density: np.ndarray, material: np.ndarray, bg_material: int, bg_value: float):
    """(lo, hi) (3,) each, in unpadded voxels: the box of the voxels that are not the background (bg_value of
    bg_material), grown by one voxel, or None when it is (nearly) the whole box or empty."""
    interior = (slice(PAD, -PAD),) * 3
    other = (density[interior] != bg_value) | (material[interior] != bg_material)
    n = np.array(other.shape)
    nz = [np.nonzero(other.any(axis=ax))[0] for ax in ((1, 2), (0, 2), (0, 1))]
    if any(len(a) == 0 for a in nz):
        return None
    lo = np.array([max(a[0] - 1, 0) for a in nz])
    hi = np.array([min(a[-1] + 2, m) for a, m in zip(nz, n, strict=True)])
    if np.prod(hi - lo) > 0.9 * np.prod(n):
        return None
    return lo, hi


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

    def disjoint(self) -> bool:
        """Whether no voxel holds two nonzero channels (materials by hard HU thresholds, label materials replacing
        them), so that :meth:`material_table` can encode them; computed once."""
        hit = self._cache.get("disjoint")
        if hit is None:
            count = np.zeros(self.shape, dtype=np.uint8)
            for name, v in self._volumes.items():
                lo = self._lo[name] - self._ulo
                hi = lo + np.array(v.shape)
                count[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] += v.mu != 0
            hit = bool(count.max(initial=0) <= 1)
            self._cache["disjoint"] = hit
        return hit

    def material_table(self, axis: int) -> tuple:
        """(table, perm) for :func:`_kernels_mc.cast_kernel_materials` with voxel ``axis`` contiguous, when no voxel
        holds two nonzero channels (e.g. materials by hard HU thresholds, label materials replacing them); table
        None otherwise (or beyond ``MAX_MATERIALS`` channels or ``MAX_COLUMN`` voxels along ``axis``). A table is
        (array, shift, outer, background material, background value): when the voxels at the box's faces hold
        one value of one material (a CT's air), the array covers only the box of the other voxels (plus one
        voxel), the kernel adding that background outside it analytically. Cached per axis; 8 bytes per voxel
        of the array."""
        perm = _perm(axis)
        key = ("materials", perm)
        with self._lock:
            if key not in self._cache:
                self._cache[key] = self._build_material_table(perm)
        return self._cache[key], perm

    def _build_material_table(self, perm):
        n = np.array(self.shape)
        dims = tuple(int(n[v]) + 2 * PAD for v in perm)
        if len(self.names) > MAX_MATERIALS or dims[2] > MAX_COLUMN or not self.disjoint():
            return None
        density = np.zeros(dims, dtype=np.float64)
        material = np.full(dims, -1, dtype=np.int8)
        overlap = np.zeros(dims[0], dtype=np.int64)
        one = np.empty(dims, dtype=np.float32)
        for c, name in enumerate(self.names):
            self._channel(name, perm, one)
            add_material(one, c, density, material, overlap)
            if overlap.any():  # two materials share voxels: the channel walk
                return None
        del one
        outer = np.array(dims, dtype=np.int64) - 2 * PAD
        shift = np.zeros(3, dtype=np.int64)
        bg_mat, bg_val = int(material[PAD, PAD, PAD]), float(density[PAD, PAD, PAD])
        inner = _inner_box(density, material, bg_mat, bg_val) if bg_mat >= 0 and bg_val != 0 else None
        if inner is None:
            bg_mat, bg_val = 0, 0.0
        else:  # the array of the inner box, padded with its (background) edge values
            lo, hi = inner
            sl = tuple(slice(int(a) + PAD, int(b) + PAD) for a, b in zip(lo, hi, strict=True))
            density = np.pad(density[sl], PAD, mode="edge")
            material = np.pad(material[sl], PAD, mode="edge")
            shift = lo.astype(np.int64)
        pack_material_table(density, material, density)
        density.setflags(write=False)
        return density, shift, outer, bg_mat, bg_val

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


def render_channels(cv: ChannelVolume, tracker_from_ct, projector: Projector, *, materials: bool = True) -> dict:
    """{name: (rows, cols) float32} line integrals of every channel (the "fast" method) for one pose.

    materials : when no voxel holds two nonzero channels, walk the one table of their total density with material
    codes (:meth:`ChannelVolume.material_table`, ``_kernels_mc.cast_kernel_materials``: about the cost of one
    DRR on the union box); False, or when they overlap: the channel walk (groups of three channels, block
    cumulative sums per channel, ``_kernels_mc.cast_kernel_channels``)."""
    if not isinstance(projector, Projector):
        raise InputError(f"projector must be a carmnav.geometry.Projector, got {type(projector).__name__}")
    poses = _poses(tracker_from_ct)
    if len(poses) != 1:
        raise InputError("render_channels() renders one pose")
    rows, cols = projector.size_px
    nch = len(cv.names)
    if rows * cols * max(nch, NCH) > MAX_DETECTOR_PIXELS:
        raise GeometryError(f"{rows}x{cols} pixels in {max(nch, NCH)} channels exceed the {MAX_DETECTOR_PIXELS} "
                            "pixel limit of one call")
    voxel_from_source = _voxel_from_source(cv, poses, projector)
    src, a0, a1, a2, geom = ray_parameters(voxel_from_source, projector)
    axis = _dominant_axis(voxel_from_source)
    table, perm = cv.material_table(axis) if materials else (None, _perm(axis))
    images = {}
    old_chunk = numba.set_parallel_chunksize(PARALLEL_CHUNK_TILES)
    try:
        if table is not None:
            src, a0, a1, a2 = _permuted(perm, src, a0, a1, a2)
            out = np.empty((1, nch, rows, cols), dtype=np.float32)
            cast_kernel_materials(table[0], src, a0, a1, a2, geom, _rows_inner(a0, a1), *table[1:], out)
            return {name: out[0, c] for c, name in enumerate(cv.names)}
        groups, perm = cv.layout(axis)
        src, a0, a1, a2 = _permuted(perm, src, a0, a1, a2)
        out = np.empty((1, NCH, rows, cols), dtype=np.float32)
        for g, (vol, local, blocks) in enumerate(groups):
            cast_kernel_channels(vol, local, blocks, src, a0, a1, a2, geom, _rows_inner(a0, a1), out)
            for c, name in enumerate(cv.names[g * NCH:(g + 1) * NCH]):
                images[name] = out[0, c].copy()
    finally:
        numba.set_parallel_chunksize(old_chunk)
    return images
