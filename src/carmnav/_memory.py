"""Large arrays without transparent-huge-page advice.

NumPy advises the kernel to back every array of 4 MB or more with transparent huge pages
(``madvise(MADV_HUGEPAGE)``). Where the kernel's THP defrag policy is ``madvise`` (a common default), each first
touch of such an array may compact memory to find a free 2 MB page; on the virtual machines this project is
developed and tested on, a 560 MB float32 array then took 2 to 8 s to fill instead of 0.2 to 0.5 s (system time,
measured with ``benchmarks/memory.py``). A CT volume, its DRR layout copy and its prefix sums are arrays of that
size, filled once and read sequentially, where huge pages buy little. :func:`empty` gives such arrays from an
anonymous memory map with no advice (ordinary 4 kB pages, zero-filled by the kernel); :func:`numpy_hugepages`
switches NumPy's own advice for the whole process (the ``carmnav`` command turns it off unless the user set
``NUMPY_MADVISE_HUGEPAGE``, NumPy's own switch).
"""

from __future__ import annotations

import mmap

import numpy as np

LARGE_BYTES = 32 << 20
"""Arrays of at least this many bytes come from :func:`empty`'s own memory map; smaller ones from ``np.empty``."""


def empty(shape, dtype=np.float32, order: str = "C") -> np.ndarray:
    """An uninitialised array like ``np.empty(shape, dtype, order=order)``; when it holds :data:`LARGE_BYTES` or
    more, its memory is an anonymous map without huge-page advice (zero-filled, released with the array)."""
    dtype = np.dtype(dtype)
    shape = tuple(int(n) for n in np.atleast_1d(shape))
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if nbytes < LARGE_BYTES:
        return np.empty(shape, dtype=dtype, order=order)
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    flat = np.frombuffer(buf, dtype=dtype, count=nbytes // dtype.itemsize)
    return flat.reshape(shape, order=order)


def numpy_hugepages(enabled: bool) -> bool:
    """Turn NumPy's transparent-huge-page advice for new arrays on or off for this process (NumPy's
    ``_set_madvise_hugepage``); returns the previous setting, or ``enabled`` when this NumPy has no such switch."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    setter = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:
        return enabled
    return bool(setter(bool(enabled)))
