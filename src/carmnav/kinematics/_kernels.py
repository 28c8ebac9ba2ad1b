"""numba kernels of the C-arm chain: forward kinematics, geometric Jacobian, closed-form beam IK, the mobile-base
search and CLIK. Plain NumPy references of FK and the Jacobian live in :mod:`carmnav.kinematics._chain`.

Parameter vector ``prm`` (float64, 16): ``[a1, a2, a3, a4, cx, cy, cz, sdd, zero_0 .. zero_7]`` (mm, rad): link
lengths, the column offset (base/cart origin -> swivel axis at lift 0), the source-to-detector distance and the
joint zeros added to the readings. Joint vector q (8): base_x, base_y, base_yaw, lift, swivel, horizontal,
angular, orbital (mm, mm, rad, mm, rad, mm, rad, rad). Chain (docs/kinematics.md):
``Tx(d1) Ty(d2) Rz(th3) T(cx, cy, cz) Tz(d4) Rz(th5) Tx(d6) Tx(a1) Rx(th7) Tz(a2) Ry(th8) T(a3, 0, -a4)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True, fastmath=False)
def fk_into(q, prm, out):
    """base_from_source of one configuration into ``out`` (4x4)."""
    a1, a2, a3, a4, cx, cy, cz = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    d1 = q[0] + prm[8]
    d2 = q[1] + prm[9]
    t3 = q[2] + prm[10]
    d4 = q[3] + prm[11]
    t5 = q[4] + prm[12]
    d6 = q[5] + prm[13]
    t7 = q[6] + prm[14]
    t8 = q[7] + prm[15]
    c3, s3 = math.cos(t3), math.sin(t3)
    cp, sp = math.cos(t3 + t5), math.sin(t3 + t5)
    c7, s7 = math.cos(t7), math.sin(t7)
    c8, s8 = math.cos(t8), math.sin(t8)
    # rotation Rz(phi) Rx(t7) Ry(t8)
    m00, m01, m02 = c8, 0.0, s8
    m10, m11, m12 = s7 * s8, c7, -s7 * c8
    m20, m21, m22 = -c7 * s8, s7, c7 * c8
    ux = a3 * c8 - a4 * s8
    uz = a2 - a3 * s8 - a4 * c8
    rx = d6 + a1 + ux
    ry = -s7 * uz
    rz = c7 * uz
    out[0, 0] = cp * m00 - sp * m10
    out[0, 1] = cp * m01 - sp * m11
    out[0, 2] = cp * m02 - sp * m12
    out[1, 0] = sp * m00 + cp * m10
    out[1, 1] = sp * m01 + cp * m11
    out[1, 2] = sp * m02 + cp * m12
    out[2, 0] = m20
    out[2, 1] = m21
    out[2, 2] = m22
    out[0, 3] = d1 + c3 * cx - s3 * cy + cp * rx - sp * ry
    out[1, 3] = d2 + s3 * cx + c3 * cy + sp * rx + cp * ry
    out[2, 3] = cz + d4 + rz
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def check_q(q):
    """Raise ValueError unless q is 8 finite numbers (the public entry points call this before reading q: a
    compiled kernel does not check bounds, so a 7-vector would be read past its end)."""
    if len(q) != 8:
        raise ValueError("a joint configuration must have 8 values")
    for i in range(8):
        if not math.isfinite(q[i]):
            raise ValueError("joint configuration contains NaN or infinite values")


@njit(cache=True)
def fk_single(q, prm):
    """base_from_source (4x4) of one configuration q (8,), checked (:func:`check_q`)."""
    check_q(q)
    out = np.empty((4, 4))
    fk_into(q, prm, out)
    return out


@njit(cache=True)
def fk_into_checked(q, prm, out):
    """:func:`fk_into` after :func:`check_q` (the ``Workspace`` entry point)."""
    check_q(q)
    fk_into(q, prm, out)


@njit(cache=True)
def fk_batch(qs, prm):
    """base_from_source (N, 4, 4) of configurations qs (N, 8), each row checked (:func:`check_q`)."""
    n = qs.shape[0]
    for i in range(n):
        check_q(qs[i])
    out = np.empty((n, 4, 4))
    for i in range(n):
        fk_into(qs[i], prm, out[i])
    return out


@njit(cache=True)
def jac_into(q, prm, out):
    """Geometric Jacobian (6, 8) at the source into ``out``: rows vx, vy, vz (mm per unit joint), wx, wy, wz (rad
    per unit joint), base frame."""
    a1, a2, a3, a4, cx, cy, cz = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    d1 = q[0] + prm[8]
    d2 = q[1] + prm[9]
    t3 = q[2] + prm[10]
    d4 = q[3] + prm[11]
    t5 = q[4] + prm[12]
    d6 = q[5] + prm[13]
    t7 = q[6] + prm[14]
    t8 = q[7] + prm[15]
    c3, s3 = math.cos(t3), math.sin(t3)
    cp, sp = math.cos(t3 + t5), math.sin(t3 + t5)
    c7, s7 = math.cos(t7), math.sin(t7)
    c8, s8 = math.cos(t8), math.sin(t8)
    ux = a3 * c8 - a4 * s8
    uz = a2 - a3 * s8 - a4 * c8
    rx = d6 + a1 + ux
    ry = -s7 * uz
    rz = c7 * uz
    px = d1 + c3 * cx - s3 * cy + cp * rx - sp * ry
    py = d2 + s3 * cx + c3 * cy + sp * rx + cp * ry
    pz = cz + d4 + rz
    for i in range(6):
        for j in range(8):
            out[i, j] = 0.0
    out[0, 0] = 1.0
    out[1, 1] = 1.0
    # base yaw: z through (d1, d2)
    out[0, 2] = -(py - d2)
    out[1, 2] = px - d1
    out[5, 2] = 1.0
    out[2, 3] = 1.0
    # swivel: z through o5
    o5x = d1 + c3 * cx - s3 * cy
    o5y = d2 + s3 * cx + c3 * cy
    out[0, 4] = -(py - o5y)
    out[1, 4] = px - o5x
    out[5, 4] = 1.0
    # horizontal
    out[0, 5] = cp
    out[1, 5] = sp
    # angular: axis x6 = (cp, sp, 0) through o7
    o7x = o5x + cp * (d6 + a1)
    o7y = o5y + sp * (d6 + a1)
    o7z = cz + d4
    ex, ey, ez = px - o7x, py - o7y, pz - o7z
    out[0, 6] = sp * ez
    out[1, 6] = -cp * ez
    out[2, 6] = cp * ey - sp * ex
    out[3, 6] = cp
    out[4, 6] = sp
    # orbital: axis y7 = (-sp c7, cp c7, s7) through o8 = o7 + Rz Rx (0, 0, a2)
    ax, ay, az = -sp * c7, cp * c7, s7
    o8x = o7x + sp * s7 * a2
    o8y = o7y - cp * s7 * a2
    o8z = o7z + c7 * a2
    ex, ey, ez = px - o8x, py - o8y, pz - o8z
    out[0, 7] = ay * ez - az * ey
    out[1, 7] = az * ex - ax * ez
    out[2, 7] = ax * ey - ay * ex
    out[3, 7] = ax
    out[4, 7] = ay
    out[5, 7] = az


@njit(cache=True)
def jac_single(q, prm):
    """Geometric Jacobian (6, 8) of one configuration, checked (:func:`check_q`)."""
    check_q(q)
    out = np.empty((6, 8))
    jac_into(q, prm, out)
    return out


@njit(cache=True)
def jac_into_checked(q, prm, out):
    """:func:`jac_into` after :func:`check_q` (the ``Workspace`` entry point)."""
    check_q(q)
    jac_into(q, prm, out)


@njit(cache=True)
def jac_batch(qs, prm):
    """Geometric Jacobians (N, 6, 8) of qs (N, 8), each row checked (:func:`check_q`)."""
    n = qs.shape[0]
    for i in range(n):
        check_q(qs[i])
    out = np.empty((n, 6, 8))
    for i in range(n):
        jac_into(qs[i], prm, out[i])
    return out


# --- closed-form IK, base fixed -------------------------------------------------------------------------------


@njit(cache=True)
def wrap_into(x, lo, hi):
    """Angle x moved by multiples of 2 pi into [lo, hi] when possible, else into (-pi, pi]."""
    y = x - TWO_PI * math.floor((x + math.pi) / TWO_PI)
    if lo - 1e-12 <= y <= hi + 1e-12:
        return y
    for k in (1.0, -1.0, 2.0, -2.0):
        z = y + k * TWO_PI
        if lo - 1e-12 <= z <= hi + 1e-12:
            return z
    return y


@njit(cache=True)
def _polymul(a, b):
    out = np.zeros(a.shape[0] + b.shape[0] - 1)
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i + j] += a[i] * b[j]
    return out


@njit(cache=True)
def _lin(alpha, beta):
    """alpha cos t + beta sin t times (1 + tau^2), tau = tan(t / 2): ascending coefficients."""
    out = np.empty(3)
    out[0] = alpha
    out[1] = 2.0 * beta
    out[2] = -alpha
    return out


@njit(cache=True)
def swivel_polynomial(pc, bc, a2, a3, a4):
    """Ascending coefficients (9,) of G(tau), tau = tan(swivel / 2), whose real roots hold every swivel angle
    solving the beam IK (column frame position pc, beam bc). G = A^2 (1 - vx^2) - vy^2 (a2 - a3 vx)^2 times
    (1 + tau^2)^4, with A = Py + a4 vy (see docs/kinematics.md)."""
    pa = _lin(pc[1] + a4 * bc[1], -(pc[0] + a4 * bc[0]))
    px = _lin(bc[0], bc[1])
    py = _lin(bc[1], -bc[0])
    one = np.array([1.0, 0.0, 1.0])
    t1 = _polymul(_polymul(pa, pa), _polymul(one, one) - _polymul(px, px))
    k = a2 * one - a3 * px
    t2 = _polymul(_polymul(py, py), _polymul(k, k))
    return t1 - t2


@njit(cache=True)
def swivel_quartic(pc, bc, a2, a4):
    """With a3 = 0 the squared swivel equation is a homogeneous quartic in (cos t, sin t): ascending coefficients
    (5,) of Q(T) = G / cos^4 t, T = tan t (each real root gives t and t + pi)."""
    pa = np.array([pc[1] + a4 * bc[1], -(pc[0] + a4 * bc[0])])
    px = np.array([bc[0], bc[1]])
    py = np.array([bc[1], -bc[0]])
    one = np.array([1.0, 0.0, 1.0])
    t1 = _polymul(_polymul(pa, pa), one - _polymul(px, px))
    t2 = _polymul(_polymul(py, py), a2 * a2 * one)
    return t1 - t2


@njit(cache=True)
def _horner(c, n, x):
    y = c[n]
    for i in range(n - 1, -1, -1):
        y = y * x + c[i]
    return y


@njit(cache=True)
def _rtsafe(c, dc, n, a, b, fa):
    """Root of the degree-n polynomial c (derivative dc) in the bracket [a, b] where it changes sign once:
    Newton steps kept inside the bracket, bisection otherwise."""
    if fa > 0:  # orient so that f(lo) < 0
        lo, hi = b, a
    else:
        lo, hi = a, b
    x = 0.5 * (a + b)
    dx_old = abs(b - a)
    dx = dx_old
    f = _horner(c, n, x)
    df = _horner(dc, n - 1, x)
    for _ in range(200):
        if (((x - hi) * df - f) * ((x - lo) * df - f) > 0) or (abs(2.0 * f) > abs(dx_old * df)):
            dx_old = dx
            dx = 0.5 * (hi - lo)
            x = lo + dx
        else:
            dx_old = dx
            dx = f / df
            x = x - dx
        if abs(dx) <= 1e-15 * (1.0 + abs(x)):
            return x
        f = _horner(c, n, x)
        df = _horner(dc, n - 1, x)
        if f < 0:
            lo = x
        else:
            hi = x
    return x


@njit(cache=True)
def _real_roots(c):
    """Real roots of the polynomial with ascending coefficients c, by the derivative sequence: the roots of p'
    split the line into intervals where p is monotone, each bracketing at most one root; critical points where p
    nearly vanishes are returned too (double roots). Extra near-roots are harmless: callers verify by FK."""
    scale = 0.0
    for x in c:
        scale = max(scale, abs(x))
    n = c.shape[0] - 1
    while n > 0 and abs(c[n]) <= 1e-13 * scale:
        n -= 1
    if n < 1 or scale == 0.0:
        return np.empty(0)
    bound = 0.0  # Fujiwara's bound on the root moduli
    for i in range(1, n + 1):
        bound = max(bound, abs(c[n - i] / c[n]) ** (1.0 / i))
    bound = 2.0 * bound * (1.0 + 1e-12) + 1e-300
    # derivative chain: ders[k] holds p^(n-k) coefficients, degree k (k = 1..n)
    ders = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        ders[n, i] = c[i]
    for k in range(n - 1, 0, -1):
        for i in range(k + 1):
            ders[k, i] = ders[k + 1, i + 1] * (i + 1)
    roots = np.empty(n + 1)
    nr = 1
    roots[0] = -ders[1, 0] / ders[1, 1]
    pts = np.empty(n + 3)
    for k in range(2, n + 1):
        # roots of degree-k polynomial from the nr roots of its derivative (sorted)
        crit = np.sort(roots[:nr])
        npts = 0
        pts[npts] = -bound
        npts += 1
        for i in range(nr):
            if -bound < crit[i] < bound:
                pts[npts] = crit[i]
                npts += 1
        pts[npts] = bound
        npts += 1
        new = np.empty(2 * npts)
        m = 0
        fprev = _horner(ders[k], k, pts[0])
        for i in range(1, npts):
            fcur = _horner(ders[k], k, pts[i])
            if fprev * fcur < 0:
                new[m] = _rtsafe(ders[k], ders[k - 1], k, pts[i - 1], pts[i], fprev)
                m += 1
            fprev = fcur
        if k == n:
            for i in range(1, npts - 1):
                x = pts[i]
                mag = 0.0
                xp = 1.0
                for j in range(k + 1):
                    mag += abs(ders[k, j]) * xp
                    xp *= abs(x)
                if abs(_horner(ders[k], k, x)) <= 1e-9 * mag:
                    new[m] = x
                    m += 1
        nr = m
        roots[:m] = new[:m] if m <= n + 1 else new[: n + 1]
        nr = min(m, n + 1)
    return roots[:nr].copy()


@njit(cache=True)
def _finish(t, sigma, pc, bc, prm, th7_given, use_th7):
    """Remaining joints (model values) [d4, th5, d6, th7, th8] for swivel t and orbital branch sigma."""
    a1, a2, a3, a4 = prm[0], prm[1], prm[2], prm[3]
    c, s = math.cos(t), math.sin(t)
    vx = c * bc[0] + s * bc[1]
    vy = -s * bc[0] + c * bc[1]
    vz = bc[2]
    s8 = min(1.0, max(-1.0, vx))
    c8 = sigma * math.sqrt(max(0.0, 1.0 - s8 * s8))
    th8 = math.atan2(s8, c8)
    if use_th7:
        th7 = th7_given
    else:
        th7 = math.atan2(-vy * sigma, vz * sigma)
    c7 = math.cos(th7)
    ux = a3 * c8 - a4 * s8
    uz = a2 - a3 * s8 - a4 * c8
    big_px = c * pc[0] + s * pc[1]
    d6 = big_px - a1 - ux
    d4 = pc[2] - c7 * uz
    out = np.empty(5)
    out[0] = d4
    out[1] = t
    out[2] = d6
    out[3] = th7
    out[4] = th8
    return out


@njit(cache=True)
def _f_sigma(t, sigma, pc, bc, a2, a3, a4):
    c, s = math.cos(t), math.sin(t)
    vx = c * bc[0] + s * bc[1]
    vy = -s * bc[0] + c * bc[1]
    a = -s * pc[0] + c * pc[1] + a4 * vy
    c8 = sigma * math.sqrt(max(0.0, 1.0 - vx * vx))
    return a * c8 - vy * (a2 - a3 * vx)


@njit(cache=True)
def _polish(t, sigma, pc, bc, a2, a3, a4):
    """Newton (numerical derivative) on the unsquared scalar equation; returns t unchanged if it does not help."""
    f0 = _f_sigma(t, sigma, pc, bc, a2, a3, a4)
    for _ in range(6):
        h = 1e-7
        df = (_f_sigma(t + h, sigma, pc, bc, a2, a3, a4) - _f_sigma(t - h, sigma, pc, bc, a2, a3, a4)) / (2 * h)
        if df == 0.0 or not math.isfinite(df):
            break
        tn = t - f0 / df
        fn = _f_sigma(tn, sigma, pc, bc, a2, a3, a4)
        if abs(fn) < abs(f0):
            t, f0 = tn, fn
        else:
            break
        if abs(f0) < 1e-12:
            break
    return t


@njit(cache=True)
def _twin_near(a, ref, lo, hi):
    """The angle a + 2 pi k (the same pose) inside [lo, hi] nearest ``ref`` (rad): the angular joint's range spans
    more than a turn, so a pose has two values there and the one the C-arm reaches without a full turn is the one
    near where it is (``ref``, the current angular)."""
    two_pi = 2.0 * math.pi
    while a - ref > math.pi and a - two_pi >= lo:
        a -= two_pi
    while ref - a > math.pi and a + two_pi <= hi:
        a += two_pi
    return a


@njit(cache=True)
def beam_ik_fixed(p_base, b_base, q_base, prm, lower, upper, th7_free, tol_mm, tol_rad):
    """Every base-fixed solution of the beam target (source position p_base (3,) mm, unit beam b_base (3,)) with
    the base joints q_base (3,). Returns (qs (M, 8), pos_err (M,) mm, ang_err (M,) rad): candidates checked by FK
    (only those within tol_mm / tol_rad, the reach tolerances, are kept; joint limits are not applied, angles
    wrapped into them when possible, the angular to its value nearest ``th7_free`` where the range holds two).
    ``th7_free`` is the current angular: the value used when it is undetermined (isocentric, orbital +-90 deg)."""
    a2, a3, a4, cx, cy, cz = prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    d1 = q_base[0] + prm[8]
    d2 = q_base[1] + prm[9]
    t3 = q_base[2] + prm[10]
    c3, s3 = math.cos(t3), math.sin(t3)
    dx, dy = p_base[0] - d1, p_base[1] - d2
    pc = np.empty(3)
    bc = np.empty(3)
    pc[0] = c3 * dx + s3 * dy - cx
    pc[1] = -s3 * dx + c3 * dy - cy
    pc[2] = p_base[2] - cz
    bc[0] = c3 * b_base[0] + s3 * b_base[1]
    bc[1] = -s3 * b_base[0] + c3 * b_base[1]
    bc[2] = b_base[2]
    if a3 == 0.0:
        coeffs = swivel_quartic(pc, bc, a2, a4)
        roots = _real_roots(coeffs)
        ts = np.empty(2 * roots.shape[0] + 2)
        nc = 0
        for i in range(roots.shape[0]):
            ts[nc] = math.atan(roots[i])
            ts[nc + 1] = ts[nc] + math.pi
            nc += 2
        lead = coeffs[4]
    else:
        coeffs = swivel_polynomial(pc, bc, a2, a3, a4)
        roots = _real_roots(coeffs)
        nc = roots.shape[0]
        ts = np.empty(nc + 2)
        for i in range(nc):
            ts[i] = 2.0 * math.atan(roots[i])
        lead = coeffs[8]
    # the root at infinity (t = pi for tau, t = +-pi/2 for T) when the leading coefficient vanishes
    scale = 0.0
    for x in coeffs:
        scale = max(scale, abs(x))
    if abs(lead) <= 1e-9 * scale:
        if a3 == 0.0:
            ts[nc] = 0.5 * math.pi
            ts[nc + 1] = -0.5 * math.pi
            nc += 2
        else:
            ts[nc] = math.pi
            nc += 1
    cand = np.empty((2 * nc + 8, 5))
    flen = 1.0 + abs(pc[0]) + abs(pc[1]) + abs(pc[2]) + a2 + abs(a3) + a4
    m = 0
    for i in range(nc):
        t = ts[i]
        c, s = math.cos(t), math.sin(t)
        vx = c * bc[0] + s * bc[1]
        vy = -s * bc[0] + c * bc[1]
        a = -s * pc[0] + c * pc[1] + a4 * vy
        rhs = vy * (a2 - a3 * vx)
        c8a = math.sqrt(max(0.0, 1.0 - vx * vx))
        for sigma in (1.0, -1.0):
            f = a * sigma * c8a - rhs  # mm
            if abs(f) > 1e-5 * flen:
                continue  # this root of the squared equation belongs to the other orbital branch
            if abs(f) > 1e-12 * flen:
                t = _polish(ts[i], sigma, pc, bc, a2, a3, a4)
            else:
                t = ts[i]
            cand[m] = _finish(t, sigma, pc, bc, prm, 0.0, False)
            m += 1
    # orbital = +-90 deg: beam along the angular axis (horizontal beam); angular then follows from the position.
    if abs(bc[2]) < 1e-7:
        az = math.atan2(bc[1], bc[0])
        for k in range(2):
            t = az + k * math.pi
            c, s = math.cos(t), math.sin(t)
            s8 = c * bc[0] + s * bc[1]
            big_py = -s * pc[0] + c * pc[1]
            uz = a2 - a3 * s8
            if abs(uz) > 1e-9:
                x = -big_py / uz
                if abs(x) <= 1.0 + 1e-12:
                    x = min(1.0, max(-1.0, x))
                    for th7 in (math.asin(x), math.pi - math.asin(x)):
                        cand[m] = _finish(t, 1.0, pc, bc, prm, th7, True)
                        m += 1
            else:
                cand[m] = _finish(t, 1.0, pc, bc, prm, th7_free + prm[14], True)
                m += 1
    qs = np.empty((m, 8))
    pe = np.empty(m)
    ae = np.empty(m)
    keep = 0
    tq = np.empty(8)
    tf = np.empty((4, 4))
    for i in range(m):
        tq[0] = q_base[0]
        tq[1] = q_base[1]
        tq[2] = q_base[2]
        tq[3] = cand[i, 0] - prm[11]
        tq[4] = wrap_into(cand[i, 1] - prm[12], lower[4], upper[4])
        tq[5] = cand[i, 2] - prm[13]
        tq[6] = _twin_near(wrap_into(cand[i, 3] - prm[14], lower[6], upper[6]), th7_free, lower[6], upper[6])
        tq[7] = wrap_into(cand[i, 4] - prm[15], lower[7], upper[7])
        fk_into(tq, prm, tf)
        ep = math.sqrt((tf[0, 3] - p_base[0]) ** 2 + (tf[1, 3] - p_base[1]) ** 2 + (tf[2, 3] - p_base[2]) ** 2)
        dot = tf[0, 2] * b_base[0] + tf[1, 2] * b_base[1] + tf[2, 2] * b_base[2]
        cr = math.sqrt((tf[1, 2] * b_base[2] - tf[2, 2] * b_base[1]) ** 2
                       + (tf[2, 2] * b_base[0] - tf[0, 2] * b_base[2]) ** 2
                       + (tf[0, 2] * b_base[1] - tf[1, 2] * b_base[0]) ** 2)
        ea = math.atan2(cr, dot)
        if not (ep <= tol_mm and ea <= tol_rad):
            continue
        dup = False
        for j in range(keep):
            dist = 0.0
            for k in range(3, 8):
                dist = max(dist, abs(qs[j, k] - tq[k]))
            if dist < 1e-6:
                dup = True
                break
        if dup:
            continue
        qs[keep] = tq
        pe[keep] = ep
        ae[keep] = ea
        keep += 1
    return qs[:keep], pe[:keep], ae[:keep]


# --- IK with the base moving (8 DoF) ---------------------------------------------------------------------------


@njit(cache=True)
def _angdiff(a, b):
    d = a - b
    return d - TWO_PI * math.floor((d + math.pi) / TWO_PI)


@njit(cache=True)
def mobile_eval(phi, sigma, th3, p, b, prm, lower, upper, cur, w, keepout, out):
    """One candidate of the 8-DoF search: phi = base yaw + swivel (model), orbital branch sigma, base yaw th3
    (model). Fills ``out`` (8,) with joint readings (d6 minimising the cost in closed form) and returns the cost,
    or +inf when a limit or keep-out zone is violated. w = [w_limits, w_base, base_length_mm, w_yaw]."""
    a1, a2, a3, a4, cx, cy, cz = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    cp, sp = math.cos(phi), math.sin(phi)
    vx = cp * b[0] + sp * b[1]
    vy = -sp * b[0] + cp * b[1]
    vz = b[2]
    s8 = min(1.0, max(-1.0, vx))
    c8 = sigma * math.sqrt(max(0.0, 1.0 - s8 * s8))
    if abs(c8) < 1e-9:
        return math.inf
    th8 = wrap_into(math.atan2(s8, c8) - prm[15], lower[7], upper[7])
    if th8 < lower[7] or th8 > upper[7]:
        return math.inf
    th7m = math.atan2(-vy * sigma, vz * sigma)
    th7 = wrap_into(th7m - prm[14], lower[6], upper[6])
    if th7 < lower[6] or th7 > upper[6]:
        return math.inf
    c7, s7 = math.cos(th7m), math.sin(th7m)
    ux = a3 * c8 - a4 * s8
    uz = a2 - a3 * s8 - a4 * c8
    ry = -s7 * uz
    d4 = p[2] - cz - c7 * uz - prm[11]
    if d4 < lower[3] or d4 > upper[3]:
        return math.inf
    th3r = wrap_into(th3 - prm[10], lower[2], upper[2])
    if th3r < lower[2] or th3r > upper[2]:
        return math.inf
    th5 = wrap_into(phi - th3 - prm[12], lower[4], upper[4])
    if th5 < lower[4] or th5 > upper[4]:
        return math.inf
    c3, s3 = math.cos(th3), math.sin(th3)
    gx = p[0] - (c3 * cx - s3 * cy) - (cp * (a1 + ux) - sp * ry) - prm[8]
    gy = p[1] - (s3 * cx + c3 * cy) - (sp * (a1 + ux) + cp * ry) - prm[9]
    wl, wb, blen, wy = w[0], w[1], w[2], w[3]
    kb = wb / (blen * blen)
    mid6 = 0.5 * (lower[5] + upper[5])
    half6 = max(0.5 * (upper[5] - lower[5]), 1e-9)
    kl = wl / (half6 * half6)
    proj = (gx - cur[0]) * cp + (gy - cur[1]) * sp - prm[13]
    d6 = (kb * proj + kl * mid6) / (kb + kl)
    d6 = min(upper[5], max(lower[5], d6))
    d6m = d6 + prm[13]
    d1 = gx - d6m * cp
    d2 = gy - d6m * sp
    if d1 < lower[0] or d1 > upper[0] or d2 < lower[1] or d2 > upper[1]:
        return math.inf
    for k in range(keepout.shape[0]):
        if keepout[k, 0] < d1 < keepout[k, 1] and keepout[k, 2] < d2 < keepout[k, 3]:
            return math.inf
    out[0] = d1
    out[1] = d2
    out[2] = th3r
    out[3] = d4
    out[4] = th5
    out[5] = d6
    out[6] = th7
    out[7] = th8
    cost = 0.0
    for j in range(3, 8):
        mid = 0.5 * (lower[j] + upper[j])
        half = 0.5 * (upper[j] - lower[j])
        if half > 1e-12:
            cost += wl * ((out[j] - mid) / half) ** 2
    cost += kb * ((d1 - cur[0]) ** 2 + (d2 - cur[1]) ** 2) + wb * wy * _angdiff(th3r, cur[2]) ** 2
    return cost


@njit(cache=True)
def mobile_search(p, b, phis, sigmas, phi_free, prm, lower, upper, cur, w, keepout, n_th3):
    """Minimum-cost 8-DoF solution of a beam target over (phi, th3) candidates, refined by pattern search.
    phis/sigmas (M,): starting phi (model, rad) and orbital branch; phi_free: whether phi may move (5-DoF
    target) or is fixed by the orientation (6-DoF). Returns (q (8,), cost); cost = inf when none is feasible."""
    best = cur.copy()
    tmp = np.empty(8)
    best_cost = math.inf
    best_phi = 0.0
    best_sig = 1.0
    best_th3 = 0.0
    lo5, hi5 = lower[4] + prm[12], upper[4] + prm[12]
    cur_th3m = cur[2] + prm[10]
    for i in range(phis.shape[0]):
        phi = phis[i]
        sig = sigmas[i]
        for k in range(n_th3 + 1):
            if k < n_th3:
                th5 = lo5 + (hi5 - lo5) * (k + 0.5) / n_th3
                th3 = phi - th5
            else:
                th3 = cur_th3m
            c = mobile_eval(phi, sig, th3, p, b, prm, lower, upper, cur, w, keepout, tmp)
            if c < best_cost:
                best_cost = c
                best[:] = tmp
                best_phi, best_sig, best_th3 = phi, sig, th3
    if best_cost == math.inf:
        return best, best_cost
    # pattern search on (phi, th3)
    step_phi = (2.0 * math.pi / max(phis.shape[0] // 2, 1)) if phi_free else 0.0
    step_th3 = max((hi5 - lo5) / max(n_th3, 1), 1e-3)
    for _ in range(120):
        improved = False
        for dphi, dth3 in ((step_phi, 0.0), (-step_phi, 0.0), (0.0, step_th3), (0.0, -step_th3)):
            if dphi == 0.0 and dth3 == 0.0:
                continue
            c = mobile_eval(best_phi + dphi, best_sig, best_th3 + dth3, p, b, prm, lower, upper, cur, w,
                            keepout, tmp)
            if c < best_cost:
                best_cost = c
                best[:] = tmp
                best_phi += dphi
                best_th3 += dth3
                improved = True
                break
        if not improved:
            step_phi *= 0.5
            step_th3 *= 0.5
            if step_th3 < 1e-7 and step_phi < 1e-7:
                break
    return best, best_cost


@njit(cache=True)
def clik(q0, p, b, r_des, full_pose, prm, lower, upper, k_null, max_iter, lam_max, eps_sv, length_mm):
    """Closed-loop IK with the damped pseudoinverse of the task Jacobian and gradient projection of the
    joint-limit cost h(q) = 1/(2n) sum ((q_i - mid_i) / range_i)^2 into the task null space.

    Task: source position (3 rows, mm) and either the beam direction (2 rows, 5-DoF) or the full orientation
    (3 rows, 6-DoF; r_des is the desired base_from_source rotation). Orientation rows are scaled by length_mm.
    Joints are scaled by their ranges. Step rule: dq = J# e - k_null (I - J# J) grad h (task gain 1 per
    iteration, i.e. a Gauss-Newton step), the scaled step clipped to 0.2 and each iterate clamped to the limits.
    Damping lambda^2 = lam_max^2 (1 - (s_min / eps_sv)^2) when the smallest singular value s_min < eps_sv.
    The returned q is the on-target iterate (errors < 1e-7 mm, 1e-10 rad) of lowest h when there is one, else
    the last iterate. Returns (q, iterations, position error mm, orientation error rad)."""
    n = 8
    q = q0.copy()
    rng = np.empty(n)
    for i in range(n):
        rng[i] = max(upper[i] - lower[i], 1e-9)
        if rng[i] > 1e6:
            rng[i] = 1e6
    tf = np.empty((4, 4))
    jac = np.empty((6, 8))
    m = 6 if full_pose else 5
    jt = np.empty((m, n))
    e = np.empty(m)
    ep = 0.0
    eo = 0.0
    it = 0
    best_q = q0.copy()
    best_h = math.inf
    while it < max_iter:
        it += 1
        fk_into(q, prm, tf)
        jac_into(q, prm, jac)
        e[0] = p[0] - tf[0, 3]
        e[1] = p[1] - tf[1, 3]
        e[2] = p[2] - tf[2, 3]
        ep = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
        for j in range(n):
            for r in range(3):
                jt[r, j] = jac[r, j] * rng[j]
        if full_pose:
            eox = 0.0
            eoy = 0.0
            eoz = 0.0
            for c in range(3):
                ax, ay, az = tf[0, c], tf[1, c], tf[2, c]
                bx, by, bz = r_des[0, c], r_des[1, c], r_des[2, c]
                eox += 0.5 * (ay * bz - az * by)
                eoy += 0.5 * (az * bx - ax * bz)
                eoz += 0.5 * (ax * by - ay * bx)
            eo = math.sqrt(eox * eox + eoy * eoy + eoz * eoz)
            e[3], e[4], e[5] = eox * length_mm, eoy * length_mm, eoz * length_mm
            for j in range(n):
                for r in range(3):
                    jt[3 + r, j] = jac[3 + r, j] * rng[j] * length_mm
        else:
            zx, zy, zz = tf[0, 2], tf[1, 2], tf[2, 2]
            # two unit vectors normal to the current beam
            if abs(zx) < 0.9:
                n1x, n1y, n1z = 0.0, zz, -zy
            else:
                n1x, n1y, n1z = -zz, 0.0, zx
            nn = math.sqrt(n1x * n1x + n1y * n1y + n1z * n1z)
            n1x, n1y, n1z = n1x / nn, n1y / nn, n1z / nn
            n2x, n2y, n2z = zy * n1z - zz * n1y, zz * n1x - zx * n1z, zx * n1y - zy * n1x
            wx, wy, wz = zy * b[2] - zz * b[1], zz * b[0] - zx * b[2], zx * b[1] - zy * b[0]
            eo = math.atan2(math.sqrt(wx * wx + wy * wy + wz * wz), zx * b[0] + zy * b[1] + zz * b[2])
            e[3] = (n1x * wx + n1y * wy + n1z * wz) * length_mm
            e[4] = (n2x * wx + n2y * wy + n2z * wz) * length_mm
            for j in range(n):
                jt[3, j] = (n1x * jac[3, j] + n1y * jac[4, j] + n1z * jac[5, j]) * rng[j] * length_mm
                jt[4, j] = (n2x * jac[3, j] + n2y * jac[4, j] + n2z * jac[5, j]) * rng[j] * length_mm
        u, s, vt = np.linalg.svd(jt, full_matrices=False)
        smin = s[m - 1]
        lam2 = 0.0
        if smin < eps_sv:
            lam2 = lam_max * lam_max * (1.0 - (smin / eps_sv) ** 2)
        # J# = V diag(s / (s^2 + lam2)) U^T
        pinv = np.zeros((n, m))
        for k in range(m):
            f = s[k] / (s[k] * s[k] + lam2) if s[k] > 1e-12 else 0.0
            for i in range(n):
                for r in range(m):
                    pinv[i, r] += vt[k, i] * f * u[r, k]
        ds = pinv @ e
        grad = np.empty(n)
        for i in range(n):
            grad[i] = (q[i] - 0.5 * (lower[i] + upper[i])) / (rng[i] * n)
        proj = pinv @ (jt @ grad)
        dnull = 0.0
        for i in range(n):
            dn = -k_null * (grad[i] - proj[i])
            ds[i] += dn
            dnull = max(dnull, abs(dn))
        smax = 0.0
        for i in range(n):
            smax = max(smax, abs(ds[i]))
        if smax > 0.2:
            for i in range(n):
                ds[i] *= 0.2 / smax
        if ep < 1e-7 and eo < 1e-10:
            hq = 0.0
            for i in range(n):
                hq += grad[i] * grad[i] * rng[i] * rng[i] * n
            if hq < best_h:
                best_h = hq
                best_q[:] = q
            if dnull < 1e-9:
                break
        for i in range(n):
            q[i] = min(upper[i], max(lower[i], q[i] + rng[i] * ds[i]))
    if best_h < math.inf:
        q[:] = best_q
    fk_into(q, prm, tf)
    ep = math.sqrt((p[0] - tf[0, 3]) ** 2 + (p[1] - tf[1, 3]) ** 2 + (p[2] - tf[2, 3]) ** 2)
    if full_pose:
        tr = 0.0
        for i in range(3):
            for c in range(3):
                tr += tf[i, c] * r_des[i, c]
        eo = math.acos(min(1.0, max(-1.0, 0.5 * (tr - 1.0))))
    else:
        dot = tf[0, 2] * b[0] + tf[1, 2] * b[1] + tf[2, 2] * b[2]
        eo = math.acos(min(1.0, max(-1.0, dot)))
    return q, it, ep, eo


@njit(cache=True)
def rank_solutions(qs, ae, cur, lower, upper, roll_tol, limit_tol):
    """(within (M,) bool, order (M,)): solutions inside the limits (slack ``limit_tol``) first, then those
    meeting the orientation (ae <= roll_tol), then by range-scaled distance to ``cur`` (angle differences wrapped)."""
    m = qs.shape[0]
    within = np.empty(m, dtype=np.bool_)
    key = np.empty(m)
    for i in range(m):
        ok = True
        dist = 0.0
        for j in range(8):
            if qs[i, j] < lower[j] - limit_tol or qs[i, j] > upper[j] + limit_tol:
                ok = False
            d = qs[i, j] - cur[j]
            if j == 2 or j == 4 or j == 6 or j == 7:
                d = math.atan2(math.sin(d), math.cos(d))
            r = min(max(upper[j] - lower[j], 1e-9), 1e6)
            dist += (d / r) ** 2
        within[i] = ok
        key[i] = math.sqrt(dist) + (0.0 if ok else 1e6) + (0.0 if ae[i] <= roll_tol else 1e3)
    return within, np.argsort(key)


@njit(cache=True)
def beam_ik_fixed_best(p_base, b_base, cur, prm, lower, upper, out, tol_mm, tol_rad, limit_tol):
    """The best base-fixed branch inside the limits (the first of :func:`rank_solutions`), clipped onto the limits,
    written into ``out`` (8,); returns False (``out`` untouched) when no branch is inside the limits. One compiled
    call; the tolerances are those of :mod:`carmnav.kinematics._tolerances`."""
    qs, _, ae = beam_ik_fixed(p_base, b_base, cur[:3].copy(), prm, lower, upper, cur[6], tol_mm, tol_rad)
    if qs.shape[0] == 0:
        return False
    within, order = rank_solutions(qs, ae, cur, lower, upper, tol_rad, limit_tol)
    i = order[0]
    if not within[i]:
        return False
    for j in range(8):
        out[j] = min(upper[j], max(lower[j], qs[i, j]))
    return True


@njit(cache=True)
def check_inputs(p, b, cur, lower, upper, current_tol):
    """Validation of an IK call in one pass: returns (code, unit beam, current clipped onto the limits). code 0
    ok, 1 position not finite, 2 beam zero or not finite, 3 current not finite, 4 current outside the limits by
    more than ``current_tol``."""
    bn = np.empty(3)
    cc = np.empty(8)
    for i in range(3):
        if not math.isfinite(p[i]):
            return 1, bn, cc
    nb = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    if not math.isfinite(nb) or nb < 1e-9:
        return 2, bn, cc
    for i in range(3):
        bn[i] = b[i] / nb
    for i in range(8):
        if not math.isfinite(cur[i]):
            return 3, bn, cc
        if cur[i] < lower[i] - current_tol or cur[i] > upper[i] + current_tol:
            return 4, bn, cc
        cc[i] = min(upper[i], max(lower[i], cur[i]))
    return 0, bn, cc


@njit(cache=True)
def target_errors(q, prm, p, b, r_des, full_pose):
    """(position error mm, angle error rad) of configuration q against the target: the source p (3,), and the
    beam b (3, unit; 5-DoF) or the rotation r_des (3x3; 6-DoF, ``full_pose``). Angles by atan2 (precise near 0):
    between the beams, or of the rotation fk(q)^T r_des."""
    tf = np.empty((4, 4))
    fk_into(q, prm, tf)
    ep = math.sqrt((tf[0, 3] - p[0]) ** 2 + (tf[1, 3] - p[1]) ** 2 + (tf[2, 3] - p[2]) ** 2)
    if full_pose:
        # E = R^T R_des: cos = (tr E - 1) / 2, sin = |vee(E - E^T)| / 2
        e = np.zeros((3, 3))
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    e[i, j] += tf[k, i] * r_des[k, j]
        c = 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0)
        wx, wy, wz = e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]
        ea = math.atan2(0.5 * math.sqrt(wx * wx + wy * wy + wz * wz), c)
    else:
        dot = tf[0, 2] * b[0] + tf[1, 2] * b[1] + tf[2, 2] * b[2]
        cr = math.sqrt((tf[1, 2] * b[2] - tf[2, 2] * b[1]) ** 2 + (tf[2, 2] * b[0] - tf[0, 2] * b[2]) ** 2
                       + (tf[0, 2] * b[1] - tf[1, 2] * b[0]) ** 2)
        ea = math.atan2(cr, dot)
    return ep, ea


@njit(cache=True)
def finish(q, prm, lower, upper, limit_tol, p, b, r_des, full_pose):
    """The last step of every IK call, in one pass: (q clipped into the limits, whether that q is inside them
    (slack ``limit_tol``; False when not finite), and its :func:`target_errors`); inf errors for a non-finite q."""
    qc = np.empty(8)
    ok = True
    for i in range(8):
        qc[i] = min(upper[i], max(lower[i], q[i]))
        if not (math.isfinite(qc[i]) and lower[i] - limit_tol <= qc[i] <= upper[i] + limit_tol):
            ok = False
    if not ok:
        for i in range(8):
            if not math.isfinite(qc[i]):
                return qc, False, math.inf, math.inf
    ep, ea = target_errors(qc, prm, p, b, r_des, full_pose)
    return qc, ok, ep, ea
