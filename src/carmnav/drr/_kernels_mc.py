"""Multi-volume "fast" kernels: the line integrals of several volumes on one grid along the same rays in one walk.

Same geometry, padding and ray description as :mod:`carmnav.drr._kernels` (read its docstring); the walk's start
and the tiles are its helpers (``runs_start``, ``tile_origin``, ``tile_pixel``, ``ray_vector``). Two kernels:

- :func:`cast_kernel_materials`, for volumes that never share a voxel (the materials of :mod:`carmnav.xray` by
  hard HU thresholds): one table (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD) float64 of the cumulative sums of their
  total along axis 2, the low ``CODE_BITS`` bits of each sum replaced by the voxel's code (material, number of
  material changes along the column up to it; :func:`pack_material_table`). Equal codes at both ends of a column
  run mean one material throughout, so the run costs what it costs in a DRR and goes to that material (kept in a
  register while the material stays the same); a run across a change goes voxel by voxel. About one DRR's cost
  for any number of materials (up to ``MAX_MATERIALS``).
- :func:`cast_kernel_channels`, for any volumes: ``NCH`` = 3 channels interleaved, vol (n0 + 2 PAD, n1 + 2 PAD,
  n2 + 2 PAD, C) float32 padded with edge values, local (as vol) float32 and blocks (n0 + 2 PAD, n1 + 2 PAD,
  ceil((n2 + 2 PAD) / PREFIX_BLOCK), C) float64, the block cumulative sums along axis 2
  (``_prepare_kernels.block_prefix_sums``) per channel; every run is read for every channel.

Each volume's result equals :func:`carmnav.drr._kernels.cast_kernel` with METHOD_RUNS on that volume alone up to
float rounding (tested, and against the Siddon oracle); rays whose dominant axis is not axis 2 take a Siddon walk.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from carmnav.drr._kernels import (
    PAD,
    PREFIX_SHIFT,
    TILE,
    _clip,
    _ray_length_mm,
    _siddon_axis,
    ray_vector,
    runs_start,
    tile_origin,
    tile_pixel,
)

__all__ = ["MAX_COLUMN", "MAX_MATERIALS", "NCH", "add_material", "cast_kernel_channels", "cast_kernel_materials",
           "pack_material_table"]

NCH = 3  # channels per walk (scalar accumulators); more volumes go in groups of three, a short group padded


@njit(cache=True)
def _siddon_ray_channels(vol, n0, n1, n2, sx, sy, sz, dx, dy, dz):
    """Incremental Siddon over the three channels: (sum of vol[i, j, k, c] x ray-parameter length in the voxel)
    per channel (times the ray's mm length by the caller). Padded coordinates, as ``_kernels._siddon_ray``."""
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return 0.0, 0.0, 0.0
    i, tn0, dt0, sg0 = _siddon_axis(sx, dx, t0, t1, n0)
    j, tn1, dt1, sg1 = _siddon_axis(sy, dy, t0, t1, n1)
    k, tn2, dt2, sg2 = _siddon_axis(sz, dz, t0, t1, n2)
    tc = t0
    c0 = c1 = c2 = 0.0
    while tc < t1:
        if tn0 <= tn1 and tn0 <= tn2:
            tn = min(tn0, t1)
            w = tn - tc
            c0 += vol[i, j, k, 0] * w
            c1 += vol[i, j, k, 1] * w
            c2 += vol[i, j, k, 2] * w
            tc = tn
            tn0 += dt0
            i += sg0
            if i < PAD or i >= n0 + PAD:
                break
        elif tn1 <= tn2:
            tn = min(tn1, t1)
            w = tn - tc
            c0 += vol[i, j, k, 0] * w
            c1 += vol[i, j, k, 1] * w
            c2 += vol[i, j, k, 2] * w
            tc = tn
            tn1 += dt1
            j += sg1
            if j < PAD or j >= n1 + PAD:
                break
        else:
            tn = min(tn2, t1)
            w = tn - tc
            c0 += vol[i, j, k, 0] * w
            c1 += vol[i, j, k, 1] * w
            c2 += vol[i, j, k, 2] * w
            tc = tn
            tn2 += dt2
            k += sg2
            if k < PAD or k >= n2 + PAD:
                break
    return c0, c1, c2


@njit(cache=True, inline="always")
def _cumulative(lflat, bflat, vflat, vbase, cbase, x):
    """Integrals of the three channels of a column up to ``x - 0.5`` (voxel units), as
    ``_kernels._column_cumulative`` per channel: whole blocks (float64) + the block's part before j + (x - j) of
    voxel j."""
    j = int(x)
    b = (cbase + (j >> PREFIX_SHIFT)) * NCH
    v = (vbase + j) * NCH
    f = x - j
    return (bflat[b] + lflat[v] + f * vflat[v], bflat[b + 1] + lflat[v + 1] + f * vflat[v + 1],
            bflat[b + 2] + lflat[v + 2] + f * vflat[v + 2])


@njit(cache=True)
def _runs_ray_channels(vol, local, blocks, n0, n1, n2, sx, sy, sz, dx, dy, dz, length_mm):
    """The column-run walk of ``_kernels._runs_ray`` over the three channels at once: their line integrals.
    Rays whose dominant axis is not axis 2 use :func:`_siddon_ray_channels`."""
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if az < ax or az < ay:
        c0, c1, c2 = _siddon_ray_channels(vol, n0, n1, n2, sx, sy, sz, dx, dy, dz)
        return c0 * length_mm, c1 * length_mm, c2 * length_mm
    if az == 0.0:
        return 0.0, 0.0, 0.0
    ok, m, m_end, ia, ib, ma, dma, sga, mb, dmb, sgb = runs_start(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if not ok:
        return 0.0, 0.0, 0.0
    vflat = vol.ravel()
    lflat = local.ravel()
    bflat = blocks.ravel()
    n1p = vol.shape[1]
    st1 = vol.shape[2]  # voxel strides of one channel
    st0 = n1p * st1
    nblk = blocks.shape[2]
    vbase = ia * st0 + ib * st1
    cbase = (ia * n1p + ib) * nblk
    c0 = c1 = c2 = 0.0
    e0, e1, e2 = _cumulative(lflat, bflat, vflat, vbase, cbase, m + 0.5)
    while m < m_end:
        lim = min(mb, m_end)
        while ma < lim:  # the frequent crossings of the a-axis
            f0, f1, f2 = _cumulative(lflat, bflat, vflat, vbase, cbase, ma + 0.5)
            c0 += f0 - e0
            c1 += f1 - e1
            c2 += f2 - e2
            m = ma
            ia += sga
            vbase += sga * st0
            cbase += sga * n1p * nblk
            ma += dma
            if ia < PAD or ia >= n0 + PAD:
                return c0 * length_mm / az, c1 * length_mm / az, c2 * length_mm / az
            e0, e1, e2 = _cumulative(lflat, bflat, vflat, vbase, cbase, m + 0.5)
        if lim > m:
            f0, f1, f2 = _cumulative(lflat, bflat, vflat, vbase, cbase, lim + 0.5)
            c0 += f0 - e0
            c1 += f1 - e1
            c2 += f2 - e2
            m = lim
        if m >= m_end:
            break
        ib += sgb
        vbase += sgb * st1
        cbase += sgb * nblk
        mb += dmb
        if ib < PAD or ib >= n1 + PAD:
            break
        e0, e1, e2 = _cumulative(lflat, bflat, vflat, vbase, cbase, m + 0.5)
    return c0 * length_mm / az, c1 * length_mm / az, c2 * length_mm / az


@njit(parallel=True, fastmath=False, cache=True)
def cast_kernel_channels(vol, local, blocks, src, a0, a1, a2, geom, rows_inner, out):
    """Line integrals of the three channels for a batch of poses, the "fast" method: out (B, 3, rows, cols) float32.

    vol, local, blocks : see the module docstring. src, a0, a1, a2 : (B, 3) float64, the volume's own (unpadded)
    voxel coordinates; geom (5,) and rows_inner as ``_kernels.cast_kernel``.
    """
    n0, n1, n2 = vol.shape[0] - 2 * PAD, vol.shape[1] - 2 * PAD, vol.shape[2] - 2 * PAD
    nbatch, _, rows, cols = out.shape
    tr = (rows + TILE - 1) // TILE
    tc = (cols + TILE - 1) // TILE
    ntile = tr * tc
    for job in prange(nbatch * ntile):
        b, r0, c0 = tile_origin(job, ntile, tc)
        sx, sy, sz = src[b, 0] + PAD, src[b, 1] + PAD, src[b, 2] + PAD
        for p in range(TILE * TILE):
            v, u = tile_pixel(r0, c0, p, rows_inner)
            if v < rows and u < cols:
                dx, dy, dz = ray_vector(b, u, v, a0, a1, a2)
                length = _ray_length_mm(u, v, geom)
                i0, i1, i2 = _runs_ray_channels(vol, local, blocks, n0, n1, n2, sx, sy, sz, dx, dy, dz, length)
                out[b, 0, v, u] = i0
                out[b, 1, v, u] = i1
                out[b, 2, v, u] = i2


# --- materials that partition the voxels: one walk over the total density -------------------------------------
#: A material table packs, into the low ``CODE_BITS`` bits of each float64 cumulative sum of the total density,
#: the voxel's code: its material (low ``MATERIAL_BITS`` bits) and the number of material changes along the column
#: up to it (modulo 2^(CODE_BITS - MATERIAL_BITS)). Reading the sum with those bits in costs a relative 2^-36.
CODE_BITS = 16
MATERIAL_BITS = 4
MAX_MATERIALS = (1 << MATERIAL_BITS) - 1
MAX_COLUMN = (1 << (CODE_BITS - MATERIAL_BITS)) - 1  # columns longer than this cannot tell runs apart by codes
_CODE_MASK = (1 << CODE_BITS) - 1
_MAT_MASK = (1 << MATERIAL_BITS) - 1


@njit(parallel=True, cache=True)
def add_material(vol, c, density, material, overlap):
    """Add channel ``c`` (a padded layout (N0, N1, N2) float32) to the total ``density`` (float64, same shape)
    and mark its voxels in ``material`` (int8, -1 where no channel is nonzero); ``overlap[a]`` counts the voxels of
    slab a where two channels are nonzero (then the materials do not partition the voxels)."""
    n0, n1, n2 = vol.shape
    for a in prange(n0):
        for b in range(n1):
            for j in range(n2):
                x = vol[a, b, j]
                if x != 0:
                    if material[a, b, j] >= 0:
                        overlap[a] += 1
                    material[a, b, j] = c
                    density[a, b, j] += x


@njit(parallel=True, cache=True)
def pack_material_table(density, material, table):
    """``table[a, b, j]`` = the float64 sum of ``density[a, b, :j]`` with its low ``CODE_BITS`` bits replaced by
    voxel j's code (its material, and the material changes along the column up to it; a voxel without density
    takes the material before it). ``table`` may be ``density`` itself (filled in place)."""
    n0, n1, n2 = density.shape
    bits = table.view(np.int64)
    for a in prange(n0):
        for b in range(n1):
            total = 0.0
            cur = -1
            changes = 0
            for j in range(n2):
                d = density[a, b, j]  # read first: table may be density itself
                k = material[a, b, j]
                if k >= 0 and k != cur:
                    if cur >= 0:
                        changes += 1
                    cur = k
                table[a, b, j] = total
                code = ((changes << MATERIAL_BITS) | max(cur, 0)) & _CODE_MASK
                bits[a, b, j] = (bits[a, b, j] & ~np.int64(_CODE_MASK)) | code
                total += d


@njit(cache=True, inline="always")
def _material_run(sflat, iflat, v, x0, x1, acc, cur, run_acc):
    """Integral of the column run from x0 to x1 (x = m + 0.5, the column's voxel offset ``v``), per material.

    Equal codes at voxels j0 and j1 mean one material throughout: one difference of cumulative sums, as in a
    DRR, added to the register ``run_acc`` while the material is the current one ``cur`` (else ``run_acc`` goes
    to ``acc[cur]`` and the run starts the next material). Across material changes (about one run in ten on the
    phantom) the run goes voxel by voxel into ``acc`` (a voxel's value is the difference of the sums at j + 1 and
    j). Returns the new (cur, run_acc). A split of the run at the changes, or a call out of line for it, measured
    about twice slower: the walk's registers do not survive it.
    """
    j0 = int(x0)
    j1 = int(x1)
    k0 = iflat[v + j0] & _CODE_MASK
    k1 = iflat[v + j1] & _CODE_MASK
    if k0 == k1:  # no material change from voxel j0 to j1: one material
        s0 = sflat[v + j0]
        s1 = sflat[v + j1]
        val = (s1 + (x1 - j1) * (sflat[v + j1 + 1] - s1)) - (s0 + (x0 - j0) * (sflat[v + j0 + 1] - s0))
        k = k0 & _MAT_MASK
        if k == cur:
            return cur, run_acc + val
        acc[cur] += run_acc
        return k, val
    acc[cur] += run_acc
    for j in range(j0, j1 + 1):
        w = min(x1, j + 1.0) - max(x0, float(j))
        if w > 0:
            acc[iflat[v + j] & _MAT_MASK] += w * (sflat[v + j + 1] - sflat[v + j])
    return cur, 0.0


@njit(cache=True)
def _siddon_ray_materials(sflat, iflat, n0, n1, n2, sx, sy, sz, dx, dy, dz, acc):
    """Incremental Siddon on a material table: ``acc[material]`` += voxel value x ray-parameter length (times the
    ray's mm length by the caller); a voxel's value is the difference of the sums at k + 1 and k."""
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return
    st1 = n2 + 2 * PAD
    st0 = (n1 + 2 * PAD) * st1
    i, tn0, dt0, sg0 = _siddon_axis(sx, dx, t0, t1, n0)
    j, tn1, dt1, sg1 = _siddon_axis(sy, dy, t0, t1, n1)
    k, tn2, dt2, sg2 = _siddon_axis(sz, dz, t0, t1, n2)
    tc = t0
    while tc < t1:
        if tn0 <= tn1 and tn0 <= tn2:
            tn = min(tn0, t1)
            ax = 0
        elif tn1 <= tn2:
            tn = min(tn1, t1)
            ax = 1
        else:
            tn = min(tn2, t1)
            ax = 2
        o = i * st0 + j * st1 + k
        acc[iflat[o] & _MAT_MASK] += (tn - tc) * (sflat[o + 1] - sflat[o])
        tc = tn
        if ax == 0:
            tn0 += dt0
            i += sg0
            if i < PAD or i >= n0 + PAD:
                break
        elif ax == 1:
            tn1 += dt1
            j += sg1
            if j < PAD or j >= n1 + PAD:
                break
        else:
            tn2 += dt2
            k += sg2
            if k < PAD or k >= n2 + PAD:
                break


@njit(cache=True)
def _runs_ray_materials(sflat, iflat, n0, n1, n2, sx, sy, sz, dx, dy, dz, acc):
    """The column-run walk of ``_kernels._runs_ray`` on a material table: ``acc[material]`` += the line integral
    of each material (times the ray's mm length by the caller). The runs' integrals go to a register while the
    material stays the same, so the walk costs about one DRR; rays whose dominant axis is not axis 2 use
    :func:`_siddon_ray_materials`. Returns the factor that turns ``acc`` into line integrals per mm of ray: 1 /
    |dz| after the walk (voxel units along axis 2), 1 after Siddon (ray-parameter units)."""
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if az < ax or az < ay:
        _siddon_ray_materials(sflat, iflat, n0, n1, n2, sx, sy, sz, dx, dy, dz, acc)
        return 1.0
    if az == 0.0:  # a zero-length ray
        return 0.0
    ok, m, m_end, ia, ib, ma, dma, sga, mb, dmb, sgb = runs_start(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if not ok:
        return 0.0
    st1 = n2 + 2 * PAD
    st0 = (n1 + 2 * PAD) * st1
    v = ia * st0 + ib * st1
    cur = 0
    run_acc = 0.0
    while m < m_end:
        lim = min(mb, m_end)
        while ma < lim:  # the frequent crossings of the a-axis
            cur, run_acc = _material_run(sflat, iflat, v, m + 0.5, ma + 0.5, acc, cur, run_acc)
            m = ma
            ia += sga
            v += sga * st0
            ma += dma
            if ia < PAD or ia >= n0 + PAD:
                acc[cur] += run_acc
                return 1.0 / az
        if lim > m:
            cur, run_acc = _material_run(sflat, iflat, v, m + 0.5, lim + 0.5, acc, cur, run_acc)
            m = lim
        if m >= m_end:
            break
        ib += sgb
        v += sgb * st1
        mb += dmb
        if ib < PAD or ib >= n1 + PAD:
            break
    acc[cur] += run_acc
    return 1.0 / az


@njit(parallel=True, fastmath=False, cache=True)
def cast_kernel_materials(table, src, a0, a1, a2, geom, rows_inner, shift, outer, bg_material, bg_value, out):
    """Line integrals of each material of a material table (see :func:`pack_material_table`) for a batch of
    poses, the "fast" method: out (B, M, rows, cols) float32, M materials (codes 0..M-1).

    table : (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD) float64, C-contiguous: the inner box of a volume of ``outer``
    (3,) voxels whose voxels outside that box all hold ``bg_value`` of material ``bg_material`` (e.g. a CT's air
    around the body; ``bg_value`` 0 when there is no such background). ``shift`` (3,) : the inner box's first
    voxel in the volume. The background outside the inner box adds ``bg_value`` times the ray's length inside the
    volume but outside the inner box (both boxes' chords, exact). src, a0, a1, a2 : (B, 3) float64, the volume's
    own (unpadded) voxel coordinates; geom (5,) and rows_inner as ``_kernels.cast_kernel``.
    """
    n0, n1, n2 = table.shape[0] - 2 * PAD, table.shape[1] - 2 * PAD, table.shape[2] - 2 * PAD
    sflat = table.ravel()
    iflat = sflat.view(np.int64)
    nbatch, nmat, rows, cols = out.shape
    tr = (rows + TILE - 1) // TILE
    tc = (cols + TILE - 1) // TILE
    ntile = tr * tc
    for job in prange(nbatch * ntile):
        b, r0, c0 = tile_origin(job, ntile, tc)
        ox, oy, oz = src[b, 0] + PAD, src[b, 1] + PAD, src[b, 2] + PAD  # padded coordinates of the volume
        sx, sy, sz = ox - shift[0], oy - shift[1], oz - shift[2]  # and of the inner box
        acc = np.empty(MAX_MATERIALS + 1)
        for p in range(TILE * TILE):
            v, u = tile_pixel(r0, c0, p, rows_inner)
            if v < rows and u < cols:
                dx, dy, dz = ray_vector(b, u, v, a0, a1, a2)
                for c in range(nmat):
                    acc[c] = 0.0
                length = _ray_length_mm(u, v, geom)
                scale = length * _runs_ray_materials(sflat, iflat, n0, n1, n2, sx, sy, sz, dx, dy, dz, acc)
                for c in range(nmat):
                    out[b, c, v, u] = acc[c] * scale
                if bg_value != 0.0:
                    t0, t1 = _clip(ox, oy, oz, dx, dy, dz, outer[0], outer[1], outer[2])
                    i0, i1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
                    chord = max(t1 - t0, 0.0) - max(i1 - i0, 0.0)  # the inner box lies inside the volume
                    out[b, bg_material, v, u] = acc[bg_material] * scale + bg_value * chord * length
