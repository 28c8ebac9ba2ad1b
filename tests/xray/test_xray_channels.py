"""The materials' mass integrals in one multi-channel walk equal one render per material (float rounding)."""

import numpy as np

from carmnav import xray
from carmnav.drr import DRRVolume, render
from carmnav.drr._channels import ChannelVolume, render_channels
from carmnav.geometry import Projector, beam_frame, make_transform
from carmnav.phantom import PhantomConfig, make_phantom


def _views(centre):
    for d in ([0.0, -1.0, 0.0], [1.0, 0.1, 0.05], [0.3, 0.5, 0.8], [0.0, 0.0, 1.0]):  # PA, lateral, oblique, axial
        src = centre + 500.0 * np.asarray(d) / np.linalg.norm(d)
        yield Projector(1000.0, (40, 36), (7.0, 7.0), tracker_from_source=make_transform(beam_frame(centre - src), src))


def test_one_walk_equals_one_render_per_material():
    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    implant = np.zeros(ph.volume.shape, dtype=bool)
    implant[20:26, 15:22, 30:40] = True
    wire = np.zeros(ph.volume.shape, dtype=bool)
    wire[10:12, 10:40, 20:22] = True
    for mats in (xray.decompose(ph.volume), xray.decompose(ph.volume, materials=("soft_tissue", "bone")),
                 xray.decompose(ph.volume, label_materials={"titanium": implant, "steel": wire})):
        assert mats.channels() is not None
        for proj in _views(ph.volume.centre_ct()):
            got = render_channels(mats.channels(), np.eye(4), proj)
            assert set(got) == set(mats.volumes)
            for name, vol in mats.volumes.items():
                ref = render(vol, np.eye(4), proj)
                np.testing.assert_allclose(got[name], ref, rtol=2e-6, atol=2e-6 * float(ref.max()))


def test_mass_line_integrals_take_the_walk_above_the_block_size(monkeypatch):
    import carmnav.drr._prepare_kernels as pk

    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    mats = xray.decompose(ph.volume)
    proj = next(_views(ph.volume.centre_ct()))
    per_material = xray.mass_line_integrals(mats, np.eye(4), proj)
    monkeypatch.setattr(pk, "FULL_PREFIX_MAX_VOXELS", 0)  # as for a CT above 2^25 voxels
    walk = xray.mass_line_integrals(mats, np.eye(4), proj)
    assert "volume" in mats._channels  # the multi-channel walk was taken
    for name in per_material:
        np.testing.assert_allclose(walk[name], per_material[name], rtol=2e-6,
                                   atol=2e-6 * float(per_material[name].max()))


def test_volumes_on_different_grids_are_not_channels():
    a = DRRVolume(np.ones((4, 5, 6), np.float32), np.diag([1.0, 1.0, 2.0, 1.0]))
    b = DRRVolume(np.ones((4, 5, 6), np.float32), np.diag([1.0, 1.5, 2.0, 1.0]))
    assert ChannelVolume.of({"a": a, "b": b}) is None
    shifted = np.diag([1.0, 1.0, 2.0, 1.0])
    shifted[:3, 3] = (0.5, 0.0, 0.0)  # half a voxel: not the same grid
    assert ChannelVolume.of({"a": a, "c": DRRVolume(np.ones((4, 5, 6), np.float32), shifted)}) is None
    one = ChannelVolume.of({"a": a})
    proj = next(_views(np.array([1.5, 2.0, 5.0])))
    np.testing.assert_allclose(render_channels(one, np.eye(4), proj)["a"], render(a, np.eye(4), proj), rtol=1e-6)
