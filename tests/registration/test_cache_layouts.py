"""The kernels' layouts kept in a cache entry (carmnav.registration._cache.store_layouts) and adopted on a hit
(carmnav.drr.DRRVolume.adopt_layout): renders through adopted, memory-mapped layouts equal the renders of the CT
prepared anew; a damaged or stale stored layout is removed and built again; an entry without layouts (or of
before the chunked checksums) still works."""

import json
import os

import numpy as np
import pytest
from cache_helpers import is_mapped

from carmnav.ct import load_volume
from carmnav.drr import DRRVolume, render
from carmnav.errors import InputError
from carmnav.registration import prepared_volume
from carmnav.registration._cache import CACHED_LEVELS, cached_prepared_volume, store_layouts


@pytest.fixture(scope="module")
def ct_file(tmp_path_factory, scene):
    return scene.phantom.save(tmp_path_factory.mktemp("ph_lay"))["ct"]


def _renders(dv, scene, levels=(0, 1, 2), method="fast"):
    """An AP and a lateral render per level (two ray axes each), as registration makes them."""
    return [render(dv, scene.truth, p.downsampled(2), level=lv, method=method)
            for lv in levels for p in scene.projectors]


def _layouts(dv, levels=(0, 1, 2)):
    return [lay for lv in levels for lay in (dv if lv == 0 else dv.at_level(lv)).layouts()]


def test_adopted_layouts_render_as_the_ct_prepared_anew(ct_file, scene, tmp_path):
    cache = tmp_path / "cache"
    dv1, miss = cached_prepared_volume(ct_file, cache)
    first = _renders(dv1, scene)
    stored = store_layouts(dv1, miss)
    assert miss.status == "miss" and len(stored["stored"]) == 6 and stored["bytes"] > 0 and not stored["error"]
    # the copy made in the stored order when the entry was written (to read mu) was not rendered through: kept out
    assert (0, 1, 2) in [lay.perm for lay in dv1.layouts()] and "L0_p012" not in stored["stored"]
    assert store_layouts(dv1, miss)["stored"] == []  # already there: nothing written twice
    with pytest.raises(InputError, match="not the one the entry holds"):
        store_layouts(dv1.at_level(1), miss)  # another volume's layouts are refused, not stored under this key
    dv2, hit = cached_prepared_volume(ct_file, cache)
    assert hit.status == "hit" and hit.layouts == 6 and _layouts(dv2) == []  # checked and adopted on use only
    again = _renders(dv2, scene)
    lays = _layouts(dv2)
    assert len(lays) == 6 and all(is_mapped(lay.mu) and is_mapped(lay.prefix[0]) for lay in lays)
    assert dv2.cache_log == {"adopted": 6, "dropped": []}
    # Independent expectation: the CT read and prepared anew (no cache), its layouts built by the kernels.
    fresh = prepared_volume(load_volume(ct_file))
    for a, b, c in zip(again, _renders(fresh, scene), first, strict=True):
        assert np.array_equal(a, b) and np.array_equal(c, b)
    # the other methods read the adopted copies too (joseph its occupied spans, made from the adopted mu)
    assert all(np.array_equal(a, b) for a, b in zip(_renders(dv2, scene, method="joseph"),
                                                    _renders(fresh, scene, method="joseph"), strict=True))
    for lv in (0, 1, 2):
        got = {lay.perm: lay for lay in (dv2 if lv == 0 else dv2.at_level(lv)).layouts()}
        want = {lay.perm: lay for lay in (fresh if lv == 0 else fresh.at_level(lv)).layouts()}
        assert got.keys() == want.keys()
        for perm, lay in got.items():
            assert np.array_equal(lay.mu, want[perm].mu) and np.array_equal(lay.prefix[0], want[perm].prefix[0])


def _flip(path):
    with open(path, "r+b") as f:
        f.seek(-64, os.SEEK_END)
        chunk = bytearray(f.read(16))
        f.seek(-64, os.SEEK_END)
        f.write(bytes(b ^ 0xFF for b in chunk))


@pytest.mark.parametrize("damage", ["mu", "prefix", "meta_version", "truncated"])
def test_a_damaged_stored_layout_is_built_again(ct_file, scene, tmp_path, damage):
    cache = tmp_path / "cache"
    dv1, miss = cached_prepared_volume(ct_file, cache)
    _renders(dv1, scene, levels=(1,))
    store_layouts(dv1, miss)
    folder = miss.path / "layouts"
    victim = sorted(folder.iterdir())[0]
    if damage == "mu":
        _flip(victim / "mu.npy")
    elif damage == "prefix":
        _flip(victim / "prefix_local.npy")
    elif damage == "meta_version":
        d = json.loads((victim / "meta.json").read_text())
        d["version"] = 0
        (victim / "meta.json").write_text(json.dumps(d))
    else:
        with open(victim / "mu.npy", "r+b") as f:
            f.truncate(os.path.getsize(victim / "mu.npy") - 100)
    dv2, hit = cached_prepared_volume(ct_file, cache)
    assert hit.status == "hit"  # the entry itself is fine
    got = _renders(dv2, scene, levels=(1,))
    assert all(np.array_equal(a, b) for a, b in zip(got, _renders(prepared_volume(load_volume(ct_file)), scene,
                                                                      levels=(1,)), strict=True))
    notes = hit.notes + "".join(dv2.cache_log["dropped"])
    assert victim.name in notes and "removed" in notes and not victim.exists()
    assert dv2.cache_log["adopted"] == 1  # the other axis's layout was good
    assert store_layouts(dv2, hit)["stored"] == [victim.name]  # built again, stored again
    dv3, _ = cached_prepared_volume(ct_file, cache)
    _renders(dv3, scene, levels=(1,))
    assert dv3.cache_log == {"adopted": 2, "dropped": []}


def test_an_entry_of_before_the_layouts_still_hits(ct_file, scene, tmp_path):
    """An entry as the previous code wrote it: no layouts folder, one CRC per array (no chunks)."""
    cache = tmp_path / "cache"
    _, miss = cached_prepared_volume(ct_file, cache)
    meta = json.loads((miss.path / "meta.json").read_text())
    for item in meta["arrays"]:
        item.pop("crc32_chunks")
    (miss.path / "meta.json").write_text(json.dumps(meta))
    dv, hit = cached_prepared_volume(ct_file, cache)
    assert hit.status == "hit" and hit.layouts == 0
    fresh = prepared_volume(load_volume(ct_file))
    assert all(np.array_equal(a, b) for a, b in zip(_renders(dv, scene), _renders(fresh, scene), strict=True))
    # and a corrupt array of such an entry is still caught by its whole-array CRC
    _flip(miss.path / f"mu_level{CACHED_LEVELS}.npy")
    _, rebuilt = cached_prepared_volume(ct_file, cache)
    assert rebuilt.status == "rebuilt" and "checksum" in rebuilt.reason


def test_adopt_layout_checks_the_arrays_form():
    rng = np.random.default_rng(0)
    mu = rng.random((6, 7, 8), dtype=np.float32)
    built = DRRVolume(mu, np.eye(4)).layout(1)
    local, blocks = built.prefix
    fresh = DRRVolume(mu, np.eye(4))
    with pytest.raises(InputError, match="C-contiguous float32"):
        fresh.adopt_layout(built.mu.astype(np.float64), built.perm)
    with pytest.raises(InputError, match="C-contiguous float32"):
        fresh.adopt_layout(built.mu[:, :, :-1], built.perm)
    with pytest.raises(InputError, match="permutation"):
        fresh.adopt_layout(built.mu, (0, 0, 1))
    with pytest.raises(InputError, match="prefix tables"):
        fresh.adopt_layout(built.mu, built.perm, (local.astype(np.float32), blocks))
    copy = np.array(built.mu)  # writable: adopted read-only
    lay = fresh.adopt_layout(copy, built.perm, (np.array(local), np.array(blocks)))
    assert not lay.mu.flags.writeable and not lay.prefix[0].flags.writeable and fresh.layout(1) is lay
    assert fresh.adopt_layout(built.mu, built.perm) is lay  # an existing layout is kept
