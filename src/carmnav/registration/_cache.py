"""A disk cache of prepared volumes, so that a command run again on the same CT skips reading and preparing it.

What costs time before a registration's first render is the CT itself: the gzip-compressed NIfTI is decoded, HU
are converted to mu and cropped (:func:`carmnav.drr.prepare`), and the volume pyramid's levels are pooled. An entry
holds the result: the cropped mu of level 0 and of the pyramid levels 1 to :data:`CACHED_LEVELS`, each an
uncompressed float32 ``.npy`` file read back with memory mapping (nothing is decoded; pages are read as the
kernels touch them), and ``meta.json`` with what they must be.

- Key: the SHA-256 of the CT file's bytes (a DICOM folder: of its files' names and bytes), of the label map's
  bytes and its name table's (``labels.csv`` beside it) when a mask is used, and of the preparation's parameters
  (HU threshold, mu of water, label names) and :data:`CACHE_VERSION`. A changed CT or parameter is another key: a
  miss, never a stale hit.
- Written atomically: the entry is built in a temporary folder inside the cache folder and renamed into place, so
  a crash leaves no half-written entry under a key.
- Validated on load: ``meta.json``'s version and key, and each array's shape, dtype and CRC-32 against it (per
  32 MiB chunk in entries written since the layouts were added, checked over two threads). A corrupt, truncated
  or stale entry is removed and rebuilt, never used.
- Layouts (:func:`store_layouts`, ``<entry>/layouts/<name>/``): after a run, the kernels' padded copies of mu
  with a ray axis contiguous, and their prefix sums, that the run's renders used, so that the next hit adopts
  them memory-mapped (:meth:`carmnav.drr.DRRVolume.adopt_layout`) instead of building them; each is checked
  (CRC-32 per 32 MiB, over two threads) when a render first asks for it, and a damaged one is removed and built
  again. An entry without layouts (an older one) works as before and gets them after its next run.
- ROIs (:func:`cached_roi`, ``roi-<key>.json``): the box of a label that ``carmnav register --roi`` needs, keyed
  by the label map's and its name table's bytes and the name, so that a hit reads no label map.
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

__all__ = ["CACHE_VERSION", "CACHED_LEVELS", "LAYOUT_VERSION", "ROI_VERSION", "STORED_PREFIX_MAX_BYTES", "CacheInfo",
           "cached_prepared_volume", "cached_roi", "check_cache_folder", "file_digest", "label_digest",
           "store_layouts", "user_cache_dir"]

CACHE_VERSION = 1
"""The layout of an entry; an entry of another version is rebuilt."""

CACHED_LEVELS = 4
"""Pyramid levels 1..this are stored beside level 0 (registration uses levels 0-3 on CTs of 0.5-1 mm voxels)."""

ROI_VERSION = 1
"""The layout of a stored ROI (``roi-<key>.json``); a file of another version is rebuilt."""

_ROI_ARRAYS = ("centre_ct", "axes_ct", "std_mm", "bbox_min_ct", "bbox_max_ct")

LAYOUT_VERSION = 1
"""The layout of a stored kernel layout (``<entry>/layouts/<name>/``); one of another version is removed."""

STORED_PREFIX_MAX_BYTES = 128 << 20
"""Prefix tables larger than this (bytes) are not stored with their layout (the chest CT's level 0: 259 MB)."""

_LAYOUTS = "layouts"
_CRC_CHUNK = 1 << 25  # bytes per CRC-32 of a stored layout (checked in parallel)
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


def label_digest(path) -> str:
    """SHA-256 (hex) of a label map file and of the name table :func:`carmnav.ct.load_labels` reads with it (the
    ``labels.csv`` beside it, or its absence): a renamed label changes what a name selects, so it changes the
    digest."""
    path = Path(path)
    table = path.parent / "labels.csv"
    text = json.dumps({"labels": file_digest(path), "table": file_digest(table) if table.is_file() else None})
    return hashlib.sha256(text.encode()).hexdigest()


def _crc(a: np.ndarray) -> int:
    return zlib.crc32(memoryview(np.ascontiguousarray(a)).cast("B"))


@dataclass
class CacheInfo:
    """What the cache did: ``status`` "hit", "miss" (no entry: built and stored) or "rebuilt" (an entry was there
    but invalid: ``reason`` says why); ``key`` (hex), ``path`` of the entry; ``times_s`` per step (digest, load,
    prepare, store); ``layouts``: how many stored layouts the entry holds (:func:`store_layouts`; adopted when a
    render asks for one), ``notes``: the stored layouts removed as malformed, and why."""

    status: str
    key: str
    path: Path
    reason: str = ""
    times_s: dict = field(default_factory=dict)
    layouts: int = 0
    notes: str = ""


class _StoredLayouts:
    """Mixin of the cached volumes: :meth:`layout` first adopts the layout stored in the entry for those axes
    (its checksums checked then, so a hit reads only the layouts a run uses), else builds it as usual. A damaged
    stored layout is removed and built instead (noted in ``log["dropped"]``)."""

    def _init_stored(self, log: dict):
        self._stored: dict = {}  # perm -> loader: () -> (mu, prefix or None) or None when damaged
        self._log = log

    def layout(self, axis):
        from carmnav.drr._prepare import _perm  # the axes DRRVolume.layout uses

        perm = _perm(axis)
        load = self._stored.pop(perm, None)
        if load is not None:
            arrays = load()
            if arrays is not None:
                self.adopt_layout(arrays[0], perm, arrays[1])
                self._log["adopted"] += 1
        return super().layout(axis)


class _CachedLevel(_StoredLayouts, DRRVolume):
    """A stored pyramid level (memory-mapped mu) with its stored layouts."""

    def __init__(self, mu, ct_from_voxel, level, description, log: dict):
        super().__init__(mu, ct_from_voxel, level, description)
        self._init_stored(log)


class _CachedVolume(_StoredLayouts, DRRVolume):
    """A DRRVolume whose pyramid levels come from the cache entry (memory-mapped) rather than being pooled again;
    levels not stored are pooled as usual. The arrays are the ones :meth:`DRRVolume.at_level` made when the entry
    was written, so every render is the same; so are the stored layouts (:func:`store_layouts`)."""

    def __init__(self, mu, ct_from_voxel, description, levels: dict, log: dict):
        super().__init__(mu, ct_from_voxel, 0, description)
        self._init_stored(log)
        self._stored_levels = levels
        self.cache_log = log  # {"adopted": stored layouts used, "dropped": [notes on damaged ones removed]}

    def at_level(self, level: int) -> DRRVolume:
        lv = self._stored_levels.get(int(level)) if isinstance(level, int | np.integer) else None
        return lv if lv is not None else super().at_level(level)


def _key(ct_digest: str, params: dict) -> str:
    text = json.dumps({"version": CACHE_VERSION, "ct": ct_digest, "params": params}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _check_crcs(tasks) -> list[bool]:
    """Per (array, expected CRC-32, byte range) task whether the CRC matches, over up to two threads (zlib
    releases the GIL: the checks take about half the time on two cores)."""
    from concurrent.futures import ThreadPoolExecutor

    def one(task):
        a, want, lo, hi = task
        return zlib.crc32(memoryview(a).cast("B")[lo:hi]) == want

    if len(tasks) < 2:
        return [one(t) for t in tasks]
    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        return list(pool.map(one, tasks))


def _crc_tasks(a: np.ndarray, item: dict) -> list:
    """The CRC checks of one stored array: per 32 MiB chunk (``crc32_chunks``) or whole (``crc32``)."""
    a = np.ascontiguousarray(a)
    if "crc32_chunks" in item:
        return [(a, int(c), j * _CRC_CHUNK, (j + 1) * _CRC_CHUNK) for j, c in enumerate(item["crc32_chunks"])]
    return [(a, int(item["crc32"]), 0, None)]


def _read_entry(path: Path, key: str):
    """The entry's volume, or raise ValueError with the reason it cannot be trusted. Its stored layouts are
    registered on the volumes, to be checked and adopted when a render first asks for them. Returns (volume,
    number of stored layouts, notes on the ones removed as malformed)."""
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
    tasks, owners = [], []
    for item in meta.get("arrays", []):
        f = path / item["file"]
        try:
            a = np.load(f, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{item['file']} unreadable ({e})") from None
        if a.dtype != np.dtype(item["dtype"]) or list(a.shape) != list(item["shape"]) or a.ndim != 3:
            raise ValueError(f"{item['file']}: {a.dtype} {list(a.shape)}, expected {item['dtype']} {item['shape']}")
        t = _crc_tasks(a, item)
        tasks += t
        owners += [item["file"]] * len(t)
        arrays[int(item["level"])] = (a, np.asarray(item["ct_from_voxel"], dtype=float), item["description"])
    if 0 not in arrays:
        raise ValueError("no level 0")
    for o, good in zip(owners, _check_crcs(tasks), strict=True):
        if not good:
            raise ValueError(f"{o}: checksum mismatch")
    shapes = {lv: a.shape for lv, (a, _, _) in arrays.items()}
    log = {"adopted": 0, "dropped": []}
    mu0, aff0, desc0 = arrays.pop(0)
    levels = {lv: _CachedLevel(a, aff, lv, d, log) for lv, (a, aff, d) in arrays.items()}
    dv = _CachedVolume(mu0, aff0, desc0, levels, log)
    stored, notes = _open_layouts(path, key, shapes)
    for name, lay in stored.items():
        vol = dv if lay["level"] == 0 else levels[lay["level"]]
        vol._stored[lay["perm"]] = _loader(path / _LAYOUTS / name, lay, log)
    return dv, len(stored), notes


def _loader(folder: Path, lay: dict, log: dict):
    """The deferred check of one stored layout: its arrays if every CRC matches, else None (the sub-entry is
    removed: the layout is built again, and stored again after the run)."""

    def load():
        ok = _check_crcs(lay["crcs"])
        if all(ok):
            return lay["mu"], lay["prefix"]
        shutil.rmtree(folder, ignore_errors=True)
        log["dropped"].append(f"layout {folder.name}: checksum mismatch (removed)")
        return None

    return load


def _open_layouts(path: Path, key: str, shapes: dict):
    """The layout sub-entries of the entry at ``path`` whose meta.json, files, dtypes and shapes are right
    (checksums are checked when a render asks for the layout): {name: {"level", "perm", "mu", "prefix" (None when
    not stored), "crcs"}}, and notes on the ones removed."""
    from carmnav.drr._kernels import PAD
    from carmnav.drr._prepare_kernels import FULL_PREFIX_MAX_VOXELS, PREFIX_BLOCK

    out, notes = {}, []
    folder = path / _LAYOUTS
    if not folder.is_dir():
        return out, notes
    for sub in sorted(folder.iterdir()):
        if sub.name.startswith("."):
            continue  # the temporary folder of a store in progress (or interrupted)
        try:
            meta = json.loads((sub / "meta.json").read_text())
            if meta.get("version") != LAYOUT_VERSION or meta.get("key") != key:
                raise ValueError("another version or key")
            level, perm = int(meta["level"]), tuple(int(x) for x in meta["perm"])
            if level not in shapes or sorted(perm) != [0, 1, 2]:
                raise ValueError(f"level {level} / axes {perm} not in this entry")
            want = tuple(shapes[level][v] + 2 * PAD for v in perm)
            n = int(np.prod(want))
            blocked = n > FULL_PREFIX_MAX_VOXELS
            forms = {"mu": (np.float32, want), "prefix_local": (np.float32 if blocked else np.float64, want),
                     "prefix_blocks": (np.float64, want[:2] + (-(-want[2] // PREFIX_BLOCK),))}
            got, crcs = {}, []
            for item in meta["files"]:
                role = item["role"]
                a = np.load(sub / item["file"], mmap_mode="r", allow_pickle=False)
                if role not in forms or (a.dtype, a.shape) != (np.dtype(forms[role][0]), forms[role][1]):
                    raise ValueError(f"{item['file']}: {a.dtype} {a.shape}, not a {role} of this level")
                got[role] = a
                crcs += _crc_tasks(a, item)
            if "mu" not in got or (blocked and "prefix_local" in got) != ("prefix_blocks" in got):
                raise ValueError("files missing")
            prefix = None
            if "prefix_local" in got:
                prefix = (got["prefix_local"], got.get("prefix_blocks", np.zeros((1, 1, 0))))
        except (OSError, ValueError, KeyError, TypeError) as e:
            shutil.rmtree(sub, ignore_errors=True)
            notes.append(f"layout {sub.name}: {e} (removed)")
            continue
        out[sub.name] = {"level": level, "perm": perm, "mu": got["mu"], "prefix": prefix, "crcs": crcs}
    return out, notes


def _chunk_crcs(a: np.ndarray) -> list[int]:
    b = memoryview(np.ascontiguousarray(a)).cast("B")
    return [zlib.crc32(b[i:i + _CRC_CHUNK]) for i in range(0, max(len(b), 1), _CRC_CHUNK)]


def store_layouts(dv: DRRVolume, info: CacheInfo) -> dict:
    """Add to the cache entry of ``info`` the kernels' layouts (padded copies of mu with a ray axis contiguous)
    and their "fast"-method prefix tables that ``dv`` (the volume :func:`cached_prepared_volume` returned with
    ``info``) and its stored pyramid levels built during a run, so that the next hit adopts them
    (:meth:`carmnav.drr.DRRVolume.adopt_layout`, memory-mapped) instead of building them again. Only layouts a
    "fast" render used are stored (those whose prefix tables were made: registration renders with that method;
    not, e.g., the copy made when the entry was written).

    Each layout is a sub-entry ``layouts/L<level>_p<perm>/`` (mu.npy float32, prefix_local.npy float64, or
    float32 with prefix_blocks.npy float64 above 2^25 voxels, and meta.json with the entry's key, shapes, dtypes
    and CRC-32s per 32 MiB): written in a temporary folder and renamed, checked on load like the entry's arrays
    when a render first asks for that layout (a damaged one is removed and built again; the entry stays). Prefix
    tables above :data:`STORED_PREFIX_MAX_BYTES` are not stored (built on use: they are cheaper to make than to
    read and check). About 12 bytes per padded voxel with float64 sums, 4 without: on the chest CT level 0 with one
    axis 130 MB, level 1 99 MB, level 2 26 MB. Nothing is stored outside the entry; a full disk leaves the entry
    as it was. Returns {"stored": [names], "bytes": n, "adopted": stored layouts this run used, "dropped": notes on
    damaged ones removed, "time_s": t, "error": message or ""}.
    """
    import time

    t0 = time.perf_counter()
    _check_same_volume(dv, Path(info.path))
    log = getattr(dv, "cache_log", {"adopted": 0, "dropped": []})
    out = {"stored": [], "bytes": 0, "adopted": log["adopted"], "dropped": list(log["dropped"]), "time_s": 0.0,
           "error": ""}
    folder = Path(info.path) / _LAYOUTS
    for level in range(0, CACHED_LEVELS + 1):
        vol = dv if level == 0 else dv.at_level(level)  # made already (stored or pooled when the entry was)
        for lay in vol.layouts():
            name = f"L{level}_p{''.join(map(str, lay.perm))}"
            # only layouts a "fast" render used (it made their prefix tables), not e.g. the one made to read mu
            if "prefix" not in lay.__dict__ or (folder / name).exists():
                continue
            with_prefix = sum(a.nbytes for a in lay.prefix) <= STORED_PREFIX_MAX_BYTES
            try:
                out["bytes"] += _write_layout(folder, name, info.key, level, lay, with_prefix)
                out["stored"].append(name)
            except OSError as e:
                out["error"] = f"layout {name} not stored ({e.strerror or e})"
                break
    out["time_s"] = time.perf_counter() - t0
    return out


def _check_same_volume(dv: DRRVolume, entry: Path) -> None:
    """Refuse to store the layouts of a volume that is not the entry's (another grid or level 0 placement)."""
    try:
        meta = json.loads((entry / "meta.json").read_text())
        item = next(a for a in meta["arrays"] if int(a["level"]) == 0)
    except (OSError, ValueError, KeyError, StopIteration) as e:
        raise InputError(f"{entry}: not a cache entry ({e})") from None
    if list(dv.shape) != list(item["shape"]) or not np.array_equal(dv.ct_from_voxel, item["ct_from_voxel"]):
        raise InputError(f"{entry}: this volume ({list(dv.shape)}) is not the one the entry holds "
                         f"({item['shape']}); store the layouts of the volume cached_prepared_volume returned with it")


def _write_layout(folder: Path, name: str, key: str, level: int, lay, with_prefix: bool) -> int:
    """One layout sub-entry, written in a temporary folder and renamed (another process's copy wins). Bytes."""
    folder.mkdir(exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=folder))
    try:
        files, n = [], 0
        parts = [("mu", lay.mu)]
        if with_prefix:
            local, blocks = lay.prefix
            parts += [("prefix_local", local)] + ([("prefix_blocks", blocks)] if blocks.size else [])
        for role, a in parts:
            a = np.ascontiguousarray(a)
            np.save(tmp / f"{role}.npy", a, allow_pickle=False)
            files.append({"role": role, "file": f"{role}.npy", "dtype": a.dtype.str, "shape": list(a.shape),
                          "crc32_chunks": _chunk_crcs(a)})
            n += a.nbytes
        meta = {"version": LAYOUT_VERSION, "key": key, "level": level, "perm": list(lay.perm), "files": files,
                "what": "carmnav layout of a prepared volume (padded mu, prefix sums); safe to delete"}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        try:
            os.rename(tmp, folder / name)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            return 0
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return n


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
                          "crc32_chunks": _chunk_crcs(a),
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


def check_cache_folder(cache_dir, inputs) -> Path:
    """Refuse a cache folder that is one of the ``inputs``' own folders (a file's parent, or a DICOM folder itself)
    or that a file stands in the way of (:class:`~carmnav.errors.InputError`); creates nothing. Returns the
    folder as a Path."""
    from carmnav._atomic import ensure_folder

    cache_dir = Path(cache_dir)
    for p in map(Path, inputs):
        folder = p if p.is_dir() else p.parent
        if cache_dir.resolve() == folder.resolve():
            raise InputError(f"{cache_dir}: the cache folder is the input's own folder ({p}); give a folder of its "
                             "own (e.g. ~/.cache/carmnav/prepared)")
    return ensure_folder(cache_dir, "cache folder", create=False)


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
    check_cache_folder(cache_dir, [ct_path] + ([Path(labels_path)] if labels_path is not None else []))
    ensure_folder(cache_dir, "cache folder")
    times = {}
    t = time.perf_counter()
    params = {"hu_threshold": None if hu_threshold is None else float(hu_threshold), "mu_water_per_mm": None,
              "labels": None if labels_path is None else label_digest(labels_path),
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
            dv, n_layouts, notes = _read_entry(entry, key)
            times["load"] = time.perf_counter() - t
            return dv, CacheInfo("hit", key, entry, "", times, n_layouts, "; ".join(notes))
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


def _roi_key(labels_digest: str, name) -> str:
    text = json.dumps({"what": "roi", "version": ROI_VERSION, "labels": labels_digest, "name": repr(name)},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _read_roi(path: Path, key: str):
    """The stored :class:`carmnav.ct.ROI`, or raise ValueError with the reason it cannot be trusted."""
    from carmnav.ct import ROI

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path.name} unreadable ({e})") from None
    if not isinstance(data, dict) or data.get("version") != ROI_VERSION or data.get("key") != key:
        raise ValueError(f"{path.name}: another version or key")
    try:
        r = data["roi"]
        arrays = {k: np.asarray(r[k], dtype=np.float64) for k in _ROI_ARRAYS}
        out = ROI(name=str(r["name"]), n_voxels=int(r["n_voxels"]), volume_mm3=float(r["volume_mm3"]), **arrays)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path.name}: malformed ({e})") from None
    shapes = {"axes_ct": (3, 3)}
    if any(getattr(out, k).shape != shapes.get(k, (3,)) or not np.all(np.isfinite(getattr(out, k)))
           for k in _ROI_ARRAYS) or out.n_voxels < 1:
        raise ValueError(f"{path.name}: malformed arrays")
    return out


def cached_roi(labels_path, name, cache_dir):
    """:func:`carmnav.ct.roi` of label ``name`` in the label map file ``labels_path``, from the cache folder
    ``cache_dir`` when stored there, else computed (reading the label map) and stored.

    The ROI is keyed by :func:`label_digest` (the label map's bytes and its name table's), the name and
    :data:`ROI_VERSION`, stored as
    ``roi-<key>.json`` (written atomically; every float is written with Python's shortest round-trip repr, so the
    ROI read back equals the computed one bit for bit). A hit reads neither the label map nor its voxels. An
    unreadable or malformed file is replaced.
    Returns (ROI, status "hit" or "miss"). Unknown or absent labels raise as :func:`carmnav.ct.roi` does (nothing
    is stored).
    """
    from carmnav._atomic import atomic_write, ensure_folder
    from carmnav.ct import load_labels, roi

    labels_path, cache_dir = Path(labels_path), Path(cache_dir)
    if not labels_path.is_file():
        raise InputError(f"{labels_path}: label map not found")
    check_cache_folder(cache_dir, [labels_path])
    key = _roi_key(label_digest(labels_path), name)
    path = cache_dir / f"roi-{key}.json"
    if path.is_file():
        try:
            return _read_roi(path, key), "hit"
        except ValueError:
            pass  # rebuilt below, and the file replaced
    r = roi(load_labels(labels_path), name)
    data = {"version": ROI_VERSION, "key": key, "source": str(labels_path), "label": repr(name),
            "what": "carmnav ROI of a label map (carmnav.ct.roi; CT frame RAS mm); safe to delete",
            "roi": {"name": r.name, "n_voxels": int(r.n_voxels), "volume_mm3": float(r.volume_mm3),
                    **{k: np.asarray(getattr(r, k), dtype=np.float64).tolist() for k in _ROI_ARRAYS}}}
    ensure_folder(cache_dir, "cache folder")
    try:
        atomic_write(path, lambda p: Path(p).write_text(json.dumps(data)), suffix=".json")
    except OSError as e:
        raise InputError(f"{cache_dir}: cannot store the ROI in the cache folder ({e.strerror or e}); free space "
                         "or choose another --cache folder") from None
    return r, "miss"
