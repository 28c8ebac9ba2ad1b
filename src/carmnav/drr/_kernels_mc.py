"""Multi-channel "fast" kernel: the line integrals of several volumes on one grid along the same rays in one walk.

The channels (e.g. the partial densities of the materials of :mod:`carmnav.xray`) share the ray traversal, so
three channels cost well under three renders. Same geometry, padding and ray description as
:mod:`carmnav.drr._kernels` (read its docstring); the arrays carry a last axis of ``NCH`` = 3 channels:

- vol (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD, C) float32, padded with edge values;
- local (as vol) float32 and blocks (n0 + 2 PAD, n1 + 2 PAD, ceil((n2 + 2 PAD) / PREFIX_BLOCK), C) float64: the
  cumulative sums along axis 2 in blocks (``_prepare_kernels.block_prefix_sums``) per channel.

Each channel's result equals :func:`carmnav.drr._kernels.cast_kernel` with METHOD_RUNS on that channel alone up to
float rounding (tested); rays whose dominant axis is not axis 2 take the multi-channel Siddon walk.
"""

from __future__ import annotations

import math

from numba import njit, prange

from carmnav.drr._kernels import _EPS_DIR, PAD, PREFIX_SHIFT, TILE, _clip, _ray_length_mm, _siddon_axis

__all__ = ["NCH", "cast_kernel_channels"]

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
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return 0.0, 0.0, 0.0
    pa = sz + t0 * dz
    pb = sz + t1 * dz
    m = min(pa, pb)
    m_end = max(pa, pb)
    step_a = dx / dz
    step_b = dy / dz
    xa = sx + (m - sz) * step_a
    xb = sy + (m - sz) * step_b
    ia = min(max(int(math.floor(xa + 0.5)), PAD), n0 + PAD - 1)
    ib = min(max(int(math.floor(xb + 0.5)), PAD), n1 + PAD - 1)
    big = 1e300
    ma, dma, sga = big, big, 0
    mb, dmb, sgb = big, big, 0
    if step_a > _EPS_DIR:
        ma, dma, sga = m + (ia + 0.5 - xa) / step_a, 1.0 / step_a, 1
    elif step_a < -_EPS_DIR:
        ma, dma, sga = m + (ia - 0.5 - xa) / step_a, -1.0 / step_a, -1
    if step_b > _EPS_DIR:
        mb, dmb, sgb = m + (ib + 0.5 - xb) / step_b, 1.0 / step_b, 1
    elif step_b < -_EPS_DIR:
        mb, dmb, sgb = m + (ib - 0.5 - xb) / step_b, -1.0 / step_b, -1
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
        b = job // ntile
        tile = job - b * ntile
        r0 = (tile // tc) * TILE
        c0 = (tile - (tile // tc) * tc) * TILE
        sx, sy, sz = src[b, 0] + PAD, src[b, 1] + PAD, src[b, 2] + PAD
        for p in range(TILE * TILE):
            if rows_inner:
                v = r0 + (p % TILE)
                u = c0 + (p // TILE)
            else:
                v = r0 + (p // TILE)
                u = c0 + (p % TILE)
            if v < rows and u < cols:
                dx = u * a0[b, 0] + v * a1[b, 0] + a2[b, 0]
                dy = u * a0[b, 1] + v * a1[b, 1] + a2[b, 1]
                dz = u * a0[b, 2] + v * a1[b, 2] + a2[b, 2]
                length = _ray_length_mm(u, v, geom)
                i0, i1, i2 = _runs_ray_channels(vol, local, blocks, n0, n1, n2, sx, sy, sz, dx, dy, dz, length)
                out[b, 0, v, u] = i0
                out[b, 1, v, u] = i1
                out[b, 2, v, u] = i2
