"""The ROI kept in the cache folder (carmnav.registration._cache.cached_roi): a hit equals carmnav.ct.roi of the
label map bit for bit without reading the label map, a changed label map or name misses, a damaged file is
replaced, and an unknown label stores nothing."""

import json
from dataclasses import fields

import numpy as np
import pytest

import carmnav.ct
from carmnav.ct import load_labels, roi, save_labels, write_label_table
from carmnav.errors import LabelError
from carmnav.registration._cache import cached_roi


@pytest.fixture(scope="module")
def files(tmp_path_factory, scene):
    return scene.phantom.save(tmp_path_factory.mktemp("ph_roi"))


def _same(a, b) -> bool:
    """Every field of two ROIs equal exactly (arrays element for element, bit for bit)."""
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def _no_label_reads(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the label map was read on a cache hit")

    monkeypatch.setattr(carmnav.ct, "load_labels", refuse)


def test_a_hit_equals_roi_of_the_label_map_without_reading_it(files, tmp_path, monkeypatch):
    expected = roi(load_labels(files["labels"]), "vertebrae_L3")  # the independent computation
    first, s1 = cached_roi(files["labels"], "vertebrae_L3", tmp_path / "cache")
    _no_label_reads(monkeypatch)
    second, s2 = cached_roi(files["labels"], "vertebrae_L3", tmp_path / "cache")
    assert (s1, s2) == ("miss", "hit")
    assert _same(first, expected) and _same(second, expected)
    assert second.centre_ct.dtype == np.float64 and second.axes_ct.shape == (3, 3)
    assert [p.name.startswith("roi-") for p in (tmp_path / "cache").iterdir()] == [True]


def test_a_changed_label_map_or_name_misses(files, tmp_path):
    cache = tmp_path / "cache"
    cached_roi(files["labels"], "vertebrae_L3", cache)
    other_name, s = cached_roi(files["labels"], "vertebrae_L2", cache)
    assert s == "miss" and _same(other_name, roi(load_labels(files["labels"]), "vertebrae_L2"))
    lab = load_labels(files["labels"])
    moved = np.array(lab.labels)
    moved[moved == lab.id_of("vertebrae_L3")] = 0  # L3 shrinks to its upper half
    ijk = np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))
    keep = ijk[ijk[:, 2] >= np.median(ijk[:, 2])]
    moved[tuple(keep.T)] = lab.id_of("vertebrae_L3")
    changed_lab = type(lab)(moved, lab.ct_from_voxel, lab.names)
    path = save_labels(changed_lab, tmp_path / "other" / "labels.nii.gz")
    write_label_table(lab.names, tmp_path / "other" / "labels.csv")
    changed, s = cached_roi(path, "vertebrae_L3", cache)
    assert s == "miss" and _same(changed, roi(changed_lab, "vertebrae_L3"))
    assert not np.allclose(changed.centre_ct, roi(lab, "vertebrae_L3").centre_ct)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "version", "shape"])
def test_a_damaged_file_is_replaced(files, tmp_path, damage):
    cache = tmp_path / "cache"
    cached_roi(files["labels"], "vertebrae_L3", cache)
    (path,) = cache.glob("roi-*.json")
    text = path.read_text()
    if damage == "truncate":
        path.write_text(text[: len(text) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x00\xff" * 10)
    else:
        d = json.loads(text)
        if damage == "version":
            d["version"] = 0
        else:
            d["roi"]["axes_ct"] = d["roi"]["axes_ct"][:2]
        path.write_text(json.dumps(d))
    again, s = cached_roi(files["labels"], "vertebrae_L3", cache)
    assert s == "miss" and _same(again, roi(load_labels(files["labels"]), "vertebrae_L3"))
    assert cached_roi(files["labels"], "vertebrae_L3", cache)[1] == "hit"


def test_a_changed_name_table_misses(files, tmp_path):
    """The same label map with another labels.csv: a name may select other voxels, so the key changes."""
    import shutil

    cache = tmp_path / "cache"
    folder = tmp_path / "renamed"
    folder.mkdir()
    shutil.copy(files["labels"], folder / "labels.nii.gz")
    lab = load_labels(files["labels"])
    l2, l3 = lab.id_of("vertebrae_L2"), lab.id_of("vertebrae_L3")
    write_label_table({**lab.names, l2: "vertebrae_L3", l3: "vertebrae_L2"}, folder / "labels.csv")
    cached_roi(files["labels"], "vertebrae_L3", cache)
    swapped, s = cached_roi(folder / "labels.nii.gz", "vertebrae_L3", cache)
    # the voxels of id L2 (what the new table calls vertebrae_L3), not the stored ROI of id L3
    assert s == "miss" and swapped.name == "vertebrae_L3" and swapped.n_voxels == roi(lab, l2).n_voxels
    assert np.array_equal(swapped.centre_ct, roi(lab, l2).centre_ct)


def test_an_unknown_label_raises_and_stores_nothing(files, tmp_path):
    with pytest.raises(LabelError):
        cached_roi(files["labels"], "no_such_bone", tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_the_label_maps_own_folder_is_refused(files):
    from carmnav.errors import InputError

    before = sorted(p.name for p in files["labels"].parent.iterdir())
    with pytest.raises(InputError, match="own folder"):
        cached_roi(files["labels"], "vertebrae_L3", files["labels"].parent)
    assert sorted(p.name for p in files["labels"].parent.iterdir()) == before
