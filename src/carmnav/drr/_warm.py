"""Load the compiled kernels of a first DRR ahead of it, e.g. on a thread while the CT is still being read.

A fresh process loads each numba kernel from numba's on-disk cache (or compiles it) on its first call, about
0.2 s in all for the kernels of a first "fast" DRR from HU. :func:`load_kernels` makes those first calls on a
tiny volume with the argument types of the real path (a read-only float32 HU array, the crop box pass, the layout
fill, both formats of the cumulative sums, and the ray caster with both kinds of tables), so that the first real
render finds every specialisation loaded. ``tests/drr/test_drr_warm.py`` checks, in a fresh process, that a real
render after it adds no specialisation to any of these kernels.

Run it on another thread only while no other thread renders, and join that thread before rendering: numba's
"workqueue" threading layer must not be entered by two threads at once.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["load_kernels"]


def load_kernels() -> float:
    """Load (or compile) the kernels a first DRR of a CT calls; returns the wall time it took, seconds.

    Covers :func:`carmnav.drr.prepare` (the crop box pass), the first layout (filled from HU), the "fast"
    method's cumulative sums in both formats (float64 sums, and the block format of CTs above
    ``_prepare_kernels.FULL_PREFIX_MAX_VOXELS`` voxels) and the ray caster with each kind of table ("fast" with
    float64 sums; "fast" with block sums, "exact" and "joseph" share one specialisation).
    """
    from carmnav.ct import Volume
    from carmnav.drr._prepare import prepare
    from carmnav.drr._prepare_kernels import prefix_tables
    from carmnav.drr._render import render
    from carmnav.geometry import Projector, make_transform

    t0 = time.perf_counter()
    hu = np.asfortranarray(np.full((6, 5, 4), 100.0, dtype=np.float32))  # as NIfTI data loads: Fortran order
    tiny = Volume(hu, np.diag([1.0, 1.0, 1.0, 1.0]), name="kernel warm-up")
    proj = Projector(100.0, (4, 4), (1.0, 1.0), tracker_from_source=make_transform(np.eye(3), [2.5, 2.0, -50.0]))
    for method in ("fast", "exact"):  # float64 sums; float32 tables (as the block format and joseph pass)
        render(tiny, np.eye(4), proj, method=method, hu_threshold=-800.0)
    prefix_tables(prepare(tiny, hu_threshold=-800.0).layout(2).mu, blocked=True)  # the block format's kernel
    return time.perf_counter() - t0
