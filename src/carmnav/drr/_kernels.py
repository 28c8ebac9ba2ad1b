"""DRR ray-casting kernels (numba) beside plain NumPy references of the same functions.

Every kernel works in *voxel* coordinates of the array it is given (voxel centres at integers, the volume's box
is ``[-0.5, n - 0.5]`` along each axis). The rays of one pose are described by five numbers per axis:

- ``src[b]`` (3,): the focal spot of pose ``b`` in voxel coordinates;
- ``a0[b], a1[b], a2[b]`` (3,): the ray to pixel (u, v) runs from ``src`` to ``src + d`` with
  ``d = u * a0 + v * a1 + a2`` (voxel units), i.e. ray parameter t = 0 at the source and t = 1 at the pixel;
- ``geom = [cu, cv, col_spacing_mm, row_spacing_mm, sdd_mm]``: the mm length of that source-to-pixel segment is
  ``sqrt(((u - cu) * sc)^2 + ((v - cv) * sr)^2 + sdd^2)``, so a ray-parameter interval dt is ``dt * L_mm`` mm.

Each ray is clipped to the box (and to 0 <= t <= 1: rays start at the source, which may lie inside the volume).

Three methods, one parallel kernel (:func:`cast_kernel`, 8x8 pixel tiles spread across threads):

- ``runs`` (the default "fast" method): the exact radiological path of the piecewise-constant volume, walked
  along the ray's dominant voxel axis m in runs of slices during which the ray stays in one voxel column of the
  two other axes. With m the contiguous axis of the array (hence the copies laid out per ray axis) each run is a
  difference of the column's cumulative sums, O(1) per run: the cost grows with the number of column changes,
  not with the number of slices.
- ``joseph``: Joseph's slice stepping. Along the ray's dominant voxel axis m, one sample per slice (step one
  voxel), bilinear interpolation in the two other axes (coordinates clamped to the outer voxel centres, i.e. the
  volume is extended by its border values up to its box), each sample weighted by the mm length of the ray inside
  that slice's slab ``[j - 0.5, j + 0.5]``: the integral of a (bi)linearly interpolated volume, smoother than the
  piecewise-constant one, so it differs from the oracle at sharp edges.
- ``siddon``: the exact radiological path: the sum over voxels of mu(voxel) times the length of the ray inside
  that voxel (incremental Siddon / Jacobs over all three axes, no layout tricks). It is the test oracle.

The kernels index a padded copy of mu (``PAD`` voxels of edge values on every side) so that no sample needs a
bounds test; the docstring coordinates above are those of the unpadded volume.

Output: line integral of mu (dimensionless) per pixel, float32, shape (B, rows, cols).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = [
    "METHOD_JOSEPH",
    "METHOD_RUNS",
    "METHOD_SIDDON",
    "PAD",
    "PREFIX_BLOCK",
    "PREFIX_SHIFT",
    "TILE",
    "cast_kernel",
    "joseph_reference",
    "siddon_reference",
    "ray_directions",
    "ray_vector",
    "runs_start",
    "tile_origin",
    "tile_pixel",
]

TILE = 8
_EPS_DIR = 1e-12


# --- shared per-ray helpers -----------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _ray_length_mm(u, v, geom):
    """mm length of the source-to-pixel segment of pixel (u, v)."""
    x = (u - geom[0]) * geom[2]
    y = (v - geom[1]) * geom[3]
    return math.sqrt(x * x + y * y + geom[4] * geom[4])


PAD = 2  # voxels of edge values around the kernels' copy of mu
PREFIX_SHIFT = 5
PREFIX_BLOCK = 1 << PREFIX_SHIFT  # voxels per block of the "fast" method's cumulative sums


@njit(cache=True, inline="always")
def _slab(s, d, n, t0, t1):
    """Intersect [t0, t1] with the ray's parameter range inside the box [PAD - 0.5, n + PAD - 0.5] on one axis."""
    lo = PAD - 0.5
    hi = n + PAD - 0.5
    if abs(d) < _EPS_DIR:
        if s < lo or s > hi:
            return 1.0, 0.0
        return t0, t1
    ta = (lo - s) / d
    tb = (hi - s) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@njit(cache=True, inline="always")
def _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2):
    """Ray parameter range [t0, t1] inside the volume's box and between source (t=0) and pixel (t=1)."""
    t0, t1 = _slab(sx, dx, n0, 0.0, 1.0)
    t0, t1 = _slab(sy, dy, n1, t0, t1)
    t0, t1 = _slab(sz, dz, n2, t0, t1)
    return t0, t1


@njit(cache=True, inline="always")
def _bilinear(flat, base, xa, xb, na, nb, sta, stb):
    """Bilinear sample of slice ``base`` at (xa, xb), coordinates clamped to the outer voxel centres."""
    ca = min(max(xa, float(PAD)), float(na + PAD - 1))
    cb = min(max(xb, float(PAD)), float(nb + PAD - 1))
    ia = int(ca)
    ib = int(cb)
    fa = ca - ia
    fb = cb - ib
    r = base + ia * sta + ib * stb
    v00 = flat[r]
    v01 = flat[r + stb]
    v10 = flat[r + sta]
    v11 = flat[r + sta + stb]
    return (1.0 - fa) * ((1.0 - fb) * v00 + fb * v01) + fa * ((1.0 - fb) * v10 + fb * v11)


@njit(cache=True, inline="always")
def _run_length(x, i, step):
    """Number of steps (>= 1) before ``x + k * step`` leaves the cell [i, i + 1)."""
    if step > 1e-15:
        k = math.ceil((i + 1 - x) / step)
    elif step < -1e-15:
        k = math.floor((x - i) / -step) + 1
    else:
        return 1 << 40
    return max(int(k), 1)


@njit(cache=True)
def _joseph_ray(flat, first, last, n0, n1, n2, sx, sy, sz, dx, dy, dz, length_mm):
    """Line integral of one ray by Joseph's method (see module docstring); padded coordinates.

    The slices are visited in runs over which the four bilinear neighbours keep their (a, b) indices, so the
    inner loop reads four contiguous streams when the dominant axis is the contiguous one.
    """
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return 0.0
    st1 = n2 + 2 * PAD
    st0 = (n1 + 2 * PAD) * st1
    # Dominant axis m and the two others (a, b): positions, directions, sizes, strides.
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if ax >= ay and ax >= az:
        sm, dm, nm, stm = sx, dx, n0, st0
        sa, da, na, sta = sy, dy, n1, st1
        sb, db, nb, stb = sz, dz, n2, 1
    elif ay >= az:
        sm, dm, nm, stm = sy, dy, n1, st1
        sa, da, na, sta = sx, dx, n0, st0
        sb, db, nb, stb = sz, dz, n2, 1
    else:
        sm, dm, nm, stm = sz, dz, n2, 1
        sa, da, na, sta = sx, dx, n0, st0
        sb, db, nb, stb = sy, dy, n1, st1
    if dm == 0.0:  # a zero-length ray
        return 0.0
    skip = stm == 1  # the occupied spans hold along the contiguous axis
    pa = sm + t0 * dm
    pb = sm + t1 * dm
    lo = min(pa, pb)
    hi = max(pa, pb)
    j0 = max(int(math.floor(lo + 0.5)), PAD)
    j1 = min(int(math.floor(hi + 0.5)), nm + PAD - 1)
    if j1 < j0:
        return 0.0
    step_a = da / dm
    step_b = db / dm
    xa0 = sa + (j0 - sm) * step_a
    xb0 = sb + (j0 - sm) * step_b
    lo_a, hi_a = float(PAD), float(na + PAD - 1)
    lo_b, hi_b = float(PAD), float(nb + PAD - 1)
    acc = 0.0
    j = j0
    while j <= j1:
        xa = xa0 + (j - j0) * step_a
        xb = xb0 + (j - j0) * step_b
        if xa < lo_a or xa >= hi_a or xb < lo_b or xb >= hi_b:
            # Outside the outer voxel centres (at most half a voxel, at the box faces): clamped sample.
            acc += _bilinear(flat, j * stm, xa, xb, na, nb, sta, stb)
            j += 1
            continue
        ia = int(xa)
        ib = int(xb)
        k = min(_run_length(xa, ia, step_a), _run_length(xb, ib, step_b), j1 - j + 1)
        q0 = 0
        q1 = k
        if skip:  # only slices first..last of this cell hold nonzero mu
            q0 = min(max(first[ia, ib] - j, 0), k)
            q1 = max(min(last[ia, ib] - j + 1, k), q0)
        r = (j + q0) * stm + ia * sta + ib * stb
        fa = xa - ia + q0 * step_a
        fb = xb - ib + q0 * step_b
        for _ in range(q0, q1):
            v00 = flat[r]
            v01 = flat[r + stb]
            v10 = flat[r + sta]
            v11 = flat[r + sta + stb]
            acc += (1.0 - fa) * ((1.0 - fb) * v00 + fb * v01) + fa * ((1.0 - fb) * v10 + fb * v11)
            fa += step_a
            fb += step_b
            r += stm
        j += k
    # Partial slabs at the ray's two ends: weight = length of [j - 0.5, j + 0.5] inside [lo, hi].
    w0 = min(j0 + 0.5, hi) - max(j0 - 0.5, lo)
    acc -= (1.0 - w0) * _bilinear(flat, j0 * stm, xa0, xb0, na, nb, sta, stb)
    if j1 > j0:
        w1 = min(j1 + 0.5, hi) - max(j1 - 0.5, lo)
        xa1 = xa0 + (j1 - j0) * step_a
        xb1 = xb0 + (j1 - j0) * step_b
        acc -= (1.0 - w1) * _bilinear(flat, j1 * stm, xa1, xb1, na, nb, sta, stb)
    return acc * length_mm / abs(dm)


@njit(cache=True, inline="always")
def _siddon_axis(s, d, t0, t1, n):
    """Siddon's start on one axis (padded coordinates): (voxel index at t0, parameter of the next boundary
    crossing after t0, parameter step between crossings, index step).

    For a ray moving along the axis the index is the voxel whose exit boundary is that next crossing, so index and
    crossings stay consistent whatever the rounding of the entry point. The index may lie one voxel outside the
    box when the ray enters within rounding of a face (the kernels' copy is padded: it reads the edge voxel, over
    a vanishing length). An axis the ray does not move along takes the voxel at the middle of [t0, t1].
    """
    big = 1e300
    if abs(d) < _EPS_DIR:
        idx = int(math.floor(s + 0.5 * (t0 + t1) * d + 0.5))
        return min(max(idx, PAD), n + PAD - 1), big, big, 0
    p = s + t0 * d
    dt = 1.0 / abs(d)
    if d > 0:
        nb = math.floor(p + 0.5) + 0.5  # first boundary at or above p
        tn = (nb - s) / d
        if tn <= t0:
            nb += 1.0
            tn += dt
        idx = int(nb - 0.5)
        sg = 1
    else:
        nb = math.ceil(p - 0.5) - 0.5  # first boundary at or below p
        tn = (nb - s) / d
        if tn <= t0:
            nb -= 1.0
            tn += dt
        idx = int(nb + 0.5)
        sg = -1
    return min(max(idx, PAD - 1), n + PAD), tn, dt, sg


@njit(cache=True)
def _siddon_ray(vol, n0, n1, n2, sx, sy, sz, dx, dy, dz, length_mm):
    """Exact radiological path of one ray: sum of mu(voxel) x (mm length of the ray inside the voxel).

    Padded coordinates: the volume's own voxels are PAD .. n + PAD - 1 along each axis.
    """
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return 0.0
    # Per axis: the voxel at t0, the parameter of its exit boundary (the next crossing after t0) and the parameter
    # step between crossings. The voxel index is derived from that boundary, never rounded separately: where the
    # ray enters exactly on a voxel boundary, rounding the entry point and the boundary independently could put
    # the index one voxel ahead of the crossings for the whole run.
    i, tn0, dt0, sg0 = _siddon_axis(sx, dx, t0, t1, n0)
    j, tn1, dt1, sg1 = _siddon_axis(sy, dy, t0, t1, n1)
    k, tn2, dt2, sg2 = _siddon_axis(sz, dz, t0, t1, n2)
    tc = t0
    acc = 0.0
    while tc < t1:
        if tn0 <= tn1 and tn0 <= tn2:
            tn = min(tn0, t1)
            acc += vol[i, j, k] * (tn - tc)
            tc = tn
            tn0 += dt0
            i += sg0
            if i < PAD or i >= n0 + PAD:
                break
        elif tn1 <= tn2:
            tn = min(tn1, t1)
            acc += vol[i, j, k] * (tn - tc)
            tc = tn
            tn1 += dt1
            j += sg1
            if j < PAD or j >= n1 + PAD:
                break
        else:
            tn = min(tn2, t1)
            acc += vol[i, j, k] * (tn - tc)
            tc = tn
            tn2 += dt2
            k += sg2
            if k < PAD or k >= n2 + PAD:
                break
    return acc * length_mm


# --- kernels ----------------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _column_cumulative(local, blocks, vbase, cbase, m):
    """Integral of a piecewise-constant column from the start of its array up to m (voxel units).

    Voxel j covers [j - 0.5, j + 0.5] and S(j) is the sum of the voxels before j, so the integral is the linear
    interpolation of S at ``m + 0.5``. Two formats of S (``_prepare_kernels.prefix_tables``): ``local[vbase + j]``
    itself (float64; ``blocks`` empty), or in blocks of B voxels, ``blocks[cbase + j // B] + local[vbase + j]`` (the
    whole blocks before j's block in float64, then the part of j's block before j in float32).
    """
    x = m + 0.5
    j = int(x)  # x > 0 inside the padded box
    if blocks.size == 0:
        s0 = local[vbase + j]
        s1 = local[vbase + j + 1]
    else:
        s0 = blocks[cbase + (j >> PREFIX_SHIFT)] + local[vbase + j]
        s1 = blocks[cbase + ((j + 1) >> PREFIX_SHIFT)] + local[vbase + j + 1]
    return s0 + (x - j) * (s1 - s0)


@njit(cache=True, inline="always")
def runs_start(sx, sy, sz, dx, dy, dz, n0, n1, n2):
    """Where the column-run walk of a ray along axis 2 (|dz| the largest, > 0) starts; padded coordinates.

    Returns (ok, m, m_end, ia, ib, ma, dma, sga, mb, dmb, sgb): ok False when the ray misses the box; the ray's
    range [m, m_end] along axis 2; its first column (ia, ib); per other axis the axis-2 position of the next
    column boundary (ma, mb), the axis-2 distance between boundaries (dma, dmb) and the index step (sga, sgb; 0
    and 1e300 when the ray does not move along that axis). Shared by every "fast" walk (one and several
    channels, material tables).
    """
    big = 1e300
    t0, t1 = _clip(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if t1 <= t0:
        return False, 0.0, 0.0, 0, 0, big, big, 0, big, big, 0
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
    return True, m, m_end, ia, ib, ma, dma, sga, mb, dmb, sgb


@njit(cache=True)
def _runs_ray(vol, local, blocks, n0, n1, n2, sx, sy, sz, dx, dy, dz, length_mm):
    """Exact radiological path of one ray, walked along its dominant axis m in column runs.

    Between two crossings of an a- or b-voxel boundary the ray stays in one voxel column (ia, ib) along m; the
    integral over that run is a difference of the column's cumulative sums (``local`` and ``blocks``, along the
    contiguous axis 2), so each run costs O(1) whatever its length. Rays whose dominant axis is not axis 2 use
    :func:`_siddon_ray`. Same result as :func:`_siddon_ray` up to rounding.
    """
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if az < ax or az < ay:
        return _siddon_ray(vol, n0, n1, n2, sx, sy, sz, dx, dy, dz, length_mm)
    if az == 0.0:  # a zero-length ray
        return 0.0
    ok, m, m_end, ia, ib, ma, dma, sga, mb, dmb, sgb = runs_start(sx, sy, sz, dx, dy, dz, n0, n1, n2)
    if not ok:
        return 0.0
    lflat = local.ravel()
    bflat = blocks.ravel()
    st1 = vol.shape[2]
    st0 = vol.shape[1] * st1
    nblk = blocks.shape[2]  # 0: local holds the whole sums (float64)
    vbase = ia * st0 + ib * st1
    cbase = (ia * vol.shape[1] + ib) * nblk
    dv_a = sga * st0
    dc_a = sga * vol.shape[1] * nblk
    acc = 0.0
    while m < m_end:
        lim = min(mb, m_end)
        while ma < lim:  # the frequent crossings of the a-axis, in a tight loop
            acc += (_column_cumulative(lflat, bflat, vbase, cbase, ma)
                    - _column_cumulative(lflat, bflat, vbase, cbase, m))
            m = ma
            ia += sga
            vbase += dv_a
            cbase += dc_a
            ma += dma
            if ia < PAD or ia >= n0 + PAD:
                return acc * length_mm / az
        if lim > m:
            acc += (_column_cumulative(lflat, bflat, vbase, cbase, lim)
                    - _column_cumulative(lflat, bflat, vbase, cbase, m))
            m = lim
        if m >= m_end:
            break
        ib += sgb
        vbase += sgb * st1
        cbase += sgb * nblk
        mb += dmb
        if ib < PAD or ib >= n1 + PAD:
            break
    return acc * length_mm / az


@njit(cache=True, inline="always")
def tile_origin(job, ntile, tc):
    """Pose b and first row and column of parallel job ``job`` (``ntile`` tiles of TILE x TILE pixels a pose, ``tc``
    tiles a row)."""
    b = job // ntile
    tile = job - b * ntile
    return b, (tile // tc) * TILE, (tile - (tile // tc) * tc) * TILE


@njit(cache=True, inline="always")
def tile_pixel(r0, c0, p, rows_inner):
    """Pixel (v, u) of the p-th ray of the tile at (r0, c0): consecutive rays run down the tile's columns when
    ``rows_inner`` (the detector axis with the smaller voxel step: more cache reuse), else along its rows."""
    if rows_inner:
        return r0 + (p % TILE), c0 + (p // TILE)
    return r0 + (p // TILE), c0 + (p % TILE)


@njit(cache=True, inline="always")
def ray_vector(b, u, v, a0, a1, a2):
    """Source-to-pixel vector ``u a0 + v a1 + a2`` of pose b (voxel units)."""
    return (u * a0[b, 0] + v * a1[b, 0] + a2[b, 0], u * a0[b, 1] + v * a1[b, 1] + a2[b, 1],
            u * a0[b, 2] + v * a1[b, 2] + a2[b, 2])


METHOD_JOSEPH = 0
METHOD_RUNS = 1
METHOD_SIDDON = 2


@njit(parallel=True, fastmath=False, cache=True)
def cast_kernel(method, vol, local, blocks, cell_first, cell_last, src, a0, a1, a2, geom, rows_inner, out):
    """DRRs of a batch of poses.

    method : METHOD_JOSEPH (bilinear slice stepping), METHOD_RUNS (exact, column runs) or METHOD_SIDDON (exact,
        incremental Siddon; the oracle).
    vol : (n0 + 2 PAD, n1 + 2 PAD, n2 + 2 PAD) float32 C-contiguous mu, 1/mm, padded by PAD voxels of edge values
        on every side (the volume's own voxel (i, j, k) is vol[i + PAD, j + PAD, k + PAD]).
    local, blocks : the cumulative sums of ``vol`` along axis 2, for METHOD_RUNS (``_prepare_kernels.
        prefix_tables``): local (as vol) float64, the sum of the voxels before j, with blocks of shape (1, 1, 0);
        or in blocks of ``PREFIX_BLOCK`` voxels: local (as vol) float32, the sum of the voxels before j within j's
        block, and blocks (n0 + 2 PAD, n1 + 2 PAD, ceil((n2 + 2 PAD) / PREFIX_BLOCK)) float64, the sum of the whole
        blocks before.
    cell_first, cell_last : (n0 + 2 PAD, n1 + 2 PAD) int64, per bilinear cell (columns a..a+1 x b..b+1 along
        axis 2) the first and last index holding nonzero mu (see ``_prepare.Layout``); Joseph rays whose dominant
        axis is 2 skip the slices outside them (exact).
    src, a0, a1, a2 : (B, 3) float64, in the volume's own (unpadded) voxel coordinates.
    geom : (5,) float64 [cu, cv, col_spacing_mm, row_spacing_mm, sdd_mm]. rows_inner : bool, walk each 8x8 tile
        down its columns (else along its rows); the result is the same. out : (B, rows, cols) float32, filled.
    """
    n0, n1, n2 = vol.shape[0] - 2 * PAD, vol.shape[1] - 2 * PAD, vol.shape[2] - 2 * PAD
    flat = vol.ravel()
    nbatch, rows, cols = out.shape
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
                if method == METHOD_RUNS:
                    val = _runs_ray(vol, local, blocks, n0, n1, n2, sx, sy, sz, dx, dy, dz, length)
                elif method == METHOD_JOSEPH:
                    val = _joseph_ray(flat, cell_first, cell_last, n0, n1, n2, sx, sy, sz, dx, dy, dz, length)
                else:
                    val = _siddon_ray(vol, n0, n1, n2, sx, sy, sz, dx, dy, dz, length)
                out[b, v, u] = val


# --- plain NumPy references (slow; small volumes and detectors only) -------------------------------------------
def ray_directions(a0, a1, a2, geom, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-space source-to-pixel vectors (rows * cols, 3) of one pose and their mm lengths (rows * cols,)."""
    v, u = np.mgrid[0:rows, 0:cols].astype(float)
    u, v = u.ravel(), v.ravel()
    d = u[:, None] * a0 + v[:, None] * a1 + a2
    length = np.sqrt(((u - geom[0]) * geom[2]) ** 2 + ((v - geom[1]) * geom[3]) ** 2 + geom[4] ** 2)
    return d, length


def _clip_reference(s, d, shape):
    t0, t1 = 0.0, 1.0
    for ax in range(3):
        lo, hi = -0.5, shape[ax] - 0.5
        if abs(d[ax]) < _EPS_DIR:
            if not lo <= s[ax] <= hi:
                return 1.0, 0.0
            continue
        ta, tb = sorted(((lo - s[ax]) / d[ax], (hi - s[ax]) / d[ax]))
        t0, t1 = max(t0, ta), min(t1, tb)
    return t0, t1


def siddon_reference(vol, src, a0, a1, a2, geom, rows: int, cols: int) -> np.ndarray:
    """Siddon's original formulation in NumPy: all plane crossings sorted, one voxel per interval (rows, cols)."""
    vol = np.asarray(vol, dtype=np.float64)
    d_all, length = ray_directions(a0, a1, a2, geom, rows, cols)
    out = np.zeros(rows * cols)
    shape = vol.shape
    for r, d in enumerate(d_all):
        t0, t1 = _clip_reference(src, d, shape)
        if t1 <= t0:
            continue
        ts = [np.array([t0, t1])]
        for ax in range(3):
            if abs(d[ax]) >= _EPS_DIR:
                planes = np.arange(shape[ax] + 1) - 0.5
                t = (planes - src[ax]) / d[ax]
                ts.append(t[(t > t0) & (t < t1)])
        t = np.unique(np.concatenate(ts))
        mid = 0.5 * (t[1:] + t[:-1])
        idx = np.floor(src[None, :] + mid[:, None] * d[None, :] + 0.5).astype(int)
        idx = np.clip(idx, 0, np.array(shape) - 1)
        out[r] = np.sum(vol[idx[:, 0], idx[:, 1], idx[:, 2]] * np.diff(t)) * length[r]
    return out.reshape(rows, cols).astype(np.float32)


def joseph_reference(vol, src, a0, a1, a2, geom, rows: int, cols: int) -> np.ndarray:
    """Joseph's method in NumPy, one ray at a time, slices vectorised (rows, cols)."""
    vol = np.asarray(vol, dtype=np.float64)
    d_all, length = ray_directions(a0, a1, a2, geom, rows, cols)
    out = np.zeros(rows * cols)
    shape = np.array(vol.shape)
    for r, d in enumerate(d_all):
        t0, t1 = _clip_reference(src, d, vol.shape)
        if t1 <= t0:
            continue
        m = int(np.argmax(np.abs(d)))
        others = [a for a in range(3) if a != m]
        lo, hi = sorted((src[m] + t0 * d[m], src[m] + t1 * d[m]))
        j = np.arange(max(int(np.floor(lo + 0.5)), 0), min(int(np.floor(hi + 0.5)), shape[m] - 1) + 1)
        seg = np.minimum(j + 0.5, hi) - np.maximum(j - 0.5, lo)
        t = (j - src[m]) / d[m]
        idx = [None, None, None]
        idx[m] = (j, j)
        w = []
        for a in others:
            x = np.clip(src[a] + t * d[a], 0, shape[a] - 1)
            i0 = np.minimum(np.floor(x).astype(int), shape[a] - 1)
            i1 = np.minimum(i0 + 1, shape[a] - 1)
            w.append((i0, i1, x - i0))
        (ia0, ia1, fa), (ib0, ib1, fb) = w

        def at(ia, ib, m=m, j=j, others=others):
            ijk = [None, None, None]
            ijk[m], ijk[others[0]], ijk[others[1]] = j, ia, ib
            return vol[ijk[0], ijk[1], ijk[2]]

        val = ((1 - fa) * ((1 - fb) * at(ia0, ib0) + fb * at(ia0, ib1))
               + fa * ((1 - fb) * at(ia1, ib0) + fb * at(ia1, ib1)))
        out[r] = np.sum(val * np.clip(seg, 0, None)) * length[r] / abs(d[m])
    return out.reshape(rows, cols).astype(np.float32)
