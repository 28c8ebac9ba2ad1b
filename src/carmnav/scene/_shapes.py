"""Closed triangle meshes of simple solids (box, cylinder, capsule, tube arc, cone), in their own frame, mm.

Every function returns ``(vertices (V, 3) float64, faces (F, 3) int64)`` with outward-facing, counter-clockwise
triangles (right-hand rule), so the divergence-theorem volume of each mesh is positive (the tests check it against
the solid's analytic volume).
"""

from __future__ import annotations

import numpy as np

__all__ = ["box", "cylinder", "capsule", "tube_arc", "pyramid", "cone_fan", "mesh_volume", "merge", "decimate"]


def box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box from corner ``lo`` (3,) to ``hi`` (3,), mm: 8 vertices, 12 triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    # vertex index = x + 2 y + 4 z (bits)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    f = [[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads]
    return v, np.array(f, dtype=np.int64)


def cylinder(radius_mm: float, z0_mm: float, z1_mm: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Cylinder about the local z axis from z0 to z1 (z1 > z0), an n-gon prism (its volume is the n-gon's area
    ``n/2 r^2 sin(2 pi/n)`` times the height)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius_mm * np.cos(t), radius_mm * np.sin(t)], axis=1)
    v = np.vstack([np.column_stack([ring, np.full(n, z0_mm)]), np.column_stack([ring, np.full(n, z1_mm)]),
                   [[0, 0, z0_mm], [0, 0, z1_mm]]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(f, dtype=np.int64)


def _frame_along(d: np.ndarray) -> np.ndarray:
    """A right-handed rotation whose third column is the unit vector d."""
    z = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def capsule(p0_mm, p1_mm, radius_mm: float, n: int = 16, n_lat: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Capsule: the points within ``radius_mm`` of the segment p0-p1 (a sphere for p0 = p1), as a UV mesh of two
    hemispheres joined by a cylinder (inscribed polygons, so its volume is slightly below the analytic one)."""
    p0, p1 = np.asarray(p0_mm, float), np.asarray(p1_mm, float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    rot = _frame_along(d) if length > 1e-9 else np.eye(3)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rings = []
    # latitude rings from the bottom pole (-pi/2) to the top pole (+pi/2), the equator duplicated (one per cap)
    lats = np.concatenate([np.linspace(-np.pi / 2, 0, n_lat + 1)[1:], np.linspace(0, np.pi / 2, n_lat + 1)[:-1]])
    for k, phi in enumerate(lats):
        zc = 0.0 if k < n_lat else length
        rings.append(np.column_stack([radius_mm * np.cos(phi) * np.cos(t), radius_mm * np.cos(phi) * np.sin(t),
                                      np.full(n, zc + radius_mm * np.sin(phi))]))
    v = np.vstack(rings + [[[0, 0, -radius_mm]], [[0, 0, length + radius_mm]]])
    nr = len(rings)
    bottom, top = nr * n, nr * n + 1
    f = []
    for r in range(nr - 1):
        for i in range(n):
            j = (i + 1) % n
            a, b, c, e = r * n + i, r * n + j, (r + 1) * n + j, (r + 1) * n + i
            f += [[a, b, c], [a, c, e]]
    for i in range(n):
        j = (i + 1) % n
        f += [[bottom, j, i], [top, (nr - 1) * n + i, (nr - 1) * n + j]]
    return v @ rot.T + p0, np.array(f, dtype=np.int64)


def tube_arc(centre_mm, radius_mm: float, angle0_rad: float, angle1_rad: float, half_width_mm: float,
             half_depth_mm: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The C: a rectangular-section tube along the arc ``centre + radius (cos t, 0, sin t)`` in the local x-z
    plane, t from angle0 to angle1 (> angle0), radial half width and half depth along y, closed at both ends."""
    c = np.asarray(centre_mm, float)
    ts = np.linspace(angle0_rad, angle1_rad, n)
    v = []
    for t in ts:
        e = np.array([np.cos(t), 0.0, np.sin(t)])
        for dr, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            v.append(c + (radius_mm + dr * half_width_mm) * e + [0.0, dy * half_depth_mm, 0.0])
    v = np.array(v)
    f = []
    for k in range(n - 1):
        for s in range(4):
            a, b = 4 * k + s, 4 * k + (s + 1) % 4
            f += [[a, 4 * (k + 1) + s, 4 * (k + 1) + (s + 1) % 4], [a, 4 * (k + 1) + (s + 1) % 4, b]]
    f += [[0, 1, 2], [0, 2, 3]]
    e0 = 4 * (n - 1)
    f += [[e0, e0 + 2, e0 + 1], [e0, e0 + 3, e0 + 2]]
    f = np.array(f, dtype=np.int64)
    if mesh_volume(v, f) < 0:  # orientation depends on the sweep sense in x-z; make it outward
        f = f[:, ::-1].copy()
    return v, f


def pyramid(apex_mm, corners_mm) -> tuple[np.ndarray, np.ndarray]:
    """The rectangular X-ray cone: the pyramid from ``apex`` (3,) to the four base ``corners`` (4, 3), closed."""
    v = np.vstack([np.asarray(apex_mm, float)[None], np.asarray(corners_mm, float)])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [1, 3, 2], [1, 4, 3]], dtype=np.int64)
    if mesh_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def cone_fan(apex_mm, centre_mm, radius_mm: float, n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """The circular X-ray cone: apex to a disc of ``radius_mm`` about ``centre`` in the plane z = centre z
    (local frame: the beam along +z), closed by the disc."""
    c = np.asarray(centre_mm, float)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([c[0] + radius_mm * np.cos(t), c[1] + radius_mm * np.sin(t), np.full(n, c[2])])
    v = np.vstack([np.asarray(apex_mm, float)[None], ring, c[None]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[0, 1 + j, 1 + i], [n + 1, 1 + i, 1 + j]]
    f = np.array(f, dtype=np.int64)
    if mesh_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def mesh_volume(vertices, faces) -> float:
    """Signed volume (mm^3) of a closed triangle mesh by the divergence theorem (positive: outward faces)."""
    v = np.asarray(vertices, float)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def merge(*meshes) -> tuple[np.ndarray, np.ndarray]:
    """One mesh from several ``(vertices, faces)`` pairs."""
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(np.asarray(v, float))
        fs.append(np.asarray(f, np.int64) + off)
        off += len(v)
    return np.vstack(vs), np.vstack(fs)


def decimate(vertices, faces, max_faces: int) -> tuple[np.ndarray, np.ndarray, float]:
    """A mesh with at most ``max_faces`` triangles by vertex clustering (Rossignac and Borrel): the vertices in
    each cube of a grid are merged into their mean; triangles that collapse (two corners in one cube) and
    duplicates are dropped, the others keep their winding. The cube's edge (mm) starts at the one that leaves about
    ``max_faces / 2`` vertices on the surface's area and grows by 25 % until the mesh fits.

    Returns ``(vertices, faces, cell_mm)``; every vertex moves by at most the cube's diagonal, sqrt(3) cell_mm. A
    mesh already small enough is returned unchanged (cell_mm 0). For display (the browser), not for measurement."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if len(f) <= max_faces:
        return v, f, 0.0
    if max_faces < 4:
        raise ValueError(f"max_faces must be >= 4, got {max_faces}")
    tri = v[f]
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    cell = max(np.sqrt(area / (max_faces / 2.0)), 1e-9)
    lo = v.min(axis=0)
    while True:
        keys = np.floor((v - lo) / cell).astype(np.int64)
        _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        cluster = cluster.reshape(-1)
        nf = cluster[f]
        keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
        nf = nf[keep]
        # one triangle per set of corners (the first winding seen)
        _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
        nf = nf[np.sort(first)]
        if len(nf) <= max_faces:
            break
        cell *= 1.25
    nv = np.zeros((len(counts), 3))
    np.add.at(nv, cluster, v)
    nv /= counts[:, None]
    used = np.unique(nf)  # drop the vertices of clusters left without a triangle
    remap = np.full(len(nv), -1, np.int64)
    remap[used] = np.arange(len(used))
    return nv[used], remap[nf], float(cell)
