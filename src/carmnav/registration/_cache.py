"""A disk cache of prepared volumes, so that a command run again on the same CT skips reading and preparing it.

What costs time before a registration's first render is the CT itself: the gzip-compressed NIfTI is decoded, HU
are converted to mu and cropped (:func:`carmnav.drr.prepare`), and the volume pyramid's levels are pooled. An entry
holds the result: the cropped mu of level 0 and of the pyramid levels 1 to :data:`CACHED_LEVELS`, each an
uncompressed float32 ``.npy`` file read back with memory mapping (nothing is decoded; pages are read as the
kernels touch them), and ``meta.json`` with what they must be.

- Key: the SHA-256 of the CT file's bytes (a DICOM folder: of its files' names and bytes), of the label map's
  bytes when a mask is used, and of the preparation's parameters (HU threshold, mu of water, label names) and
  :data:`CACHE_VERSION`. A changed CT or parameter is another key: a miss, never a stale hit.
- Written atomically: the entry is built in a temporary folder inside the cache folder and renamed into place, so
  a crash leaves no half-written entry under a key.
- Validated on load: ``meta.json``'s version and key, and each array's shape, dtype and CRC-32 against it. A
  corrupt, truncated or stale entry is removed and rebuilt, never used.
- The cache folder is only ever the one the caller names (``carmnav register --cache DIR``; a user cache folder
  such as :func:`user_cache_dir` is a good choice); nothing is written beside the inputs, and the inputs are only
  read.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav.drr import DRRVolume, prepare
from carmnav.errors import InputError

__all__ = ["CACHE_VERSION", "CACHED_LEVELS", "CacheInfo", "cached_prepared_volume", "file_digest", "user_cache_dir"]

CACHE_VERSION = 1
"""The layout of an entry; an entry of another version is rebuilt."""

CACHED_LEVELS = 4
"""Pyramid levels 1..this are stored beside level 0 (registration uses levels 0-3 on CTs of 0.5-1 mm voxels)."""

_CHUNK = 1 << 22


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/carmnav/prepared`` (default ``~/.cache/carmnav/prepared``): a cache folder in the user's
    home, never beside the data."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "carmnav" / "prepared"


def file_digest(path) -> str:
    """SHA-256 (hex) of a file's bytes, or of a folder's files (relative names and bytes, in sorted order)."""
    path = Path(path)
    h = hashlib.sha256()
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        for p in files:
            h.update(str(p.relative_to(path)).encode() + b"\0")
            _update(h, p)
    else:
        _update(h, path)
    return h.hexdigest()


def _update(h, p: Path) -> None:
    try:
        with open(p, "rb") as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)
    except OSError as e:
        raise InputError(f"{p}: cannot be read ({e.strerror or e})") from None


def _crc(a: np.ndarray) -> int:
    return zlib.crc32(memoryview(np.ascontiguousarray(a)).cast("B"))


@dataclass
class CacheInfo:
    """What the cache did: ``status`` "hit", "miss" (no entry: built and stored) or "rebuilt" (an entry was there
    but invalid: ``reason`` says why); ``key`` (hex), ``path`` of the entry; ``times_s`` per step (digest, load,
    prepare, store)."""

    status: str
    key: str
    path: Path
    reason: str = ""
    times_s: dict = field(default_factory=dict)


class _CachedVolume(DRRVolume):
    """A DRRVolume whose pyramid levels come from the cache entry (memory-mapped) rather than being pooled again;
    levels not stored are pooled as usual. The arrays are the ones :meth:`DRRVolume.at_level` made when the entry
    was written, so every render is the same."""

    def __init__(self, mu, ct_from_voxel, description, levels: dict):
        super().__init__(mu, ct_from_voxel, 0, description)
        self._stored_levels = levels

    def at_level(self, level: int) -> DRRVolume:
        lv = self._stored_levels.get(int(level)) if isinstance(level, int | np.integer) else None
        return lv if lv is not None else super().at_level(level)


def _key(ct_digest: str, params: dict) -> str:
    text = json.dumps({"version": CACHE_VERSION, "ct": ct_digest, "params": params}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _read_entry(path: Path, key: str):
    """The entry's volume, or raise ValueError with the reason it cannot be trusted."""
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"meta.json unreadable ({e})") from None
    if not isinstance(meta, dict) or meta.get("version") != CACHE_VERSION:
        raise ValueError(f"version {meta.get('version') if isinstance(meta, dict) else None!r}, "
                         f"not {CACHE_VERSION}")
    if meta.get("key") != key:
        raise ValueError("key mismatch")
    arrays = {}
    for item in meta.get("arrays", []):
        f = path / item["file"]
        try:
            a = np.load(f, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{item['file']} unreadable ({e})") from None
        if a.dtype != np.dtype(item["dtype"]) or list(a.shape) != list(item["shape"]) or a.ndim != 3:
            raise ValueError(f"{item['file']}: {a.dtype} {list(a.shape)}, expected {item['dtype']} {item['shape']}")
        if _crc(a) != item["crc32"]:
            raise ValueError(f"{item['file']}: checksum mismatch")
        arrays[int(item["level"])] = (a, np.asarray(item["ct_from_voxel"], dtype=float), item["description"])
    if 0 not in arrays:
        raise ValueError("no level 0")
    mu0, aff0, desc0 = arrays.pop(0)
    levels = {lv: DRRVolume(a, aff, lv, d) for lv, (a, aff, d) in arrays.items()}
    return _CachedVolume(mu0, aff0, desc0, levels)


def _write_entry(cache_dir: Path, key: str, dv: DRRVolume, params: dict, source: str) -> Path:
    """Store ``dv`` (and its levels 1..CACHED_LEVELS) under ``key``: built in a temporary folder, then renamed."""
    final = cache_dir / key
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{key[:16]}.", dir=cache_dir))
    except OSError as e:
        raise InputError(f"{cache_dir}: cannot write in the cache folder ({e.strerror or e}); choose another "
                         "--cache folder") from None
    try:
        items = []
        for lv in range(0, CACHED_LEVELS + 1):
            v = dv if lv == 0 else dv.at_level(lv)
            a = np.ascontiguousarray(v.mu, dtype=np.float32)
            name = f"mu_level{lv}.npy"
            np.save(tmp / name, a, allow_pickle=False)
            items.append({"level": lv, "file": name, "dtype": a.dtype.str, "shape": list(a.shape), "crc32": _crc(a),
                          "ct_from_voxel": np.asarray(v.ct_from_voxel, dtype=float).tolist(),
                          "description": v.description})
        meta = {"version": CACHE_VERSION, "key": key, "params": params, "source": source, "arrays": items,
                "what": "carmnav prepared volume (mu 1/mm, cropped; ct_from_voxel RAS mm); safe to delete"}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        if final.exists():
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.rename(tmp, final)
        except OSError:  # another process stored the same key meanwhile: keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"{cache_dir}: cannot store the prepared CT in the cache folder ({e.strerror or e}; an "
                         "entry of this CT takes about 5 bytes per voxel); free space or choose another --cache "
                         "folder") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def cached_prepared_volume(ct_path, cache_dir, *, load_volume=None, labels_path=None, label_names=None,
                           hu_threshold: float | None = -800.0) -> tuple[DRRVolume, CacheInfo]:
    """The prepared volume registration renders (:func:`carmnav.registration.prepared_volume` of the CT at
    ``ct_path``), from the cache folder ``cache_dir`` when a valid entry is there, else prepared and stored.

    ct_path : the CT file (or DICOM folder), only read. cache_dir : the cache folder (created if missing; must not
        be the CT's own folder).
    load_volume : ``f(path) -> carmnav.ct.Volume`` on a miss (default :func:`carmnav.ct.load_volume`).
    labels_path, label_names : a label map file and the names to keep (a masked preparation, e.g. one vertebra);
        both or neither.
    hu_threshold : as :func:`carmnav.drr.prepare` (registration's default -800 HU).
    Returns (DRRVolume, :class:`CacheInfo`). Renders of the cached volume equal those of the freshly prepared one.
    """
    import time

    from carmnav._atomic import ensure_folder
    from carmnav.ct import load_labels
    from carmnav.ct import load_volume as _load_volume

    ct_path = Path(ct_path)
    cache_dir = Path(cache_dir)
    if (labels_path is None) != (label_names is None):
        raise InputError("a masked cached preparation needs both labels_path and label_names")
    if not ct_path.exists():
        raise InputError(f"{ct_path}: CT not found")
    inputs = [ct_path] + ([Path(labels_path)] if labels_path is not None else [])
    for p in inputs:
        folder = p if p.is_dir() else p.parent
        if cache_dir.resolve() == folder.resolve():
            raise InputError(f"{cache_dir}: the cache folder is the input's own folder ({p}); give a folder of its "
                             "own (e.g. ~/.cache/carmnav/prepared)")
    ensure_folder(cache_dir, "cache folder")
    times = {}
    t = time.perf_counter()
    params = {"hu_threshold": None if hu_threshold is None else float(hu_threshold), "mu_water_per_mm": None,
              "labels": None if labels_path is None else file_digest(labels_path),
              "label_names": None if label_names is None else sorted(str(x) for x in label_names)}
    from carmnav.ct import MU_WATER_PER_MM

    params["mu_water_per_mm"] = float(MU_WATER_PER_MM)
    key = _key(file_digest(ct_path), params)
    times["digest"] = time.perf_counter() - t
    entry = cache_dir / key
    reason = ""
    if entry.exists():
        t = time.perf_counter()
        try:
            dv = _read_entry(entry, key)
            times["load"] = time.perf_counter() - t
            return dv, CacheInfo("hit", key, entry, "", times)
        except ValueError as e:
            reason = str(e)
            shutil.rmtree(entry, ignore_errors=True)
    t = time.perf_counter()
    vol = (load_volume or _load_volume)(ct_path)
    times["load"] = time.perf_counter() - t
    t = time.perf_counter()
    if labels_path is not None:
        lab = load_labels(labels_path)
        dv = prepare(vol, mask=lab, labels=list(label_names), hu_threshold=hu_threshold, cache=True)
    else:
        dv = prepare(vol, hu_threshold=hu_threshold, cache=True)
    times["prepare"] = time.perf_counter() - t
    t = time.perf_counter()
    entry = _write_entry(cache_dir, key, dv, params, str(ct_path))
    times["store"] = time.perf_counter() - t
    return dv, CacheInfo("rebuilt" if reason else "miss", key, entry, reason, times)
