"""Isosurfaces (sphere radius, outward orientation, closedness, enclosed volume) and PLY round trips."""

import numpy as np
import pytest

from carmnav.ct import Mesh, Volume, isosurface, mask_surface, read_ply, write_ply
from carmnav.errors import InputError
from carmnav.geometry import from_rotvec

R_MM = 8.0
CENTRE = np.array([5.0, -3.0, 12.0])


def _sphere_volume(handed, spacing=(0.7, 0.8, 0.9), n=(30, 28, 26)):
    a = from_rotvec([0.5, -0.2, 0.3])
    a[:3, :3] = a[:3, :3] @ np.diag(spacing)
    if handed == "left":
        a[:3, 0] *= -1
    # Place the grid so that the sphere centre is at the grid's centre voxel.
    a[:3, 3] = CENTRE - a[:3, :3] @ ((np.array(n) - 1) / 2)
    ijk = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), axis=-1)
    p = ijk @ a[:3, :3].T + a[:3, 3]
    dist = np.linalg.norm(p - CENTRE, axis=-1)
    hu = 100.0 * (R_MM - dist) + 200.0  # 200 HU exactly on the sphere, bone-like inside
    return Volume(hu.astype(np.float32), a), dist < R_MM


def _signed_volume(mesh):
    v = mesh.vertices[mesh.faces]
    return float(np.sum(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2]))) / 6.0)


def _check_closed(mesh):
    e = np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2), "the sphere's surface should be closed (every edge shared by two faces)"


@pytest.mark.parametrize("handed", ["right", "left"])
def test_sphere_isosurface_radius_and_orientation(handed):
    vol, _ = _sphere_volume(handed)
    mesh = isosurface(vol, 200.0)
    assert mesh.frame == "ct" and mesh.faces.dtype == np.int64
    r = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    # A linear field is interpolated exactly along grid edges; the distance field is curved, so allow a little.
    assert np.max(np.abs(r - R_MM)) < 0.05 * vol.spacing.min()
    _check_closed(mesh)
    # Outward normals (right-hand rule): positive enclosed volume, close to 4/3 pi r^3.
    assert _signed_volume(mesh) == pytest.approx(4 / 3 * np.pi * R_MM**3, rel=0.02)
    v = mesh.vertices[mesh.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, v.mean(axis=1) - CENTRE) > 0)


@pytest.mark.parametrize("handed", ["right", "left"])
def test_mask_surface_of_ball_within_a_voxel(handed):
    vol, ball = _sphere_volume(handed)
    mesh = mask_surface(ball, vol.ct_from_voxel)
    r = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    assert np.max(np.abs(r - R_MM)) < np.max(vol.spacing)
    assert _signed_volume(mesh) > 0
    _check_closed(mesh)


def test_surface_touching_the_border_is_closed():
    # The volume is padded, so an object cut by the volume's edge still gives a closed surface.
    hu = np.full((10, 10, 10), -1000.0, np.float32)
    hu[:5] = 1000.0
    mesh = isosurface(Volume(hu, np.eye(4)), 0.0)
    _check_closed(mesh)
    # Half-way between the first voxel (1000) and the padding (-1000) at level 0.
    assert mesh.vertices[:, 0].min() == pytest.approx(-0.5)


def test_coarser_step_and_level_outside_range():
    vol, _ = _sphere_volume("right")
    fine, coarse = isosurface(vol, 200.0), isosurface(vol, 200.0, step=2)
    assert 0 < len(coarse.faces) < len(fine.faces)
    with pytest.raises(InputError, match="outside"):
        isosurface(vol, 1e6)


@pytest.mark.parametrize("with_colors", [False, True])
def test_ply_round_trip(tmp_path, with_colors):
    vol, _ = _sphere_volume("left")
    mesh = isosurface(vol, 200.0, step=2)
    colors = (np.arange(len(mesh.vertices) * 3).reshape(-1, 3) % 256).astype(np.uint8) if with_colors else None
    mesh = Mesh(mesh.vertices, mesh.faces, colors, frame="tracker")
    path = tmp_path / "mesh.ply"
    write_ply(mesh, path)
    back = read_ply(path)
    np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=1e-6, atol=1e-5)  # float32 on disk
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert back.frame == "tracker"
    if with_colors:
        np.testing.assert_array_equal(back.colors, colors)
    else:
        assert back.colors is None
    # File size: the header plus 12 (+3) bytes per vertex and 13 per face, nothing else.
    data = path.read_bytes()
    header_len = data.index(b"end_header\n") + len(b"end_header\n")
    assert len(data) == header_len + len(mesh.vertices) * (15 if with_colors else 12) + len(mesh.faces) * 13
    assert f"element vertex {len(mesh.vertices)}".encode() in data[:header_len]


def test_mesh_transformed():
    m = Mesh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    t = from_rotvec([0, 0, np.pi / 2], [10, 0, 0])
    out = m.transformed(t, "tracker")
    np.testing.assert_allclose(out.vertices, [[10, 0, 0], [10, 1, 0], [9, 0, 0]], atol=1e-12)
    assert out.frame == "tracker"


def test_read_ply_bad_files(tmp_path):
    vol, _ = _sphere_volume("right")
    path = tmp_path / "m.ply"
    write_ply(isosurface(vol, 200.0, step=3), path)
    data = path.read_bytes()
    cases = {
        "missing": None,
        "text": b"hello",
        "truncated": data[: len(data) // 2],
        "ascii": data.replace(b"binary_little_endian", b"ascii", 1),
        "count": data.replace(b"element vertex", b"element vertex x", 1),
        "format": data.replace(b"binary_little_endian", b"binary_middle_endian", 1),
        "no-xyz": data.replace(b"property float y", b"property float w", 1),
        "index": data[:-4] + np.array([10**6], "<i4").tobytes(),
    }
    for label, content in cases.items():
        p = tmp_path / f"{label}.ply"
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(InputError) as err:
            read_ply(p)
        assert "\n" not in str(err.value), label


def _cube():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    quads = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]])
    return v * 10.0, quads


def test_read_ascii_ply_with_quads(tmp_path):
    v, quads = _cube()
    lines = ["ply", "format ascii 1.0", "comment made by another tool", f"element vertex {len(v)}",
             "property float x", "property float y", "property float z", "property float nx", "property float ny",
             "property float nz", f"element face {len(quads)}", "property list uchar int vertex_indices",
             "element edge 1", "property int vertex1", "property int vertex2", "end_header"]
    lines += [" ".join(f"{x:g}" for x in (*p, 0, 0, 1)) for p in v]
    lines += ["4 " + " ".join(map(str, q)) for q in quads]
    lines += ["0 1"]
    (tmp_path / "cube.ply").write_text("\n".join(lines) + "\n")
    mesh = read_ply(tmp_path / "cube.ply")
    np.testing.assert_allclose(mesh.vertices, v)
    assert mesh.faces.shape == (12, 3) and mesh.colors is None and mesh.frame == "ct"
    _check_closed(mesh)
    assert _signed_volume(mesh) == pytest.approx(1000.0)  # fans keep the quads' outward winding


def test_read_big_endian_double_ply_with_normals_and_colours(tmp_path):
    v, quads = _cube()
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    header = ["ply", "format binary_big_endian 1.0", f"element vertex {len(v)}", "property double x",
              "property double y", "property double z", "property float nx", "property float ny", "property float nz",
              "property uchar red", "property uchar green", "property uchar blue", f"element face {len(tris)}",
              "property list uchar uint vertex_indices", "end_header"]
    vdt = np.dtype([("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("nx", ">f4"), ("ny", ">f4"), ("nz", ">f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec = np.zeros(len(v), vdt)
    rec["x"], rec["y"], rec["z"] = v.T
    rec["red"] = np.arange(8) * 30
    frec = np.zeros(len(tris), [("n", "u1"), ("i", ">u4", (3,))])
    frec["n"], frec["i"] = 3, tris
    (tmp_path / "c.ply").write_bytes(("\n".join(header) + "\n").encode() + rec.tobytes() + frec.tobytes())
    mesh = read_ply(tmp_path / "c.ply")
    np.testing.assert_array_equal(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.faces, tris)
    np.testing.assert_array_equal(mesh.colors[:, 0], np.arange(8) * 30)
    # Mixed polygon sizes in binary take the record-by-record path.
    frec2 = np.zeros(1, [("n", "u1"), ("i", ">u4", (4,))])
    frec2["n"], frec2["i"] = 4, quads[0]
    header2 = [h if not h.startswith("element face") else "element face 1" for h in header]
    (tmp_path / "q.ply").write_bytes(("\n".join(header2) + "\n").encode() + rec.tobytes() + frec2.tobytes())
    np.testing.assert_array_equal(read_ply(tmp_path / "q.ply").faces, [[0, 3, 2], [0, 2, 1]])


def test_mirroring_transform_keeps_faces_outward():
    vol, _ = _sphere_volume("right")
    mesh = isosurface(vol, 200.0, step=2)
    mirrored = mesh.transformed(np.diag([-1.0, 1.0, 1.0, 1.0]), "mirror")
    assert _signed_volume(mirrored) == pytest.approx(_signed_volume(mesh))
