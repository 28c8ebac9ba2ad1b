"""A volume prepared for rendering: attenuation, crop to the body, ray-axis layouts and pyramid levels.

:func:`prepare` does the per-volume work once (the HU to mu conversion, mask and thresholds, the crop to the
bounding box of the voxels with mu > 0); the returned :class:`DRRVolume` is immutable as far as the caller sees
and keeps its own caches (the copies laid out with a given voxel axis contiguous, and the coarser pyramid levels),
so calling :func:`carmnav.drr.render` thousands of times on it costs only the ray casting.

Memory and time to the first image: :func:`prepare` only finds the crop box (one pass over the HU, no mu array);
the first layout a render asks for is written straight from the HU (converted, cropped, transposed and padded in
one compiled pass, ``_prepare_kernels.fill_layout``), and from then on the DRRVolume holds no reference to the HU:
``mu`` is a view of that layout, and further layouts are copied from it. The "fast" method's cumulative sums are
float64 up to ``_prepare_kernels.FULL_PREFIX_MAX_VOXELS`` voxels, above that float32 within blocks of 32 voxels
plus float64 per block (4.25 bytes per voxel). A large prepared CT costs about 8.25 bytes per cropped voxel for
the first axis used (mu and its sums), 4 more for each further axis (plus 4.25 if the "fast" method uses it).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from carmnav._memory import empty
from carmnav.ct import MU_WATER_PER_MM, LabelMap, Volume
from carmnav.drr._kernels import PAD
from carmnav.drr._prepare_kernels import fill_layout, occupied_box, prefix_tables
from carmnav.errors import InputError, LabelError, VolumeFileError

__all__ = ["DRRVolume", "Layout", "prepare", "MAX_LEVEL"]

MAX_LEVEL = 6


@dataclass(frozen=True, eq=False)
class Layout:
    """A copy of mu for the kernels, with the per-method tables built on first use.

    mu : (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD) float32 with
        ``mu[PAD:-PAD, PAD:-PAD, PAD:-PAD] == volume.mu.transpose(perm)``.
    perm : the axis permutation; ``perm[2]`` is the contiguous axis.
    prefix : (local, blocks), the cumulative sums along the contiguous axis (the "fast" method's column runs;
        ``_prepare_kernels.prefix_tables``): up to 2^25 voxels local = ``mu[a, b, :j].sum()`` in float64 and
        blocks empty; above, ``mu[a, b, :j].sum() == blocks[a, b, j // B] + local[a, b, j]`` with local float32
        shaped as mu and blocks float64 per block of B = 32 voxels.
    cell_first, cell_last : (n0 + 2 PAD, n1 + 2 PAD) int64: for the bilinear cell (a, b) (columns a..a+1 x
        b..b+1 along the contiguous axis), the first and last index with nonzero mu (first > last when all are
        zero). Joseph rays running along the contiguous axis skip the rest, which is exact.
    """

    mu: np.ndarray
    perm: tuple[int, int, int]

    @cached_property
    def prefix(self) -> tuple[np.ndarray, np.ndarray]:
        return prefix_tables(self.mu)

    @cached_property
    def _spans(self) -> tuple[np.ndarray, np.ndarray]:
        return _occupied_spans(self.mu)

    @property
    def cell_first(self) -> np.ndarray:
        return self._spans[0]

    @property
    def cell_last(self) -> np.ndarray:
        return self._spans[1]

    def interior(self) -> np.ndarray:
        """The unpadded mu in the volume's own axis order (a read-only view, not contiguous unless perm is the
        identity)."""
        inner = self.mu[PAD:-PAD, PAD:-PAD, PAD:-PAD]
        return inner.transpose(np.argsort(self.perm))


def _occupied_spans(arr: np.ndarray):
    """Per bilinear cell (a..a+1, b..b+1): first and last index along axis 2 with mu != 0."""
    nz = arr != 0
    n2 = arr.shape[2]
    anyc = nz.any(axis=2)
    first_c = np.where(anyc, np.argmax(nz, axis=2), n2)
    last_c = np.where(anyc, n2 - 1 - np.argmax(nz[:, :, ::-1], axis=2), -1)
    first = first_c.copy()
    last = last_c.copy()
    for da, db in ((1, 0), (0, 1), (1, 1)):
        first[: first.shape[0] - da, : first.shape[1] - db] = np.minimum(
            first[: first.shape[0] - da, : first.shape[1] - db], first_c[da:, db:])
        last[: last.shape[0] - da, : last.shape[1] - db] = np.maximum(
            last[: last.shape[0] - da, : last.shape[1] - db], last_c[da:, db:])
    def c(x):
        return np.ascontiguousarray(x, dtype=np.int64)

    return c(first), c(last)


def _flat(arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A flat view of a C- or Fortran-contiguous array (a C copy otherwise) and its strides in elements (3,)."""
    if not (arr.flags.c_contiguous or arr.flags.f_contiguous):
        arr = np.ascontiguousarray(arr)
    strides = np.array(arr.strides, dtype=np.int64) // arr.itemsize
    return arr.ravel(order="K"), strides


@dataclass(frozen=True, eq=False)
class _Source:
    """Where a layout's values come from: a flat array read at ``(lo + index) * strides`` per voxel axis.

    convert : the values are HU, converted by the parameters (mu_water, threshold, window, mask); else they are
    mu already (an eager volume's array, or another layout).
    """

    flat: np.ndarray
    strides: np.ndarray
    lo: np.ndarray
    convert: bool = False
    mask: np.ndarray | None = None
    mu_water: float = MU_WATER_PER_MM
    threshold: float | None = None
    window: tuple[float, float] | None = None

    def params(self) -> tuple:
        """The conversion arguments of the kernels (float32 limits: NumPy compares float32 HU in float32)."""
        f = np.float32
        thr = self.threshold
        lo, hi = self.window if self.window is not None else (0.0, 0.0)
        mask = self.mask if self.mask is not None else np.zeros(1, dtype=np.bool_)
        return (mask, self.mask is not None, self.convert, f(self.mu_water), thr is not None,
                f(0.0 if thr is None else thr), self.window is not None, f(lo), f(hi))


def _offsets(source: _Source, shape, perm) -> list[np.ndarray]:
    """Per output axis t (volume axis perm[t]), the element offsets of padded index x: the nearest voxel."""
    out = []
    for v in perm:
        x = np.clip(np.arange(shape[v] + 2 * PAD) - PAD, 0, shape[v] - 1)
        out.append(np.ascontiguousarray((source.lo[v] + x) * source.strides[v], dtype=np.int64))
    return out


def _build_layout(source: _Source, shape, perm) -> np.ndarray:
    """The kernels' padded copy with voxel axes ``perm`` (contiguous last), read-only."""
    out = empty(tuple(shape[v] + 2 * PAD for v in perm), dtype=np.float32)  # see carmnav._memory
    mask, use_mask, convert, mw, use_thr, thr, use_range, lo, hi = source.params()
    o0, o1, o2 = _offsets(source, shape, perm)
    fill_layout(source.flat, o0, o1, o2, mask, use_mask, convert, mw, use_thr, thr, use_range, lo, hi, out)
    out.setflags(write=False)
    return out


def _read_only(a) -> np.ndarray:
    """A plain read-only ndarray view of ``a`` (a np.memmap's too: the kernels see one array type)."""
    out = np.asarray(a).view(np.ndarray)
    if out.flags.writeable:
        out = out.view()
        out.setflags(write=False)
    return out


def _perm(axis: int | None) -> tuple[int, int, int]:
    if axis is None:
        return (0, 1, 2)
    axis = int(axis)
    return tuple(a for a in range(3) if a != axis) + (axis,)


class DRRVolume:
    """Attenuation ready for ray casting.

    mu : ndarray (I, J, K) float32, 1/mm, cropped to the box of voxels with mu > 0 (plus one voxel); read-only. For
        a volume from :func:`prepare` it is a view of the first layout the kernels built (not contiguous unless
        that layout keeps the stored axis order).
    ct_from_voxel : 4x4 affine of the cropped grid (voxel centres at integers) to the CT frame (RAS+, mm).
    level : pyramid level (0 = full resolution; level L pools about 2^L finest voxels along each axis).
    description : what was kept (mask, thresholds), for reports.

    ``DRRVolume(mu, ct_from_voxel, level, description)`` wraps an array of mu as it is (it is not copied).
    """

    def __init__(self, mu, ct_from_voxel, level: int = 0, description: str = "", *, _source: _Source | None = None,
                 _shape=None):
        if _source is None:
            arr = np.asarray(mu)
            if arr.ndim != 3:
                raise InputError(f"a DRRVolume's mu must be 3D, got shape {arr.shape}")
            flat, strides = _flat(arr)
            _source = _Source(flat, strides, np.zeros(3, dtype=np.int64))
            _shape = arr.shape
            self._mu = arr
        else:
            self._mu = None
        self._source = _source
        self._shape = tuple(int(n) for n in _shape)
        self.ct_from_voxel = np.asarray(ct_from_voxel, dtype=float)
        self.level = int(level)
        self.description = description
        self._cache: dict = {}
        self._lock = threading.RLock()

    def __repr__(self) -> str:
        return f"DRRVolume(shape={self.shape}, level={self.level}, description={self.description!r})"

    @property
    def mu(self) -> np.ndarray:
        if self._mu is None:
            with self._lock:
                if self._mu is None:
                    lays = self.layouts()
                    lay = lays[0] if lays else self.layout(None)
                    self._mu = lay.interior()
        return self._mu

    @property
    def shape(self) -> tuple[int, int, int]:
        return self._shape

    @property
    def spacing(self) -> np.ndarray:
        """Voxel spacing (3,), mm."""
        return np.linalg.norm(self.ct_from_voxel[:3, :3], axis=0)

    @property
    def voxel_from_ct(self) -> np.ndarray:
        v = self._cache.get("voxel_from_ct")
        if v is None:
            v = np.linalg.inv(self.ct_from_voxel)
            self._cache["voxel_from_ct"] = v
        return v

    def layout(self, axis: int | None) -> Layout:
        """The kernels' copy of mu with voxel ``axis`` last (contiguous), padded by ``PAD`` voxels of edge values.

        ``axis=None`` keeps the stored order. Copies are cached (one per axis asked for); see :class:`Layout`.
        The first one of a prepared volume is converted from the CT's HU; the HU is then released.
        """
        perm = _perm(axis)
        key = ("layout", perm)
        with self._lock:
            lay = self._cache.get(key)
            if lay is None:
                lay = self._keep(Layout(_build_layout(self._source, self._shape, perm), perm))
        return lay

    def _keep(self, lay: Layout) -> Layout:
        """Cache ``lay`` (the caller holds the lock). The first layout of a volume converted from the HU becomes
        the source of the later ones: the HU (and mask) are not needed any more."""
        self._cache[("layout", lay.perm)] = lay
        if self._source.convert:
            flat, strides = _flat(lay.mu)
            self._source = _Source(flat, strides[np.argsort(lay.perm)], np.full(3, PAD, dtype=np.int64))
        return lay

    def layouts(self) -> list[Layout]:
        """The layouts made (or adopted) so far, in the order they were: no layout is built by asking."""
        with self._lock:
            return [v for k, v in self._cache.items() if isinstance(k, tuple) and k[0] == "layout"]

    def adopt_layout(self, mu: np.ndarray, perm, prefix: tuple[np.ndarray, np.ndarray] | None = None) -> Layout:
        """Take ``mu`` (and its ``prefix`` tables) as this volume's layout with voxel axes ``perm``, instead of
        building it on first use: arrays a :class:`Layout` of this volume held before, stored and read back (e.g.
        memory-mapped by ``carmnav.registration``'s cache). Renders through it are those of the built layout when
        the arrays are the same (the caller checks that, e.g. by checksums); here their form is checked.

        mu : ``Layout.mu`` for ``perm``: float32, C-contiguous, shape ``shape[perm] + 2 PAD``; made read-only.
        perm : a permutation of (0, 1, 2), ``perm[2]`` the contiguous axis.
        prefix : ``Layout.prefix`` of that mu, (local, blocks) as ``_prepare_kernels.prefix_tables`` makes them for
            its size (float64 local and an empty blocks table up to ``FULL_PREFIX_MAX_VOXELS`` voxels, else float32
            local and float64 blocks), or None (built on first use).
        An existing layout for ``perm`` is kept and returned (renders may have used it already).
        """
        from carmnav.drr._prepare_kernels import _NO_BLOCKS, FULL_PREFIX_MAX_VOXELS, PREFIX_BLOCK

        perm = tuple(int(a) for a in perm)
        if sorted(perm) != [0, 1, 2]:
            raise InputError(f"perm must be a permutation of (0, 1, 2), got {perm}")
        want = tuple(self._shape[v] + 2 * PAD for v in perm)
        mu = _read_only(mu)
        if mu.dtype != np.float32 or mu.shape != want or not mu.flags.c_contiguous:
            raise InputError(f"a stored layout for axes {perm} must be C-contiguous float32 {want}, got "
                             f"{mu.dtype} {mu.shape}")
        lay = Layout(mu, perm)
        if prefix is not None:
            local, blocks = (_read_only(a) for a in prefix)
            if mu.size > FULL_PREFIX_MAX_VOXELS:
                want_p = (np.float32, want, np.float64, want[:2] + (-(-want[2] // PREFIX_BLOCK),))
            else:
                want_p = (np.float64, want, np.float64, _NO_BLOCKS.shape)
                if blocks.size == 0:
                    blocks = _NO_BLOCKS  # the kernels' own empty table: the same compiled specialisation
            got = (local.dtype, local.shape, blocks.dtype, blocks.shape)
            if got != want_p or not (local.flags.c_contiguous and blocks.flags.c_contiguous):
                raise InputError(f"stored prefix tables for axes {perm}: {got}, expected {want_p} (C-contiguous)")
            lay.__dict__["prefix"] = (local, blocks)  # the cached_property's slot
        with self._lock:
            kept = self._cache.get(("layout", perm))
            return kept if kept is not None else self._keep(lay)

    def at_level(self, level: int) -> DRRVolume:
        """The pyramid level ``level`` of this volume (cached): mu averaged over blocks of voxels.

        Each axis is pooled by ``max(1, round(2^level * min_spacing / spacing))`` of the level-0 voxels, so that
        anisotropic volumes become about isotropic before they get coarser along every axis.
        """
        level = int(level)
        if level < 0 or level > MAX_LEVEL:
            raise InputError(f"pyramid level must be between 0 and {MAX_LEVEL}, got {level}")
        if level == self.level:
            return self
        if level < self.level:
            raise InputError(f"this volume is already at level {self.level}; ask the level-0 volume for level {level}")
        key = ("level", level)
        with self._lock:
            out = self._cache.get(key)
            if out is None:
                out = _pool(self, level - self.level, level)
                self._cache[key] = out
        return out


def _pool(vol: DRRVolume, steps: int, level: int) -> DRRVolume:
    """Average-pool ``vol`` by ``steps`` pyramid levels; the result is labelled ``level``."""
    sp = vol.spacing
    f = np.maximum(1, np.round(2.0**steps * sp.min() / sp)).astype(int)
    mu = vol.mu
    n = np.array(mu.shape)
    m = -(-n // f)  # ceil
    pad = [(0, int(p)) for p in m * f - n]
    if any(p[1] for p in pad):
        mu = np.pad(mu, pad, mode="edge")
    pooled = mu.reshape(m[0], f[0], m[1], f[1], m[2], f[2]).mean(axis=(1, 3, 5), dtype=np.float64)
    pooled = np.ascontiguousarray(pooled, dtype=np.float32)
    pooled.setflags(write=False)
    # New voxel i covers old voxels f*i .. f*i + f - 1: its centre is at old index f*i + (f - 1)/2.
    old_from_new = np.eye(4)
    old_from_new[:3, :3] = np.diag(f.astype(float))
    old_from_new[:3, 3] = (f - 1) / 2.0
    return DRRVolume(pooled, vol.ct_from_voxel @ old_from_new, level, f"{vol.description}, level {level}")


def _cache_key(mask, labels, hu_threshold, hu_range, mu_water_per_mm, crop) -> tuple:
    """The options of :func:`prepare` by value (a LabelMap by its content fingerprint, label names order-free), or
    None when they cannot be cached: a mask array (it may change in place) or options prepare() will refuse."""
    if mask is None:
        mask_key = None
    elif isinstance(mask, LabelMap):
        mask_key = ("labelmap", mask.fingerprint)
    else:
        return None
    if isinstance(labels, list | tuple | set | frozenset):
        labels_key = tuple(sorted({repr(x) for x in labels}))
    else:
        labels_key = None if labels is None else (repr(labels),)
    try:
        hr_key = None if hu_range is None else tuple(float(x) for x in hu_range)
        ht_key = None if hu_threshold is None else float(hu_threshold)
        mw_key = float(mu_water_per_mm)
    except (TypeError, ValueError):
        return None
    return ("drr.prepare", mask_key, labels_key, ht_key, hr_key, mw_key, bool(crop))


def _mask_array(volume: Volume, mask, labels) -> np.ndarray | None:
    """A boolean (I, J, K) mask from an array, or from a LabelMap and label names/ids."""
    if mask is None:
        if labels is not None:
            raise LabelError("labels= needs mask= to be a LabelMap")
        return None
    if isinstance(mask, LabelMap):
        if mask.labels.shape != volume.shape or not np.allclose(mask.ct_from_voxel, volume.ct_from_voxel, atol=1e-3):
            raise LabelError(
                f"label map grid {mask.labels.shape} does not match the CT grid {volume.shape}; "
                "resample the labels onto the CT first"
            )
        if labels is None:
            return mask.labels > 0
        m = mask.mask(list(labels) if isinstance(labels, list | tuple | set) else [labels])
        if not m.any():
            raise LabelError(f"labels {labels!r} have no voxel in this label map; present: {mask.present()}")
        return m
    m = np.asarray(mask)
    if m.shape != volume.shape:
        raise InputError(f"mask shape {m.shape} does not match the volume shape {volume.shape}")
    if m.dtype != bool:
        m = m != 0
    return m


def prepare(
    volume: Volume,
    *,
    mask=None,
    labels=None,
    hu_threshold: float | None = None,
    hu_range: tuple[float, float] | None = None,
    mu_water_per_mm: float = MU_WATER_PER_MM,
    crop: bool = True,
    cache: bool = False,
) -> DRRVolume:
    """Attenuation of ``volume`` ready for :func:`carmnav.drr.render`.

    volume : :class:`carmnav.ct.Volume` (HU).
    mask : optional boolean array (I, J, K), or a :class:`LabelMap` (with ``labels``: names or ids to keep;
        without: every labelled voxel). Voxels outside the mask get mu = 0 (render bone only, one vertebra...).
    hu_threshold : voxels below this HU get mu = 0 (Plastimatch's default is -800).
    hu_range : (lo, hi) HU window; voxels outside it get mu = 0 (e.g. (200, 3000) for bone).
    mu_water_per_mm : attenuation of water, 1/mm (mu = mu_water * (1 + HU / 1000), clipped at 0).
    crop : crop to the bounding box of voxels with mu > 0 (plus one voxel), which shortens every ray; the
        rendered image does not change.
    cache : return the preparation kept in ``volume``'s cache (:meth:`carmnav.ct.Volume.cached`) for the same
        options, making it on first use, so that its layouts and pyramid levels are reused too. The key holds
        the options by value and a LabelMap by its content (:attr:`carmnav.ct.LabelMap.fingerprint`); a mask
        given as an array is never cached (it may change in place): it is prepared again.
    """
    if not isinstance(volume, Volume):
        raise InputError(f"prepare() needs a carmnav.ct.Volume, got {type(volume).__name__}")
    key = _cache_key(mask, labels, hu_threshold, hu_range, mu_water_per_mm, crop) if cache else None
    if key is not None:
        return volume.cached(key, lambda: prepare(volume, mask=mask, labels=labels, hu_threshold=hu_threshold,
                                                  hu_range=hu_range, mu_water_per_mm=mu_water_per_mm, crop=crop))
    mw = float(mu_water_per_mm)
    if not np.isfinite(mw) or mw <= 0:
        raise InputError(f"mu_water_per_mm must be a positive number, got {mu_water_per_mm}")
    notes = [f"mu_water {mw:g}/mm"]
    thr = None if hu_threshold is None else float(hu_threshold)
    if thr is not None:
        notes.append(f"HU >= {hu_threshold:g}")
    window = None
    if hu_range is not None:
        lo, hi = (float(x) for x in hu_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise InputError(f"hu_range must be (lo, hi) with lo < hi, got {hu_range}")
        window = (lo, hi)
        notes.append(f"HU in [{lo:g}, {hi:g}]")
    flat, strides = _flat(volume.hu)
    m = _mask_array(volume, mask, labels)
    mask_flat = None
    if m is not None:
        notes.append(f"mask of {int(np.count_nonzero(m))} voxels")
        # a copy (the caller's array may change later), in the HU's memory order so that one offset reads both
        order = "F" if volume.hu.flags.f_contiguous and not volume.hu.flags.c_contiguous else "C"
        mask_flat = np.array(m, dtype=np.bool_, order=order).ravel(order="K")
    source = _Source(flat, strides, np.zeros(3, dtype=np.int64), True, mask_flat, mw, thr, window)
    shape = np.array(volume.shape)
    ct_from_voxel = volume.ct_from_voxel
    if crop:
        mask_arg, use_mask, _, mw32, use_thr, thr32, use_range, lo32, hi32 = source.params()
        order = np.argsort(-strides, kind="stable")  # loop over the axes in memory order: innermost contiguous
        flags = occupied_box(flat, np.ascontiguousarray(strides[order]), np.ascontiguousarray(shape[order]),
                             mask_arg, use_mask, mw32, use_thr, thr32, use_range, lo32, hi32)
        nz = [np.nonzero(flags[int(np.nonzero(order == v)[0][0])])[0] for v in range(3)]
        if any(len(a) == 0 for a in nz):
            raise VolumeFileError(
                f"{volume.name}: no voxel has attenuation after HU conversion, mask and thresholds "
                f"({', '.join(notes)}); nothing to render: check the mask, labels or HU window"
            )
        lo = np.array([max(a[0] - 1, 0) for a in nz])
        hi = np.array([min(a[-1] + 2, n) for a, n in zip(nz, volume.shape, strict=True)])
        source = _Source(flat, strides, lo.astype(np.int64), True, mask_flat, mw, thr, window)
        shape = hi - lo
        shift = np.eye(4)
        shift[:3, 3] = lo
        ct_from_voxel = ct_from_voxel @ shift
    return DRRVolume(None, ct_from_voxel, 0, ", ".join(notes), _source=source, _shape=shape)
