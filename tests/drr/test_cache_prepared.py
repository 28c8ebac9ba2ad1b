"""The prepared-volume cache: owned by the Volume, keyed by content (issue 9).

Masks are created and dropped in a loop, so CPython reuses their ids: a cache keyed by ``id(mask)`` hands a new
mask the volume prepared for an old one. Each result is compared with a fresh, uncached ``prepare``.
"""

import gc

import numpy as np

from carmnav.ct import LabelMap, Volume
from carmnav.drr import prepare, render
from carmnav.geometry import Projector, make_transform
from carmnav.registration import prepared_volume


def _volume():
    hu = np.full((12, 10, 8), 200.0, dtype=np.float32)
    return Volume(hu, np.diag([2.0, 2.0, 2.0, 1.0]), name="block")


def _label_map(vol, k):
    """Label 1 on the slab i == k only (a different mask for every k)."""
    lab = np.zeros(vol.shape, dtype=np.int32)
    lab[k] = 1
    return LabelMap(lab, vol.ct_from_voxel, {1: "slab"})


def _same(a, b):
    return a.mu.shape == b.mu.shape and np.array_equal(a.mu, b.mu) and np.allclose(a.ct_from_voxel, b.ct_from_voxel)


def test_registration_cache_never_serves_an_old_mask():
    vol = _volume()
    for k in range(24):
        lab = _label_map(vol, k % vol.shape[0])
        got = prepared_volume(vol, mask=lab, labels=["slab"])
        want = prepare(vol, mask=lab, labels=["slab"], hu_threshold=-800.0)
        assert _same(got, want), f"mask {k}: got a volume prepared for another mask"
        del lab, got, want
        gc.collect()


def test_render_cache_never_serves_an_old_mask():
    vol = _volume()
    rot = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # beam along +y
    centre = vol.centre_ct()
    proj = Projector(400.0, (16, 16), (2.0, 2.0), None, make_transform(rot, centre - 200.0 * rot[:, 2]))
    for k in range(24):
        lab = _label_map(vol, k % vol.shape[0])
        got = render(vol, np.eye(4), proj, mask=lab, labels=["slab"])
        want = render(prepare(vol, mask=lab, labels=["slab"]), np.eye(4), proj)
        np.testing.assert_array_equal(got, want)
        del lab
        gc.collect()


def test_equal_content_shares_one_preparation_and_the_cache_is_bounded():
    from carmnav.ct._volume import CACHE_ENTRIES

    vol = _volume()
    a = prepared_volume(vol, mask=_label_map(vol, 3), labels=["slab"])
    b = prepared_volume(vol, mask=_label_map(vol, 3), labels=("slab",))
    assert a is b  # same content, same options: one preparation (its layouts and levels are reused)
    assert prepared_volume(vol) is prepared_volume(vol)
    for k in range(2 * CACHE_ENTRIES):
        prepared_volume(vol, hu_threshold=-900.0 + k)
    assert len(vol.cache_keys()) == CACHE_ENTRIES


def test_array_masks_are_prepared_each_call():
    vol = _volume()
    m = np.zeros(vol.shape, bool)
    m[2] = True
    a = prepared_volume(vol, mask=m)
    m[2], m[5] = False, True  # the same array object, new content
    b = prepared_volume(vol, mask=m)
    assert _same(b, prepare(vol, mask=m, hu_threshold=-800.0)) and not _same(a, b)


def test_no_package_writes_another_objects_cache():
    """Only ct._volume touches Volume._cache; drr and registration go through Volume.cached / prepare(cache=)."""
    from pathlib import Path

    import carmnav

    root = Path(carmnav.__file__).parent
    for path in [*root.glob("drr/*.py"), *root.glob("registration/*.py")]:
        text = path.read_text()
        assert "volume._cache" not in text and "id(mask)" not in text, path
