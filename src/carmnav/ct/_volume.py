"""The ``Volume`` and ``LabelMap`` types: a 3D array on a grid placed in the CT frame (RAS+, mm)."""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from carmnav.errors import LabelError, VolumeFileError

__all__ = ["Volume", "LabelMap", "validate_affine", "CACHE_ENTRIES"]

CACHE_ENTRIES = 8
"""How many derived objects (e.g. prepared DRR volumes) a :class:`Volume` keeps; the least recently used go."""


def validate_affine(ct_from_voxel, source: str = "volume") -> np.ndarray:
    """Check a 4x4 voxel-to-CT affine (finite, invertible, affine last row) and return it as float64."""
    a = np.asarray(ct_from_voxel, dtype=float)
    if a.shape != (4, 4):
        raise VolumeFileError(f"{source}: affine must be 4x4, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise VolumeFileError(f"{source}: affine contains NaN or infinite values; fix the file's header")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise VolumeFileError(f"{source}: affine last row must be [0, 0, 0, 1]")
    det = np.linalg.det(a[:3, :3])
    if abs(det) < 1e-9:
        raise VolumeFileError(
            f"{source}: affine is singular (determinant {det:.3g}): zero voxel spacing or repeated axes; "
            "fix the file's header (pixdim / direction cosines)"
        )
    return a


@dataclass(frozen=True, eq=False)
class Volume:
    """A CT volume.

    hu : ndarray (I, J, K), float32 Hounsfield units, indexed by voxel (i, j, k).
    ct_from_voxel : 4x4 affine mapping voxel indices (centres at integers) to the CT frame (RAS+, mm),
        direction cosines included.

    The volume owns one cache of objects derived from it (:meth:`cached`): other packages store and find them
    there by a key that describes their inputs by content, never by object identity.
    """

    hu: np.ndarray
    ct_from_voxel: np.ndarray
    name: str = "volume"
    _cache: OrderedDict = field(default_factory=OrderedDict, init=False, repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False, compare=False)

    def __post_init__(self):
        hu = np.asarray(self.hu)
        if hu.ndim != 3:
            raise VolumeFileError(f"{self.name}: a CT volume must be 3D, got {hu.ndim}D data of shape {hu.shape}")
        if hu.size == 0 or min(hu.shape) < 1:
            raise VolumeFileError(f"{self.name}: the volume is empty (shape {hu.shape})")
        if not (np.issubdtype(hu.dtype, np.number) or hu.dtype == bool) or np.iscomplexobj(hu):
            raise VolumeFileError(f"{self.name}: voxel type {hu.dtype} is not a real number type")
        hu = hu.astype(np.float32, copy=False)
        # One pass, no temporary: a float64 sum of float32 values cannot overflow, and is finite iff all are.
        if not np.isfinite(hu.sum(dtype=np.float64)):
            n_bad = int(np.count_nonzero(~np.isfinite(hu)))
            raise VolumeFileError(
                f"{self.name}: {n_bad} voxels are NaN or infinite; replace them (e.g. by -1000 HU) before use"
            )
        hu.setflags(write=False)
        object.__setattr__(self, "hu", hu)
        object.__setattr__(self, "ct_from_voxel", validate_affine(self.ct_from_voxel, self.name))

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.hu.shape)

    def cached(self, key: Hashable, make: Callable[[], Any]) -> Any:
        """The object derived from this volume under ``key``, made by ``make()`` on first use.

        ``key`` must describe every input of ``make`` by value (numbers, strings, tuples, content fingerprints
        such as :attr:`LabelMap.fingerprint`), never by ``id()``: an id is reused once its object is collected.
        At most :data:`CACHE_ENTRIES` objects are kept (least recently used dropped). Thread-safe.
        """
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        value = make()
        with self._lock:
            value = self._cache.setdefault(key, value)
            self._cache.move_to_end(key)
            while len(self._cache) > CACHE_ENTRIES:
                self._cache.popitem(last=False)
        return value

    def cache_keys(self) -> list:
        """The keys :meth:`cached` holds now, least recently used first (for tests and diagnostics)."""
        with self._lock:
            return list(self._cache)

    @property
    def spacing(self) -> np.ndarray:
        """Voxel spacing (3,), mm, along i, j, k."""
        return np.linalg.norm(self.ct_from_voxel[:3, :3], axis=0)

    @property
    def voxel_from_ct(self) -> np.ndarray:
        return np.linalg.inv(self.ct_from_voxel)

    def corners_ct(self) -> np.ndarray:
        """(8, 3) CT-frame positions of the outer voxel faces' corners (the volume's box)."""
        n = np.array(self.shape, dtype=float)
        ijk = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=float)
        ijk = ijk * n - 0.5
        from carmnav.geometry import apply  # here, not at import: carmnav.ct stays free of geometry's scipy

        return apply(self.ct_from_voxel, ijk)

    def centre_ct(self) -> np.ndarray:
        """The CT-frame centre of the volume's box, mm."""
        c = (np.array(self.shape, dtype=float) - 1) / 2
        from carmnav.geometry import apply

        return apply(self.ct_from_voxel, c)

    def orientation_code(self) -> str:
        """Three letters (e.g. "RAS", "LAS") naming the CT direction each voxel axis points to."""
        letters = (("L", "R"), ("P", "A"), ("I", "S"))
        out = []
        for col in self.ct_from_voxel[:3, :3].T:
            ax = int(np.argmax(np.abs(col)))
            out.append(letters[ax][1] if col[ax] > 0 else letters[ax][0])
        return "".join(out)


@dataclass(frozen=True, eq=False)
class LabelMap:
    """An integer label volume on a grid, with names.

    labels : ndarray (I, J, K) of non-negative integers (0 = background).
    ct_from_voxel : 4x4 affine as for :class:`Volume`.
    names : dict id -> structure name (e.g. 29 -> "vertebrae_L3").
    """

    labels: np.ndarray
    ct_from_voxel: np.ndarray
    names: dict[int, str] = field(default_factory=dict)

    def __post_init__(self):
        lab = np.asarray(self.labels)
        if lab.ndim != 3:
            raise VolumeFileError(f"a label map must be 3D, got shape {lab.shape}")
        if not np.issubdtype(lab.dtype, np.integer):
            if not np.all(np.isfinite(lab)) or not np.all(lab == np.round(lab)):
                raise VolumeFileError("label map values must be integers")
            lab = lab.astype(np.int32)
        lab.setflags(write=False)
        object.__setattr__(self, "labels", lab)
        object.__setattr__(self, "ct_from_voxel", validate_affine(self.ct_from_voxel, "label map"))
        object.__setattr__(self, "names", {int(k): str(v) for k, v in self.names.items()})

    @cached_property
    def fingerprint(self) -> str:
        """A digest (hex) of the label array (dtype, shape, bytes), the affine and the names: equal for label maps
        of equal content, different (up to SHA-256 collisions) otherwise. Computed once: ``labels`` is read-only."""
        h = hashlib.sha256()
        lab = np.ascontiguousarray(self.labels)
        h.update(f"{lab.dtype.str}{lab.shape}".encode())
        h.update(memoryview(lab).cast("B"))
        h.update(np.ascontiguousarray(self.ct_from_voxel, dtype=np.float64).tobytes())
        h.update(repr(sorted(self.names.items())).encode())
        return h.hexdigest()

    def id_of(self, name: str) -> int:
        """Label id of a structure name; raises :class:`LabelError` listing close names when unknown."""
        for k, v in self.names.items():
            if v == name:
                return k
        import difflib

        close = difflib.get_close_matches(name, list(self.names.values()), n=5, cutoff=0.5)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise LabelError(f"unknown label name {name!r} ({len(self.names)} names known).{hint}")

    def mask(self, name_or_ids) -> np.ndarray:
        """Boolean (I, J, K) mask of one name, one id, or a list of them."""
        items = name_or_ids if isinstance(name_or_ids, list | tuple | set) else [name_or_ids]
        ids = [self.id_of(x) if isinstance(x, str) else int(x) for x in items]
        return np.isin(self.labels, ids)

    def present(self) -> dict[int, str]:
        """Names of the labels that have at least one voxel."""
        ids = np.unique(self.labels)
        return {int(i): self.names.get(int(i), f"label_{int(i)}") for i in ids if i != 0}
