import numpy as np
import pytest

from carmnav.ct import hu_to_mu, load_labels, load_volume, read_ply, roi
from carmnav.errors import InputError
from carmnav.io import read_json
from carmnav.phantom import PhantomConfig, make_phantom


def test_deterministic_and_seed_dependent():
    cfg = PhantomConfig(spacing_mm=3.0)
    a, b, c = make_phantom(3, cfg), make_phantom(3, cfg), make_phantom(4, cfg)
    assert np.array_equal(a.volume.hu, b.volume.hu)
    assert np.array_equal(a.markers_ct, b.markers_ct)
    assert not np.array_equal(a.markers_ct, c.markers_ct)


def test_vertebrae_order_and_anatomy(phantom_coarse):
    ph = phantom_coarse
    centres = [roi(ph.labels, f"vertebrae_L{i}").centre_ct for i in range(1, 6)]
    z = [c[2] for c in centres]
    assert all(z[i] > z[i + 1] + 25 for i in range(4)), "L1 is superior, each level ~35 mm apart"
    for i in range(1, 6):
        r = roi(ph.labels, f"vertebrae_L{i}")
        # posterior elements make the vertebra extend further posterior (-y) than anterior from the body
        assert r.bbox_min_ct[1] < r.centre_ct[1] - 40
        # the thinnest principal axis is the spine's long (superior-inferior) axis: the endplate normal
        assert abs(r.axes_ct[2, 2]) > 0.9


def test_cortical_shell_brighter_than_core(phantom_coarse):
    ph = make_phantom(0, PhantomConfig(spacing_mm=1.0))
    r = roi(ph.labels, "vertebrae_L3")
    ijk = np.round(ph.volume.voxel_from_ct @ np.r_[r.centre_ct + [0, 6, 0], 1])[:3].astype(int)
    core = ph.volume.hu[tuple(ijk)]
    line = ph.volume.hu[ijk[0], ijk[1]:, ijk[2]]
    lab = ph.labels.labels[ijk[0], ijk[1]:, ijk[2]]
    edge = line[: np.argmax(lab != 3)]  # up to the anterior surface of the body
    assert core < 400 and edge.max() > 900


def test_markers_on_surface_and_spaced(phantom_coarse):
    ph = phantom_coarse
    cfg = ph.config
    assert ph.markers_ct.shape == (11, 3)
    d = np.linalg.norm(ph.markers_ct[:, None] - ph.markers_ct[None], axis=2)
    assert d[np.triu_indices(11, 1)].min() >= 35
    a, b = cfg.body_size_mm[0] / 2, cfg.body_size_mm[1] / 2
    f = (np.abs(ph.markers_ct[:, 0] / a) ** 4 + np.abs(ph.markers_ct[:, 1] / b) ** 4) ** 0.25
    assert np.all(f > 1.0), "marker centres lie just outside the skin (they sit on it)"
    for m in range(11):
        mask = ph.labels.mask(f"marker_M{m + 1}")
        vox = np.argwhere(mask).mean(axis=0)
        centre = ph.volume.ct_from_voxel[:3, :3] @ vox + ph.volume.ct_from_voxel[:3, 3]
        assert np.linalg.norm(centre - ph.markers_ct[m]) < 0.5
        # volume of a 14 mm sphere, within voxelisation error at 2 mm
        assert abs(mask.sum() * 8.0 - 4 / 3 * np.pi * 7**3) / (4 / 3 * np.pi * 7**3) < 0.15


def test_left_right_asymmetry(phantom_coarse):
    """Right transverse processes are longer (RAS +x = patient right), so mirrored images are detectable."""
    ph = phantom_coarse
    r = roi(ph.labels, "vertebrae_L3")
    assert r.bbox_max_ct[0] > -r.bbox_min_ct[0] + 3


def test_save_writes_readable_files(tmp_path, phantom_coarse):
    paths = phantom_coarse.save(tmp_path)
    vol = load_volume(paths["ct"])
    assert np.allclose(vol.ct_from_voxel, phantom_coarse.volume.ct_from_voxel)
    assert np.array_equal(vol.hu, np.round(phantom_coarse.volume.hu))
    lab = load_labels(paths["labels"])
    assert lab.names[3] == "vertebrae_L3"
    assert np.array_equal(lab.labels, phantom_coarse.labels.labels)
    markers = read_json(paths["markers"])
    assert markers["frame"] == "ct" and len(markers["markers"]) == 11
    assert np.allclose([m["position_mm"] for m in markers["markers"]], phantom_coarse.markers_ct)
    mesh = read_ply(tmp_path / "skin.ply")
    assert mesh.colors is not None and len(mesh.vertices) > 1000
    # skin vertices lie on the block surface or on markers: none deep inside the body
    a, b = phantom_coarse.config.body_size_mm[0] / 2, phantom_coarse.config.body_size_mm[1] / 2
    f = (np.abs(mesh.vertices[:, 0] / a) ** 4 + np.abs(mesh.vertices[:, 1] / b) ** 4) ** 0.25
    near_end = np.abs(mesh.vertices[:, 2]) > phantom_coarse.config.body_size_mm[2] / 2 - 4
    assert np.all((f > 0.93) | near_end)


def test_attenuation_of_materials(phantom_coarse):
    mu = hu_to_mu(phantom_coarse.volume.hu)
    assert mu.min() == 0.0  # air
    assert mu.max() == pytest.approx(0.02 * 2.5)  # 1500 HU markers


@pytest.mark.parametrize("kwargs", [{"spacing_mm": 0.0}, {"spacing_mm": float("nan")}, {"n_markers": -1},
                                    {"body_size_mm": (50.0, 140.0, 220.0)}])
def test_bad_config(kwargs):
    with pytest.raises(InputError):
        make_phantom(0, PhantomConfig(**kwargs))


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_seed_must_be_a_non_negative_integer(seed):
    with pytest.raises(InputError, match="seed must be a non-negative integer"):
        make_phantom(seed, PhantomConfig(spacing_mm=8.0))


def test_save_below_a_file_is_an_input_error(tmp_path, phantom_coarse):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="afile.*existing file"):
        phantom_coarse.save(tmp_path / "afile" / "ph")
