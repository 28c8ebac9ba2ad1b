"""Helpers shared by the cache tests."""

import mmap

import numpy as np


def is_mapped(a) -> bool:
    """Whether the array's memory is a mapped file (np.asarray of a np.memmap is a plain view of the mmap)."""
    while a is not None:
        if isinstance(a, np.memmap | mmap.mmap):
            return True
        a = getattr(a, "base", None)
    return False
