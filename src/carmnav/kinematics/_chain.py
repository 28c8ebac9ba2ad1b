"""The joint chain written as a product of elementary transforms (ETS), a generic evaluator of it (the
independent second implementation used by the tests and the source of every intermediate frame), and NumPy
references of the closed-form FK and Jacobian of :mod:`carmnav.kinematics._kernels`.

ETS of the mobile C-arm (q_i = reading_i + zero_i; a fixed step has joint index -1):

=====  ===========  ==========  =========================================
frame  step          joint       meaning
=====  ===========  ==========  =========================================
cart   Tx, Ty, Rz   0, 1, 2      base translation on the floor, base yaw
column T(cx,cy,cz)  -           swivel axis at lift 0 in the cart frame
lift   Tz           3           lift (vertical column)
swivel Rz           4           swivel about the vertical column axis
horiz. Tx           5           horizontal arm travel
angular Tx(a1) Rx   6           angular (propeller) rotation about the arm
orbital Tz(a2) Ry   7           orbital rotation of the C in its track
source T(a3,0,-a4)  -           X-ray focal spot, +z = central beam
detector Tz(sdd)    -           detector centre
=====  ===========  ==========  =========================================
"""

from __future__ import annotations

import numpy as np

__all__ = ["ets", "ets_frames", "fk_numpy", "jacobian_numpy", "FRAME_NAMES"]

FRAME_NAMES = ("base", "cart", "column", "lift", "swivel", "horizontal", "angular", "orbital", "source", "detector")


def ets(prm: np.ndarray) -> list[tuple[str, str, float, int]]:
    """The chain as (frame reached after this step or '', kind, constant, joint index) tuples. kind is one of
    tx, ty, tz, rx, ry, rz (joint steps add q[joint] to the constant) or 'T' (constant translation, constant is a
    3-vector)."""
    a1, a2, a3, a4, cx, cy, cz, sdd = (float(v) for v in prm[:8])
    return [
        ("", "tx", 0.0, 0), ("", "ty", 0.0, 1), ("cart", "rz", 0.0, 2),
        ("column", "T", (cx, cy, cz), -1),
        ("lift", "tz", 0.0, 3),
        ("swivel", "rz", 0.0, 4),
        ("horizontal", "tx", 0.0, 5),
        ("", "T", (a1, 0.0, 0.0), -1), ("angular", "rx", 0.0, 6),
        ("", "T", (0.0, 0.0, a2), -1), ("orbital", "ry", 0.0, 7),
        ("source", "T", (a3, 0.0, -a4), -1),
        ("detector", "T", (0.0, 0.0, sdd), -1),
    ]


def _elementary(kind: str, value, n: int) -> np.ndarray:
    t = np.zeros((n, 4, 4))
    t[:, 0, 0] = t[:, 1, 1] = t[:, 2, 2] = t[:, 3, 3] = 1.0
    if kind == "T":
        t[:, :3, 3] = value
        return t
    v = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if kind[0] == "t":
        t[:, "xyz".index(kind[1]), 3] = v
        return t
    c, s = np.cos(v), np.sin(v)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[kind[1]]
    t[:, i, i] = c
    t[:, j, j] = c
    t[:, i, j] = -s
    t[:, j, i] = s
    return t


def ets_frames(qs, prm) -> dict[str, np.ndarray]:
    """base_from_<frame> (N, 4, 4) for every named frame, by multiplying the elementary transforms in order.
    qs : (N, 8) joint readings; prm : device parameter vector (see _kernels)."""
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    n = qs.shape[0]
    qm = qs + prm[8:16]
    acc = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    frames = {"base": acc.copy()}
    for name, kind, const, joint in ets(prm):
        value = const if joint < 0 else const + qm[:, joint]
        acc = acc @ _elementary(kind, value, n)
        if name:
            frames[name] = acc.copy()
    return frames


def fk_numpy(qs, prm) -> np.ndarray:
    """Vectorised closed-form base_from_source (N, 4, 4): the NumPy reference of ``_kernels.fk_batch``."""
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    qm = qs + prm[8:16]
    a1, a2, a3, a4, cx, cy, cz = prm[:7]
    d1, d2, t3, d4, t5, d6, t7, t8 = qm.T
    c3, s3 = np.cos(t3), np.sin(t3)
    cp, sp = np.cos(t3 + t5), np.sin(t3 + t5)
    c7, s7 = np.cos(t7), np.sin(t7)
    c8, s8 = np.cos(t8), np.sin(t8)
    m = np.zeros((qs.shape[0], 3, 3))
    m[:, 0, 0], m[:, 0, 2] = c8, s8
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = s7 * s8, c7, -s7 * c8
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = -c7 * s8, s7, c7 * c8
    rz = np.zeros_like(m)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = cp, -sp, sp, cp, 1.0
    ux = a3 * c8 - a4 * s8
    uz = a2 - a3 * s8 - a4 * c8
    r = np.stack([d6 + a1 + ux, -s7 * uz, c7 * uz], axis=1)
    out = np.zeros((qs.shape[0], 4, 4))
    out[:, :3, :3] = rz @ m
    out[:, :3, 3] = np.einsum("nij,nj->ni", rz, r)
    out[:, 0, 3] += d1 + c3 * cx - s3 * cy
    out[:, 1, 3] += d2 + s3 * cx + c3 * cy
    out[:, 2, 3] += cz + d4
    out[:, 3, 3] = 1.0
    return out


def jacobian_numpy(qs, prm) -> np.ndarray:
    """Geometric Jacobian (N, 6, 8) at the source from the ETS frames: column j is (z_j, 0) for a prismatic joint
    along z_j and (z_j x (p - o_j), z_j) for a revolute one (base frame). Reference of ``_kernels.jac_batch``."""
    frames_before = _joint_frames(qs, prm)
    p = ets_frames(qs, prm)["source"][:, :3, 3]
    n = p.shape[0]
    jac = np.zeros((n, 6, 8))
    for j, (t, kind) in enumerate(frames_before):
        axis = t[:, :3, "xyz".index(kind[1])]
        if kind[0] == "t":
            jac[:, :3, j] = axis
        else:
            jac[:, :3, j] = np.cross(axis, p - t[:, :3, 3])
            jac[:, 3:, j] = axis
    return jac


def _joint_frames(qs, prm):
    """For each joint, (base_from_frame just before the joint's elementary step, kind)."""
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    n = qs.shape[0]
    qm = qs + prm[8:16]
    acc = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    out = [None] * 8
    for _name, kind, const, joint in ets(prm):
        if joint >= 0:
            out[joint] = (acc.copy(), kind)
        value = const if joint < 0 else const + qm[:, joint]
        acc = acc @ _elementary(kind, value, n)
    return out
