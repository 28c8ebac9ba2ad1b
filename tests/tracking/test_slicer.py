"""Slicer files: ITK transforms in Slicer's resampling/LPS convention (read back by SimpleITK), LPS models with
their SPACE tag, the detector image as NRRD in place, and `carmnav export-slicer`."""

import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial.transform import Rotation

from carmnav.ct import read_ply
from carmnav.geometry import Projector, apply, make_transform
from carmnav.tracking.slicer import (
    cone_mesh,
    read_slicer_transform,
    write_detector_image,
    write_lps_ply,
    write_slicer_transform,
    write_vtk_model,
)

F = np.array([-1.0, -1.0, 1.0])


def _pose(seed):
    rng = np.random.default_rng(seed)
    return make_transform(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-800, 800, 3))


@pytest.mark.parametrize("suffix", [".tfm", ".h5"])
def test_transform_file_is_itks_resampling_transform_in_lps(tmp_path, suffix):
    m = _pose(1)  # parent_from_child, e.g. tracker_from_ct
    path = write_slicer_transform(tmp_path / f"CtToTracker{suffix}", m)
    tx = sitk.ReadTransform(str(path))
    rng = np.random.default_rng(2)
    p_child = rng.uniform(-300, 300, (10, 3))
    p_parent = apply(m, p_child)
    # ITK maps the fixed (parent) space to the moving (child) one, both LPS (Slicer's transforms docs)
    got = np.array([tx.TransformPoint(tuple(F * p)) for p in p_parent])
    assert np.allclose(got, F * p_child, atol=1e-6)
    assert np.allclose(read_slicer_transform(path), m, atol=1e-9)
    with pytest.raises(Exception, match="rigid"):
        write_slicer_transform(tmp_path / "bad.tfm", np.diag([2.0, 1, 1, 1]))


def _projector():
    return Projector(1000.0, (40, 60), (1.5, 1.2), None, _pose(3))


def _signed_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)


def test_cone_mesh_is_the_closed_pyramid_of_the_detector():
    proj = _projector()
    cone = cone_mesh(proj)
    assert np.allclose(cone.vertices[0], proj.source_position)
    # the base corners project onto the detector's outer pixel edges (the projector's own matrix)
    uv = proj.project(cone.vertices[1:5])
    assert np.allclose(np.sort(np.unique(np.round(uv[:, 0], 6))), [-0.5, 59.5])
    assert np.allclose(np.sort(np.unique(np.round(uv[:, 1], 6))), [-0.5, 39.5])
    # closed, outward: the divergence-theorem volume is the pyramid's base area * height / 3
    edges = np.sort(np.concatenate([cone.faces[:, [0, 1]], cone.faces[:, [1, 2]], cone.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    area = (60 * 1.2) * (40 * 1.5)
    assert np.isclose(_signed_volume(cone.vertices, cone.faces), area * 1000.0 / 3, rtol=1e-9)
    circ = cone_mesh(proj, "circular", segments=256)
    r = 0.5 * 40 * 1.5
    assert np.isclose(_signed_volume(circ.vertices, circ.faces), np.pi * r * r * 1000.0 / 3, rtol=1e-3)


def test_models_are_written_in_lps_with_their_space_tag(tmp_path):
    cone = cone_mesh(_projector())
    vtk = write_vtk_model(tmp_path / "cone.vtk", cone).read_text().splitlines()
    assert "SPACE=LPS" in vtk[1] and vtk[4].startswith("POINTS 6")
    pts = np.array([[float(x) for x in line.split()] for line in vtk[5:11]])
    assert np.allclose(pts, F * cone.vertices, atol=1e-5)
    ply = write_lps_ply(tmp_path / "cone.ply", cone)
    assert "comment SPACE=LPS" in ply.read_text()
    back = read_ply(ply)  # carmnav's own PLY reader, ASCII path
    assert np.allclose(back.vertices, F * cone.vertices, atol=1e-3) and np.array_equal(back.faces, cone.faces)


def test_detector_image_nrrd_puts_each_pixel_on_the_detector(tmp_path):
    proj = _projector()
    image = np.random.default_rng(4).random((40, 60)).astype(np.float32)
    img = sitk.ReadImage(str(write_detector_image(tmp_path / "preview.nrrd", image, proj)))
    assert img.GetSize() == (60, 40, 1)
    for u, v in [(0, 0), (59, 39), (12.5, 30.25), (30, 7)]:
        p_lps = np.array(img.TransformContinuousIndexToPhysicalPoint((float(u), float(v), 0.0)))
        assert np.allclose(F * p_lps, proj.pixel_to_detector([[u, v]])[0], atol=1e-4)
    arr = sitk.GetArrayFromImage(img)
    assert arr.shape == (1, 40, 60) and np.array_equal(arr[0], image)


def test_cli_export_slicer_on_a_plan_session(tmp_path, capsys):
    from carmnav.cli._main import main
    from carmnav.geometry import from_euler
    from carmnav.io import write_json
    from carmnav.kinematics import load_device

    dev = load_device("arcadis-varic")
    t_base = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])
    t_src = t_base @ dev.fk(dev.home)
    write_json(tmp_path / "plan.json", {"source_pose": {}, "mode": "translation", "tracker_from_source": t_src,
                                        "tracker_from_base": t_base, "cone": "circular",
                                        "detector": {"sdd_mm": dev.sdd_mm, "size_px": list(dev.size_px),
                                                     "pixel_spacing_mm": list(dev.pixel_spacing_mm)}})
    with pytest.raises(SystemExit) as e:
        main(["export-slicer", str(tmp_path)])
    assert e.value.code == 0
    out = tmp_path / "slicer"
    assert {p.name for p in out.iterdir()} == {"SourcePlanToTracker.tfm", "BaseToTracker.tfm", "cone.vtk",
                                                "cone.ply", "housings.vtk"}
    assert np.allclose(read_slicer_transform(out / "SourcePlanToTracker.tfm"), t_src, atol=1e-9)
    capsys.readouterr()
    for args in (["export-slicer", str(tmp_path / "nope")], ["export-slicer", str(tmp_path), "--ct", "x.nii.gz"]):
        with pytest.raises(SystemExit) as e:
            main(args)
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith("carmnav: error:") and len(err.strip().splitlines()) == 1


def test_export_with_the_ct_places_ct_skin_and_preview(tmp_path, phantom_coarse):
    from carmnav.tracking.slicer import export_slicer

    ph = phantom_coarse
    t_ct = make_transform(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0, 0, 970.0])
    dev_proj = Projector(1000.0, (64, 64), (2.0, 2.0), None,
                         make_transform(np.eye(3), [0.0, 0.0, 970.0 - 600.0]))  # a vertical beam up through it
    plan = {"tracker_from_source": dev_proj.tracker_from_source, "tracker_from_base": np.eye(4),
            "detector": {"sdd_mm": 1000.0, "size_px": [64, 64], "pixel_spacing_mm": [2.0, 2.0]}}
    skin = ph.skin_mesh()
    names = {p.name for p in export_slicer(tmp_path / "s", plan, ph.volume, t_ct, skin, preview_factor=1)}
    assert {"CtToTracker.tfm", "ct.nrrd", "preview.nrrd", "skin.vtk"} <= names
    assert np.allclose(read_slicer_transform(tmp_path / "s" / "CtToTracker.tfm"), t_ct, atol=1e-9)
    header = (tmp_path / "s" / "ct.nrrd").read_bytes()[:400]
    assert b"encoding: gzip" in header  # written compressed in one pass
    assert not list((tmp_path / "s").glob("*.raw.nrrd")) and not list((tmp_path / "s").glob(".*"))
    ct = sitk.ReadImage(str(tmp_path / "s" / "ct.nrrd"))
    assert np.array_equal(sitk.GetArrayFromImage(ct).transpose(2, 1, 0), np.round(ph.volume.hu).astype(np.int16))
    for ijk in [(0, 0, 0), (5, 7, 3)]:
        p_lps = np.array(ct.TransformIndexToPhysicalPoint(ijk))
        assert np.allclose(F * p_lps, apply(ph.volume.ct_from_voxel, np.array(ijk, float)), atol=1e-3)
    prev = sitk.GetArrayFromImage(sitk.ReadImage(str(tmp_path / "s" / "preview.nrrd")))[0]
    assert prev[32, 32] > 1.0 and prev[0, 0] < prev[32, 32]  # through the body at the centre
    vtk = (tmp_path / "s" / "skin.vtk").read_text().splitlines()
    first = np.array([float(x) for x in vtk[5].split()])
    assert np.allclose(first, F * apply(t_ct, skin.vertices[0]), atol=1e-4)
