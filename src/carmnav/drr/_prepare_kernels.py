"""Preparation kernels (numba, multithreaded) beside plain NumPy references of the same functions.

They turn a CT's HU array into the ray casters' tables without full-size temporaries:

- :func:`occupied_box` finds the bounding box of the voxels with mu > 0 in one pass (no mu array);
- :func:`fill_layout` writes mu straight from HU into the kernels' copy: cropped, laid out with any voxel axis
  contiguous and padded by ``PAD`` voxels of edge values, in 3D tiles so that reads and writes stay in cache
  whatever the source's memory order (C or Fortran, as nibabel returns NIfTI data);
- :func:`block_prefix_sums` builds the "fast" method's cumulative sums along the contiguous axis in blocks: a
  float32 sum within each block of ``PREFIX_BLOCK`` voxels and a float64 sum of the whole blocks before it, so the
  tables cost about 4.25 bytes per voxel instead of 8 and keep float64 accuracy across blocks.

The attenuation is computed exactly as :func:`carmnav.ct.hu_to_mu` computes it (float32 operations, one rounding
each), so a layout equals ``np.pad(hu_to_mu(hu)[crop].transpose(perm), PAD, mode="edge")`` bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from carmnav._memory import empty
from carmnav.drr._kernels import PAD, PREFIX_BLOCK, PREFIX_SHIFT

__all__ = ["PREFIX_BLOCK", "PREFIX_SHIFT", "block_prefix_reference", "block_prefix_sums", "fill_layout",
           "layout_reference", "occupied_box", "prefix_tables", "full_prefix_sums", "FULL_PREFIX_MAX_VOXELS"]

_TILE = 32  # edge of the 3D tiles of fill_layout


@njit(cache=True, inline="always")
def _mu(h, mw, use_thr, thr, use_range, lo, hi):
    """mu (float32, 1/mm) of one HU value, as ``hu_to_mu`` then the HU window of ``prepare``: float32 steps."""
    q = np.float32(h / np.float32(1000.0))
    r = np.float32(np.float32(1.0) + q)
    m = np.float32(mw * r)
    if not m > np.float32(0.0):
        m = np.float32(0.0)
    if use_thr and h < thr:
        m = np.float32(0.0)
    if use_range and (h < lo or h > hi):
        m = np.float32(0.0)
    return m


@njit(parallel=True, cache=True)
def occupied_box(src, strides, shape, mask, use_mask, mw, use_thr, thr, use_range, lo, hi):
    """Per voxel axis, which indices hold a voxel with mu > 0: three boolean vectors (n0,), (n1,), (n2,).

    src : the HU values as a flat float32 array; voxel (i, j, k) is ``src[i * s0 + j * s1 + k * s2]`` with
    ``strides = (s0, s1, s2)`` in elements (any memory order). mask : flat bool with the same strides (read when
    ``use_mask``). mw : float32 mu of water, 1/mm; thr, lo, hi : float32 HU limits, used when flagged.
    """
    n0, n1, n2 = shape[0], shape[1], shape[2]
    f0 = np.zeros(n0, dtype=np.bool_)
    f1 = np.zeros((n0, n1), dtype=np.bool_)
    f2 = np.zeros((n0, n2), dtype=np.bool_)
    for i in prange(n0):
        for j in range(n1):
            base = i * strides[0] + j * strides[1]
            for k in range(n2):
                o = base + k * strides[2]
                if use_mask and not mask[o]:
                    continue
                if _mu(src[o], mw, use_thr, thr, use_range, lo, hi) > np.float32(0.0):
                    f0[i] = True
                    f1[i, j] = True
                    f2[i, k] = True
    g1 = np.zeros(n1, dtype=np.bool_)
    g2 = np.zeros(n2, dtype=np.bool_)
    for i in range(n0):
        for j in range(n1):
            g1[j] |= f1[i, j]
        for k in range(n2):
            g2[k] |= f2[i, k]
    return f0, g1, g2


@njit(parallel=True, cache=True)
def fill_layout(src, off0, off1, off2, mask, use_mask, convert, mw, use_thr, thr, use_range, lo, hi, out):
    """``out[a, b, c] = mu(src[off0[a] + off1[b] + off2[c]])`` (or the value itself when not ``convert``).

    off0, off1, off2 : int64 element offsets per output index along each output axis (crop, permutation and edge
    padding folded in: a padded index reads the nearest voxel of the crop). mask : flat bool at the same offsets
    (read when ``use_mask``; False gives 0). out : (N0, N1, N2) float32 C-contiguous, filled in 32^3 tiles.
    """
    n0, n1, n2 = out.shape
    t0 = (n0 + _TILE - 1) // _TILE
    t1 = (n1 + _TILE - 1) // _TILE
    t2 = (n2 + _TILE - 1) // _TILE
    for job in prange(t0 * t1 * t2):
        ta = job // (t1 * t2)
        rest = job - ta * (t1 * t2)
        tb = rest // t2
        tc = rest - tb * t2
        a1 = min((ta + 1) * _TILE, n0)
        b1 = min((tb + 1) * _TILE, n1)
        c1 = min((tc + 1) * _TILE, n2)
        for a in range(ta * _TILE, a1):
            for b in range(tb * _TILE, b1):
                base = off0[a] + off1[b]
                for c in range(tc * _TILE, c1):
                    o = base + off2[c]
                    if convert:
                        v = np.float32(0.0)
                        if not use_mask or mask[o]:
                            v = _mu(src[o], mw, use_thr, thr, use_range, lo, hi)
                        out[a, b, c] = v
                    else:
                        out[a, b, c] = src[o]


@njit(parallel=True, cache=True)
def block_prefix_sums(vol, local, blocks):
    """Cumulative sums of ``vol`` (N0, N1, N2) float32 along axis 2, in blocks of ``PREFIX_BLOCK`` (B) voxels.

    local : (N0, N1, N2) float32, filled with ``vol[a, b, B * (j // B) : j].sum()`` (the voxels before j within
        j's block, summed in float64, rounded once). blocks : (N0, N1, ceil(N2 / B)) float64, filled with
        ``vol[a, b, : B * q].sum()``. So ``vol[a, b, :j].sum() == blocks[a, b, j // B] + local[a, b, j]`` up to the
        float32 rounding of the in-block part (at most B voxels, so about 1e-7 of B voxels' sum).
    """
    n0, n1, n2 = vol.shape
    for a in prange(n0):
        for b in range(n1):
            total = 0.0
            part = 0.0
            for j in range(n2):
                if j & (PREFIX_BLOCK - 1) == 0:
                    total += part
                    part = 0.0
                    blocks[a, b, j >> PREFIX_SHIFT] = total
                local[a, b, j] = part
                part += vol[a, b, j]


@njit(parallel=True, cache=True)
def full_prefix_sums(vol, out):
    """``out[a, b, j] = vol[a, b, :j].sum()`` (float64, the voxels before j), along axis 2."""
    n0, n1, n2 = vol.shape
    for a in prange(n0):
        for b in range(n1):
            total = 0.0
            for j in range(n2):
                out[a, b, j] = total
                total += vol[a, b, j]


FULL_PREFIX_MAX_VOXELS = 1 << 25
"""Layouts up to this many voxels (e.g. a 512 x 512 x 128 CT) keep float64 cumulative sums (8 bytes per voxel:
the fastest walk); larger ones the block format (4.25 bytes per voxel, about a third slower on the chest CT at
512^2), so that a thin-slice CT fits in memory."""

_NO_BLOCKS = np.zeros((1, 1, 0))
_NO_BLOCKS.setflags(write=False)


def prefix_tables(vol: np.ndarray, blocked: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The "fast" method's cumulative sums of a C-contiguous float32 ``vol`` along axis 2, read-only: (local,
    blocks) of :func:`block_prefix_sums` when ``blocked`` (default: above :data:`FULL_PREFIX_MAX_VOXELS`
    voxels), else (the float64 sums of :func:`full_prefix_sums`, an empty blocks table)."""
    if blocked is None:
        blocked = vol.size > FULL_PREFIX_MAX_VOXELS
    if not blocked:
        full = empty(vol.shape, dtype=np.float64)  # large: no huge-page advice (carmnav._memory)
        full_prefix_sums(vol, full)
        full.setflags(write=False)
        return full, _NO_BLOCKS
    local = empty(vol.shape, dtype=np.float32)
    blocks = np.empty(vol.shape[:2] + (-(-vol.shape[2] // PREFIX_BLOCK),), dtype=np.float64)
    block_prefix_sums(vol, local, blocks)
    local.setflags(write=False)
    blocks.setflags(write=False)
    return local, blocks


# --- plain NumPy references -------------------------------------------------------------------------------------
def layout_reference(mu: np.ndarray, lo, hi, perm) -> np.ndarray:
    """The layout of :func:`fill_layout` in NumPy: ``mu`` cropped to [lo, hi), transposed, edge-padded."""
    sub = mu[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].transpose(perm)
    return np.ascontiguousarray(np.pad(sub, PAD, mode="edge"), dtype=np.float32)


def block_prefix_reference(vol: np.ndarray) -> np.ndarray:
    """Plain cumulative sums along axis 2, float64: ``out[a, b, j] = vol[a, b, :j].sum()``, (N0, N1, N2)."""
    out = np.zeros(vol.shape)
    out[:, :, 1:] = np.cumsum(vol, axis=2, dtype=np.float64)[:, :, :-1]
    return out
