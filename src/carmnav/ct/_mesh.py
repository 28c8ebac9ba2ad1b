"""Triangle meshes: isosurfaces of volumes (scikit-image marching cubes) and PLY files."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav._atomic import atomic_write
from carmnav.ct._volume import Volume
from carmnav.errors import InputError

__all__ = ["Mesh", "isosurface", "mask_surface", "write_ply", "read_ply"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """vertices : (N, 3) float, mm, in ``frame``; faces : (M, 3) int; colors : (N, 3) uint8 or None."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None
    frame: str = "ct"

    def transformed(self, a_from_frame: np.ndarray, frame: str) -> Mesh:
        """The mesh in frame ``frame``; a mirroring transform (det < 0) reverses the faces to keep them outward."""
        from carmnav.geometry import apply  # here, so that importing carmnav.ct does not load scipy

        v = apply(a_from_frame, self.vertices)
        faces = self.faces[:, ::-1] if np.linalg.det(a_from_frame[:3, :3]) < 0 else self.faces
        return Mesh(v, faces, self.colors, frame)


def _marching(values: np.ndarray, level: float, ct_from_voxel: np.ndarray, step: int) -> Mesh:
    from skimage.measure import marching_cubes

    from carmnav.geometry import apply

    if not (values.min() < level < values.max()):
        raise InputError(f"isosurface level {level} is outside the volume's value range "
                         f"[{values.min():.1f}, {values.max():.1f}]")
    padded = np.pad(values, 1, mode="constant", constant_values=values.min())
    verts, faces, _, _ = marching_cubes(padded, level=level, step_size=step, allow_degenerate=False)
    verts -= 1.0
    v = apply(ct_from_voxel, verts)
    # scikit-image winds the triangles clockwise seen from the low-value (outer) side, i.e. its right-hand-rule
    # normals point into the object in index space. Reverse them for outward normals, unless the affine is
    # left-handed (LAS, ...), which mirrors the winding once more.
    if np.linalg.det(ct_from_voxel[:3, :3]) > 0:
        faces = faces[:, ::-1]
    return Mesh(v, faces.astype(np.int64))


def isosurface(volume: Volume, level_hu: float, step: int = 1) -> Mesh:
    """Isosurface of ``volume`` at ``level_hu`` (e.g. 200 HU for bone, -300 HU for skin), CT frame.

    Triangles wind counter-clockwise seen from outside (the brighter side is inside), so right-hand-rule face
    normals point outward, for right- and left-handed affines alike. The volume is padded, so surfaces cut by
    the volume's edge are closed there.
    """
    return _marching(volume.hu, float(level_hu), volume.ct_from_voxel, step)


def mask_surface(mask: np.ndarray, ct_from_voxel: np.ndarray, step: int = 1) -> Mesh:
    """Surface of a boolean mask (level 0.5), CT frame, wound as :func:`isosurface` (outward normals)."""
    return _marching(mask.astype(np.float32), 0.5, ct_from_voxel, step)


def write_ply(mesh: Mesh, path) -> None:
    """Write a binary little-endian PLY (vertex colours when present), atomically."""
    v = np.asarray(mesh.vertices, dtype="<f4")
    f = np.asarray(mesh.faces, dtype="<i4")
    has_color = mesh.colors is not None
    header = ["ply", "format binary_little_endian 1.0", f"comment frame {mesh.frame} units mm",
              f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if has_color:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("r", "u1"), ("g", "u1"), ("b", "u1")] if has_color else [])
    vrec = np.empty(len(v), dtype=vdt)
    vrec["x"], vrec["y"], vrec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if has_color:
        c = np.asarray(mesh.colors, dtype=np.uint8)
        vrec["r"], vrec["g"], vrec["b"] = c[:, 0], c[:, 1], c[:, 2]
    frec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    frec["n"] = 3
    frec["i"] = f

    def _write(p):
        with open(p, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vrec.tobytes())
            fh.write(frec.tobytes())

    atomic_write(path, _write, suffix=".ply")


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _ply_header(path, data: bytes):
    """(format, elements, data offset, frame).

    Elements are [name, count, properties], a property (name, type) or, for lists, (name, (count type, item type)).
    """
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    nl = data.find(b"\n", end)
    off = len(data) if nl < 0 else nl + 1
    fmt, frame, elements = None, "ct", []
    try:
        for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[:2] == ["comment", "frame"] and len(parts) > 2:
                frame = parts[2]
            elif parts[0] == "element":
                elements.append([parts[1], int(parts[2]), []])
                if elements[-1][1] < 0:
                    raise ValueError("negative count")
            elif parts[0] == "property":
                if not elements:
                    raise ValueError("property before any element")
                if parts[1] == "list":
                    elements[-1][2].append((parts[4], (_PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]])))
                else:
                    elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    except (IndexError, ValueError, KeyError):
        raise InputError(f"{path}: malformed PLY header line {line.strip()[:80]!r}") from None
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InputError(f"{path}: unsupported PLY format {fmt!r}; use ascii or binary PLY")
    return fmt, elements, off, frame


def _uniform_triangles(data: bytes, off: int, count: int, order: str, ptype) -> bool:
    """Whether ``count`` binary list records at ``off`` all hold exactly 3 items."""
    if isinstance(ptype, str):
        return False
    dt = np.dtype([("n", order + ptype[0]), ("i", order + ptype[1], (3,))])
    if len(data) < off + count * dt.itemsize:
        return False
    return bool(np.all(np.frombuffer(data, dtype=dt, count=count, offset=off)["n"] == 3))


def _ply_polygons_to_triangles(path, polys, nv: int) -> np.ndarray:
    if isinstance(polys, np.ndarray):  # already (M, 3)
        polys = polys.reshape(-1, 3)
        if polys.size and (polys.min() < 0 or polys.max() >= nv):
            raise InputError(f"{path}: face vertex indices out of range 0..{nv - 1}")
        return polys
    tris = [np.stack([p[np.zeros(len(p) - 2, int)], p[1:-1], p[2:]], axis=1) for p in polys if len(p) >= 3]
    faces = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        raise InputError(f"{path}: face vertex indices out of range 0..{nv - 1}")
    return faces


def read_ply(path) -> Mesh:
    """Read a PLY mesh (binary little/big-endian or ASCII), as written by :func:`write_ply` or other tools.

    Vertices need ``x y z`` (any numeric type); ``red green blue`` become colours; other vertex properties
    (normals, ...) are skipped. Faces (``vertex_indices`` or ``vertex_index`` lists) with more than three
    corners are split into triangle fans. Raises :class:`~carmnav.errors.InputError` naming the problem for a
    missing, truncated or unsupported file.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise InputError(f"{path}: PLY file cannot be read ({e.strerror or e})") from None
    fmt, elements, off, frame = _ply_header(path, data)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: PLY file has no vertex element")
    vertex_props = [p for p, _ in elements[names.index("vertex")][2]]
    if not {"x", "y", "z"} <= set(vertex_props):
        raise InputError(f"{path}: PLY vertices need x, y and z properties, got {vertex_props}")
    order = ">" if fmt == "binary_big_endian" else "<"
    verts = colors = None
    faces = np.zeros((0, 3), np.int64)
    tokens = data[off:].split() if fmt == "ascii" else None
    pos = 0
    truncated = InputError(f"{path}: PLY file is truncated (fewer data than its header announces)")
    for name, count, props in elements:
        scalar = all(isinstance(t, str) for _, t in props)
        if fmt != "ascii" and scalar:
            dt = np.dtype([(p, order + t) for p, t in props])
            if len(data) < off + count * dt.itemsize:
                raise truncated
            rec = np.frombuffer(data, dtype=dt, count=count, offset=off)
            off += count * dt.itemsize
            cols = {p: rec[p] for p, _ in props}
        elif fmt == "ascii":
            cols = {p: [] for p, _ in props}
            try:
                for _ in range(count):
                    for p, t in props:
                        if isinstance(t, str):
                            cols[p].append(float(tokens[pos]))
                            pos += 1
                        else:
                            n = int(tokens[pos])
                            cols[p].append(np.array(tokens[pos + 1:pos + 1 + n], dtype=float).astype(np.int64))
                            if len(cols[p][-1]) != n:
                                raise IndexError
                            pos += 1 + n
            except IndexError:
                raise truncated from None
            except ValueError:
                raise InputError(f"{path}: non-numeric value in the PLY data of element {name!r}") from None
        elif len(props) == 1 and _uniform_triangles(data, off, count, order, props[0][1]):
            # Fast path: one list property, all of length 3 (triangle meshes as write_ply writes them).
            ct, it = props[0][1]
            dt = np.dtype([("n", order + ct), ("i", order + it, (3,))])
            rec = np.frombuffer(data, dtype=dt, count=count, offset=off)
            off += count * dt.itemsize
            cols = {props[0][0]: rec["i"].astype(np.int64)}
        else:  # binary with lists of other lengths: walk the records
            cols = {p: [] for p, _ in props}
            for _ in range(count):
                for p, t in props:
                    if isinstance(t, str):
                        item = np.dtype(order + t)
                        if off + item.itemsize > len(data):
                            raise truncated
                        cols[p].append(np.frombuffer(data, item, 1, off)[0])
                        off += item.itemsize
                    else:
                        ct, it = np.dtype(order + t[0]), np.dtype(order + t[1])
                        if off + ct.itemsize > len(data):
                            raise truncated
                        n = int(np.frombuffer(data, ct, 1, off)[0])
                        off += ct.itemsize
                        if n < 0 or off + n * it.itemsize > len(data):
                            raise truncated
                        cols[p].append(np.frombuffer(data, it, n, off).astype(np.int64))
                        off += n * it.itemsize
        if name == "vertex":
            verts = np.stack([np.asarray(cols[k], dtype=float) for k in ("x", "y", "z")], axis=1).reshape(-1, 3)
            if {"red", "green", "blue"} <= set(cols):
                colors = np.stack([np.asarray(cols[k]) for k in ("red", "green", "blue")], axis=1)
                colors = np.clip(colors, 0, 255).astype(np.uint8)
        elif name == "face":
            key = next((p for p in ("vertex_indices", "vertex_index") if p in cols), None)
            if key is None:
                raise InputError(f"{path}: PLY faces need a vertex_indices list property")
            faces = _ply_polygons_to_triangles(path, cols[key], len(verts) if verts is not None else 0)
    if not np.all(np.isfinite(verts)):
        raise InputError(f"{path}: PLY vertices contain NaN or infinite coordinates")
    return Mesh(verts, faces, colors, frame)
