"""Triangle meshes: isosurfaces of volumes (scikit-image marching cubes) and PLY files."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.ct._io import atomic_write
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
        v = self.vertices @ a_from_frame[:3, :3].T + a_from_frame[:3, 3]
        return Mesh(v, self.faces, self.colors, frame)


def _marching(values: np.ndarray, level: float, ct_from_voxel: np.ndarray, step: int) -> Mesh:
    from skimage.measure import marching_cubes

    if not (values.min() < level < values.max()):
        raise InputError(f"isosurface level {level} is outside the volume's value range "
                         f"[{values.min():.1f}, {values.max():.1f}]")
    padded = np.pad(values, 1, mode="constant", constant_values=values.min())
    verts, faces, _, _ = marching_cubes(padded, level=level, step_size=step, allow_degenerate=False)
    verts -= 1.0
    v = verts @ ct_from_voxel[:3, :3].T + ct_from_voxel[:3, 3]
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


def read_ply(path) -> Mesh:
    """Read a binary little-endian triangle PLY written by :func:`write_ply` (x, y, z, optional rgb).

    Raises :class:`~carmnav.errors.InputError` naming the problem for a missing, truncated or unsupported file.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise InputError(f"{path}: PLY file cannot be read ({e.strerror or e})") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    header = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise InputError(f"{path}: only binary little-endian PLY is supported")
    nv = nf = 0
    props = []
    frame = "ct"
    try:
        for line in header:
            parts = line.split()
            if parts[:2] == ["element", "vertex"]:
                nv = int(parts[2])
            elif parts[:2] == ["element", "face"]:
                nf = int(parts[2])
            elif parts[:1] == ["property"] and parts[1] != "list" and nf == 0:
                props.append(parts[2])
            elif parts[:2] == ["comment", "frame"]:
                frame = parts[2]
    except (IndexError, ValueError):
        raise InputError(f"{path}: malformed PLY header line {line!r}") from None
    if nv < 0 or nf < 0:
        raise InputError(f"{path}: negative element count in the PLY header")
    if props[:3] != ["x", "y", "z"] or props[3:] not in ([], ["red", "green", "blue"]):
        raise InputError(f"{path}: vertex properties {props} are not supported; write_ply gives x y z [red green blue]")
    has_color = bool(props[3:])
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("r", "u1"), ("g", "u1"), ("b", "u1")] if has_color else [])
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    off = end + len(b"end_header\n")
    need = off + nv * np.dtype(vdt).itemsize + nf * fdt.itemsize
    if len(data) < need:
        raise InputError(f"{path}: PLY file is truncated ({len(data)} bytes, the header announces {need})")
    vrec = np.frombuffer(data, dtype=vdt, count=nv, offset=off)
    off += vrec.nbytes
    frec = np.frombuffer(data, dtype=fdt, count=nf, offset=off)
    if np.any(frec["n"] != 3):
        raise InputError(f"{path}: only triangle faces are supported")
    faces = frec["i"].astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        raise InputError(f"{path}: face vertex indices out of range 0..{nv - 1}")
    verts = np.stack([vrec["x"], vrec["y"], vrec["z"]], axis=1).astype(float)
    colors = np.stack([vrec["r"], vrec["g"], vrec["b"]], axis=1) if has_color else None
    return Mesh(verts, faces.reshape(-1, 3), colors, frame)
