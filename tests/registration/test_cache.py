"""The prepared-volume cache (carmnav.registration._cache): hits give the same renders as a fresh preparation, a
changed CT or parameter misses, a corrupt or stale entry is rebuilt, and the inputs are never touched."""

import json
import os

import numpy as np
import pytest
from cache_helpers import is_mapped

from carmnav.ct import load_volume, save_volume
from carmnav.drr import render
from carmnav.errors import InputError
from carmnav.registration import prepared_volume
from carmnav.registration._cache import CACHED_LEVELS, cached_prepared_volume, file_digest


@pytest.fixture(scope="module")
def ct_file(tmp_path_factory, scene):
    return scene.phantom.save(tmp_path_factory.mktemp("ph"))


def _renders(dv, scene, levels=(0, 1, 2, CACHED_LEVELS, CACHED_LEVELS + 1)):
    p = scene.projectors[0].downsampled(2)
    return [render(dv, scene.truth, p, level=lv, method="fast") for lv in levels]


def _snapshot(folder):
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def test_second_call_hits_and_renders_as_a_fresh_preparation(ct_file, scene, tmp_path):
    ct = ct_file["ct"]
    before = _snapshot(ct.parent)
    digest = file_digest(ct)
    dv1, info1 = cached_prepared_volume(ct, tmp_path / "cache")
    dv2, info2 = cached_prepared_volume(ct, tmp_path / "cache")
    assert (info1.status, info2.status) == ("miss", "hit") and info1.key == info2.key
    assert is_mapped(dv2.mu) and not is_mapped(dv1.mu)  # loaded memory-mapped, not decoded
    # Independent expectation: the CT read and prepared anew, as registration does without a cache.
    fresh = prepared_volume(load_volume(ct))
    assert np.array_equal(dv2.mu, fresh.mu) and np.allclose(dv2.ct_from_voxel, fresh.ct_from_voxel, atol=0)
    for a, b, c in zip(_renders(dv2, scene), _renders(fresh, scene), _renders(dv1, scene), strict=True):
        assert np.array_equal(a, b) and np.array_equal(c, b)
    # The input is only read: its folder has the same files, sizes and times; its bytes hash the same.
    assert _snapshot(ct.parent) == before and file_digest(ct) == digest
    assert not any(p.suffix == ".npy" for p in ct.parent.iterdir())


def test_a_changed_ct_or_parameter_misses(ct_file, scene, tmp_path):
    cache = tmp_path / "cache"
    _, base = cached_prepared_volume(ct_file["ct"], cache)
    vol = load_volume(ct_file["ct"])
    hu = np.array(vol.hu)
    hu[tuple(np.array(hu.shape) // 2)] += 500.0  # one voxel
    other = save_volume(type(vol)(hu, vol.ct_from_voxel, name="other"), tmp_path / "other" / "ct.nii.gz")
    _, changed = cached_prepared_volume(other, cache)
    _, thr = cached_prepared_volume(ct_file["ct"], cache, hu_threshold=-500.0)
    _, masked = cached_prepared_volume(ct_file["ct"], cache, labels_path=ct_file["labels"],
                                       label_names=["vertebrae_L3"])
    assert [i.status for i in (changed, thr, masked)] == ["miss"] * 3
    assert len({base.key, changed.key, thr.key, masked.key}) == 4
    # The masked entry renders one vertebra: as prepare() with the label map.
    dv_m, again = cached_prepared_volume(ct_file["ct"], cache, labels_path=ct_file["labels"],
                                         label_names=["vertebrae_L3"])
    assert again.status == "hit"
    from carmnav.ct import load_labels

    fresh = prepared_volume(load_volume(ct_file["ct"]), mask=load_labels(ct_file["labels"]), labels=["vertebrae_L3"])
    assert all(np.array_equal(a, b) for a, b in zip(_renders(dv_m, scene), _renders(fresh, scene), strict=True))


def _corrupt_data(path):
    with open(path, "r+b") as f:  # flip bytes in the array data, past the .npy header
        f.seek(-64, os.SEEK_END)
        chunk = bytearray(f.read(16))
        f.seek(-64, os.SEEK_END)
        f.write(bytes(b ^ 0xFF for b in chunk))


def _truncate(path):
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) - 1000)


def _stale(path):
    meta = path.parent / "meta.json"
    d = json.loads(meta.read_text())
    d["version"] = 0
    meta.write_text(json.dumps(d))


def _wrong_shape(path):
    meta = path.parent / "meta.json"
    d = json.loads(meta.read_text())
    d["arrays"][0]["shape"][0] += 1
    meta.write_text(json.dumps(d))


@pytest.mark.parametrize(("damage", "why"), [(_corrupt_data, "checksum"), (_truncate, "unreadable"),
                                             (_stale, "version"), (_wrong_shape, "expected")])
def test_a_corrupt_or_stale_entry_is_rebuilt(ct_file, scene, tmp_path, damage, why):
    cache = tmp_path / "cache"
    _, info = cached_prepared_volume(ct_file["ct"], cache)
    damage(info.path / "mu_level0.npy")
    dv, rebuilt = cached_prepared_volume(ct_file["ct"], cache)
    assert rebuilt.status == "rebuilt" and why in rebuilt.reason
    fresh = prepared_volume(load_volume(ct_file["ct"]))
    assert all(np.array_equal(a, b) for a, b in zip(_renders(dv, scene), _renders(fresh, scene), strict=True))
    _, after = cached_prepared_volume(ct_file["ct"], cache)
    assert after.status == "hit"
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]  # no temporary folder left behind


def test_the_cache_folder_cannot_be_the_inputs_folder(ct_file):
    with pytest.raises(InputError, match="own folder"):
        cached_prepared_volume(ct_file["ct"], ct_file["ct"].parent)
