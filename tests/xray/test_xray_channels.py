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


# --- the material-coded walk (materials that partition the voxels) ----------------------------------------------
def test_material_walk_is_taken_for_hard_thresholds_and_labels_not_for_a_soft_transition():
    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    implant = np.zeros(ph.volume.shape, dtype=bool)
    implant[20:26, 15:22, 30:40] = True
    for mats in (xray.decompose(ph.volume), xray.decompose(ph.volume, label_materials={"titanium": implant})):
        cv = mats.channels()
        assert cv.disjoint()
        table, _ = cv.material_table(1)
        assert table is not None and table[0].dtype == np.float64
        # the CT's air (-1000 HU, uniform) outside the body is left out of the table: added analytically
        assert table[4] > 0 and table[0].size < 0.9 * np.prod(np.array(cv.shape) + 4)
    soft = xray.decompose(ph.volume, transition_hu=50.0)
    assert not soft.channels().disjoint()  # logistic steps: voxels hold two materials
    assert soft.channels().material_table(1)[0] is None
    proj = next(_views(ph.volume.centre_ct()))
    got = xray.mass_line_integrals(soft, np.eye(4), proj)  # one render per material on this small CT
    for name, vol in soft.volumes.items():
        np.testing.assert_allclose(got[name], render(vol, np.eye(4), proj) * np.float32(0.1), rtol=1e-6)


def _partition(rng, shape, n_mat, p_change):
    """Random partial-density volumes that partition the voxels: along axis 1 (the rays' axis below) the material
    changes with probability p_change per voxel, so many column runs cross several materials; some voxels empty."""
    mat = np.zeros(shape, dtype=int)
    mat[:, 0, :] = rng.integers(0, n_mat, (shape[0], shape[2]))
    for j in range(1, shape[1]):
        change = rng.random((shape[0], shape[2])) < p_change
        mat[:, j, :] = np.where(change, rng.integers(0, n_mat, (shape[0], shape[2])), mat[:, j - 1, :])
    dens = rng.uniform(0.2, 3.0, shape).astype(np.float32)
    dens[rng.random(shape) < 0.1] = 0.0
    return {f"m{c}": DRRVolume(np.where(mat == c, dens, 0).astype(np.float32), np.diag([2.0, 1.5, 2.5, 1.0]))
            for c in range(n_mat)}


def test_material_walk_equals_the_siddon_oracle_on_random_partitions():
    """Against ``render(method="exact")`` (incremental Siddon over all axes, no column runs) per material: runs that
    cross material changes, empty voxels, five materials, and a wide fan whose edge rays leave the layout's axis
    (the walk's Siddon branch)."""
    rng = np.random.default_rng(3)
    vols = _partition(rng, (14, 22, 12), 5, 0.3)
    cv = ChannelVolume.of(vols)
    assert cv is not None and cv.disjoint()
    centre = np.array([13.0, 16.0, 14.0])
    for d, sdd, px in (([0.05, 1.0, 0.1], 1000.0, 4.0), ([0.3, 1.0, -0.2], 1000.0, 4.0), ([0.0, 1.0, 0.0], 120.0,
                                                                                           12.0)):
        src = centre - 60.0 * np.asarray(d) / np.linalg.norm(d)
        proj = Projector(sdd, (24, 20), (px, px), tracker_from_source=make_transform(beam_frame(centre - src), src))
        got = render_channels(cv, np.eye(4), proj)
        for name, vol in vols.items():
            ref = render(vol, np.eye(4), proj, method="exact")
            np.testing.assert_allclose(got[name], ref, rtol=2e-6, atol=2e-6 * float(ref.max()))


def test_material_walk_equals_the_channel_walk_and_needs_short_columns(monkeypatch):
    import carmnav.drr._channels as ch

    rng = np.random.default_rng(5)
    vols = _partition(rng, (10, 16, 9), 3, 0.2)
    cv = ChannelVolume.of(vols)
    proj = next(_views(np.array([9.0, 12.0, 10.0])))
    walk = render_channels(cv, np.eye(4), proj)
    chan = render_channels(cv, np.eye(4), proj, materials=False)
    for name in vols:
        np.testing.assert_allclose(walk[name], chan[name], rtol=2e-6, atol=2e-6 * float(chan[name].max()))
    monkeypatch.setattr(ch, "MAX_COLUMN", 8)  # columns longer than the codes can count: no material table
    fresh = ChannelVolume.of(vols)
    assert fresh.material_table(1)[0] is None
    again = render_channels(fresh, np.eye(4), proj)  # the channel walk instead
    for name in vols:
        np.testing.assert_allclose(again[name], chan[name], rtol=1e-6)


def test_physics_image_from_the_material_walk_equals_the_per_material_path():
    """The whole noise-free exposure (spectral sum, scatter, detector) from the walk's masses against the masses of
    one render per material (the previous path): the same images up to float32 rounding."""
    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    mats = xray.decompose(ph.volume)
    model = xray.PhysicsModel(noise=False)
    for proj in list(_views(ph.volume.centre_ct()))[:2]:
        walk = xray.simulate_physics(mats, np.eye(4), proj, model)
        per = {n: render(v, np.eye(4), proj) * np.float32(0.1) for n, v in mats.volumes.items()}
        ref = xray.physics_from_mass(per, proj, model, materials={n: mats.material(n) for n in mats.names})
        for a, b in ((walk.intensity, ref.intensity), (walk.primary, ref.primary), (walk.scatter, ref.scatter)):
            np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-6 * float(b.max()))
        np.testing.assert_allclose(walk.log, ref.log, atol=2e-6)


def test_material_walk_with_a_uniform_background_equals_the_siddon_oracle():
    """A random partition inside a uniform background material (as a CT's air around the body): the table covers
    the inner box only and the background outside it is added from the two boxes' chords; against the Siddon
    oracle per material, rays that cross only the background, sources inside the volume."""
    rng = np.random.default_rng(11)
    inner = _partition(rng, (8, 12, 7), 3, 0.3)
    shape = (20, 26, 18)
    vols = {}
    for i, (name, v) in enumerate(inner.items()):
        mu = np.zeros(shape, dtype=np.float32)
        mu[6:14, 7:19, 5:12] = v.mu
        if i == 0:  # the background material: 0.05 everywhere outside the inner box
            mu[:] = 0.05
            mu[6:14, 7:19, 5:12] = v.mu
        vols[name] = DRRVolume(mu, np.diag([2.0, 1.5, 2.5, 1.0]))
    cv = ChannelVolume.of(vols)
    table, _ = cv.material_table(1)
    assert table is not None and table[4] == np.float32(0.05) and table[0].size < np.prod(np.array(shape) + 4)
    centre = np.array([19.0, 19.0, 21.0])
    for d, dist in (([0.1, 1.0, 0.05], 90.0), ([0.4, 1.0, -0.3], 90.0), ([0.0, 1.0, 0.0], 10.0)):
        src = centre - dist * np.asarray(d) / np.linalg.norm(d)
        proj = Projector(400.0, (26, 22), (6.0, 6.0), tracker_from_source=make_transform(beam_frame(centre - src), src))
        got = render_channels(cv, np.eye(4), proj)
        for name, vol in vols.items():
            ref = render(vol, np.eye(4), proj, method="exact")
            np.testing.assert_allclose(got[name], ref, rtol=2e-6, atol=2e-6 * float(ref.max()))
