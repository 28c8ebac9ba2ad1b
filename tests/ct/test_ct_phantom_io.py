"""The synthetic spine phantom through the CT layer: every format keeps its geometry, ROIs find its markers,
and its bone isosurface is an outward-facing surface at the bone threshold."""

import numpy as np
import pytest

from carmnav.ct import hu_to_mu, isosurface, load_labels, load_volume, roi, save_labels, save_volume


@pytest.mark.parametrize("suffix", [".nii.gz", ".mha", ".nrrd"])
def test_phantom_round_trip_each_format(phantom_coarse, tmp_path, suffix):
    ph = phantom_coarse
    vol = load_volume(save_volume(ph.volume, tmp_path / f"ct{suffix}"))
    np.testing.assert_allclose(vol.ct_from_voxel, ph.volume.ct_from_voxel, atol=1e-6)
    np.testing.assert_allclose(vol.hu, np.round(ph.volume.hu), atol=0.5)  # stored as int16
    labels = load_labels(save_labels(ph.labels, tmp_path / f"labels{suffix}"), names=ph.labels.names)
    np.testing.assert_array_equal(labels.labels, ph.labels.labels)
    for name in ("vertebrae_L1", "vertebrae_L3"):
        np.testing.assert_allclose(roi(labels, name).centre_ct, roi(ph.labels, name).centre_ct, atol=1e-9)


def test_marker_rois_are_the_marker_centres(phantom_coarse):
    ph = phantom_coarse
    spacing = ph.volume.spacing.max()
    for marker_id, centre in zip(ph.marker_ids, ph.markers_ct, strict=True):
        r = roi(ph.labels, f"marker_{marker_id}")
        # A voxelised sphere's centroid lies within a fraction of a voxel of its centre (partly cut by the skin).
        assert np.linalg.norm(r.centre_ct - centre) < spacing, marker_id


def test_phantom_vertebrae_order_and_bone_surface(phantom_coarse):
    ph = phantom_coarse
    z = [roi(ph.labels, f"vertebrae_L{i}").centre_ct[2] for i in range(1, 6)]
    assert np.all(np.diff(z) < 0)  # L1 on top (+z superior), L5 lowest
    voxel_mm3 = np.prod(ph.volume.spacing)
    for level, rel in ((200.0, 0.15), (-300.0, 0.03)):  # bone, skin
        mesh = isosurface(ph.volume, level, step=2)
        v = mesh.vertices[mesh.faces]
        signed = np.sum(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2]))) / 6
        # Positive: outward normals; its size: the volume above the level.
        assert signed == pytest.approx(np.count_nonzero(ph.volume.hu > level) * voxel_mm3, rel=rel), level
    mu = hu_to_mu(ph.volume.hu)
    assert mu.min() >= 0 and mu.max() < 0.2
