"""A volume prepared for rendering: attenuation, crop to the body, ray-axis layouts and pyramid levels.

:func:`prepare` does the per-volume work once (HU to mu, mask, thresholds, crop to the bounding box of the voxels
with mu > 0); the returned :class:`DRRVolume` is immutable as far as the caller sees and keeps its own caches (the
copies laid out with a given voxel axis contiguous, and the coarser pyramid levels), so calling
:func:`carmnav.drr.render` thousands of times on it costs only the ray casting.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from carmnav.ct import MU_WATER_PER_MM, LabelMap, Volume, hu_to_mu
from carmnav.drr._kernels import PAD
from carmnav.errors import InputError, LabelError, VolumeFileError

__all__ = ["DRRVolume", "Layout", "prepare", "MAX_LEVEL"]

MAX_LEVEL = 6


@dataclass(frozen=True, eq=False)
class Layout:
    """A copy of mu for the kernels, with the per-method tables built on first use.

    mu : (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD) float32 with
        ``mu[PAD:-PAD, PAD:-PAD, PAD:-PAD] == volume.mu.transpose(perm)``.
    perm : the axis permutation; ``perm[2]`` is the contiguous axis.
    prefix : (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD + 1) float64 cumulative sums along the contiguous axis,
        ``prefix[a, b, j] = mu[a, b, :j].sum()`` (the "fast" method's column runs).
    cell_first, cell_last : (n0 + 2 PAD, n1 + 2 PAD) int64: for the bilinear cell (a, b) (columns a..a+1 x
        b..b+1 along the contiguous axis), the first and last index with nonzero mu (first > last when all are
        zero). Joseph rays running along the contiguous axis skip the rest, which is exact.
    """

    mu: np.ndarray
    perm: tuple[int, int, int]

    @cached_property
    def prefix(self) -> np.ndarray:
        return _prefix_sums(self.mu)

    @cached_property
    def _spans(self) -> tuple[np.ndarray, np.ndarray]:
        return _occupied_spans(self.mu)

    @property
    def cell_first(self) -> np.ndarray:
        return self._spans[0]

    @property
    def cell_last(self) -> np.ndarray:
        return self._spans[1]


def _prefix_sums(arr: np.ndarray) -> np.ndarray:
    """Cumulative sums along axis 2 with a leading 0: (n0, n1, n2 + 1) float64."""
    out = np.zeros(arr.shape[:2] + (arr.shape[2] + 1,), dtype=np.float64)
    np.cumsum(arr, axis=2, dtype=np.float64, out=out[:, :, 1:])
    out.setflags(write=False)
    return out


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


@dataclass(frozen=True, eq=False)
class DRRVolume:
    """Attenuation ready for ray casting.

    mu : ndarray (I, J, K) float32, 1/mm, C-contiguous, cropped to the box of voxels with mu > 0 (plus one voxel).
    ct_from_voxel : 4x4 affine of the cropped grid (voxel centres at integers) to the CT frame (RAS+, mm).
    level : pyramid level (0 = full resolution; level L pools about 2^L finest voxels along each axis).
    description : what was kept (mask, thresholds), for reports.
    """

    mu: np.ndarray
    ct_from_voxel: np.ndarray
    level: int = 0
    description: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.mu.shape)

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
        """
        if axis is None:
            perm = (0, 1, 2)
        else:
            axis = int(axis)
            perm = tuple(a for a in range(3) if a != axis) + (axis,)
        key = ("layout", perm)
        with self._lock:
            lay = self._cache.get(key)
            if lay is None:
                arr = np.pad(self.mu.transpose(perm), PAD, mode="edge")
                arr = np.ascontiguousarray(arr, dtype=np.float32)
                arr.setflags(write=False)
                lay = Layout(arr, perm)
                self._cache[key] = lay
        return lay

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
    mu = hu_to_mu(volume.hu, mw, threshold_hu=hu_threshold)
    notes = [f"mu_water {mw:g}/mm"]
    if hu_threshold is not None:
        notes.append(f"HU >= {hu_threshold:g}")
    if hu_range is not None:
        lo, hi = (float(x) for x in hu_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise InputError(f"hu_range must be (lo, hi) with lo < hi, got {hu_range}")
        mu[(volume.hu < lo) | (volume.hu > hi)] = 0.0
        notes.append(f"HU in [{lo:g}, {hi:g}]")
    m = _mask_array(volume, mask, labels)
    if m is not None:
        mu[~m] = 0.0
        notes.append(f"mask of {int(m.sum())} voxels")
    ct_from_voxel = volume.ct_from_voxel
    if crop:
        nz = np.nonzero(mu.any(axis=(1, 2)))[0], np.nonzero(mu.any(axis=(0, 2)))[0], np.nonzero(mu.any(axis=(0, 1)))[0]
        if any(len(a) == 0 for a in nz):
            raise VolumeFileError(
                f"{volume.name}: no voxel has attenuation after HU conversion, mask and thresholds "
                f"({', '.join(notes)}); nothing to render: check the mask, labels or HU window"
            )
        lo = np.array([max(a[0] - 1, 0) for a in nz])
        hi = np.array([min(a[-1] + 2, n) for a, n in zip(nz, mu.shape, strict=True)])
        mu = mu[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        shift = np.eye(4)
        shift[:3, 3] = lo
        ct_from_voxel = ct_from_voxel @ shift
    mu = np.ascontiguousarray(mu, dtype=np.float32)
    mu.setflags(write=False)
    return DRRVolume(mu, ct_from_voxel, 0, ", ".join(notes))
