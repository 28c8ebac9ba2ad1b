"""``carmnav register --cache DIR``: the first run stores the prepared CT, the second loads it and gives the
identical result (as a run without the cache), the inputs' folder is not touched, and bad cache folders exit 2."""

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.ct import roi
from carmnav.geometry import apply, from_rotvec
from carmnav.io import read_transform, write_transform, write_xray
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.registration import carm_view, mtre, perturb, simulate_views

runner = CliRunner()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The coarse phantom (2 mm) on disk, AP and lateral X-rays of L3 at 128^2 / 1.6 mm, an initial pose 5 mm and
    2 deg off; (folder, CT path, X-ray paths, init path, truth, target points)."""
    tmp = tmp_path_factory.mktemp("reg_cache")
    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    paths = ph.save(tmp / "ph")
    lab = ph.labels
    ijk = np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))[::3]
    target = apply(lab.ct_from_voxel, ijk)
    truth = from_rotvec([0.03, -0.02, 0.04], [3.0, -5.0, 10.0])
    centre = apply(truth, roi(lab, "vertebrae_L3").centre_ct)
    views = [carm_view(centre, lao_deg=a, size_px=(128, 128), pixel_spacing_mm=(1.6, 1.6)) for a in (0.0, 90.0)]
    xr = [str(write_xray(tmp / "ph" / f"xray{k}.json", img, p))
          for k, (img, p) in enumerate(simulate_views(ph.volume, truth, views, seed=1))]
    init = tmp / "ph" / "init.json"
    write_transform(init, perturb(truth, np.r_[np.deg2rad([1.0, -1.5, 1.0]), 4.0, -3.0, 2.0], centre), "ct", "tracker")
    return tmp, paths["ct"], xr, init, truth, target


def _snapshot(folder):
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def _run(inputs, out, *extra):
    _, ct, xr, init, _, _ = inputs
    return runner.invoke(app, ["register", str(ct), *xr, "--init", str(init), "--out", str(out),
                               "--roi", "vertebrae_L3", *extra])


def test_second_run_hits_the_cache_and_gives_the_identical_result(inputs):
    tmp, ct, _, _, truth, target = inputs
    before = _snapshot(ct.parent)
    cache = tmp / "cache"
    first = _run(inputs, tmp / "a" / "r.json", "--cache", str(cache))
    second = _run(inputs, tmp / "b" / "r.json", "--cache", str(cache))
    plain = _run(inputs, tmp / "c" / "r.json")
    for res in (first, second, plain):
        assert res.exit_code == 0, res.output
    assert "prepared CT: cache miss" in first.output and "prepared CT: cache hit" in second.output
    assert "prepared CT" not in plain.output
    a, b, c = (json.loads((tmp / d / "r.json").read_text()) for d in "abc")
    assert a["cache"]["status"] == "miss" and b["cache"]["status"] == "hit" and "cache" not in c
    assert (a["cache"]["roi"], b["cache"]["roi"]) == ("miss", "hit") and "ROI: cache hit" in second.output
    # the first run stored the layouts it built; the second rendered through them (and built none to store)
    assert a["cache"]["layouts_stored"] > 0 and a["cache"]["layouts_used"] == 0
    assert b["cache"]["layouts_used"] == a["cache"]["layouts_stored"] and b["cache"]["layouts_stored"] == 0
    # identical results: the cached volume renders exactly as the CT read and prepared anew, the cached ROI is
    # the label map's to the bit
    assert a["matrix"] == b["matrix"] == c["matrix"] and a["similarity"] == b["similarity"] == c["similarity"]
    assert a["covariance"] == b["covariance"] == c["covariance"]
    for k in ("converged", "depth_reliable", "message", "ncc", "covariance_calibrated", "iterations"):
        assert a[k] == b[k] == c[k], k
    assert mtre(read_transform(tmp / "b" / "r.json"), truth, target) < 0.5
    # the inputs' folder is only read: no cache file, no change
    assert _snapshot(ct.parent) == before


def test_a_hit_reads_neither_the_ct_nor_the_label_map(inputs, tmp_path, monkeypatch):
    """After one run, the next one with the same cache reads no CT and no label map file, and an entry of before
    the ROI was cached (no roi-*.json: an old cache folder) still gives the same result."""
    import carmnav.ct

    cache = tmp_path / "cache"
    assert _run(inputs, tmp_path / "a" / "r.json", "--cache", str(cache)).exit_code == 0
    old = tmp_path / "old"
    shutil.copytree(cache, old)
    for f in old.glob("roi-*.json"):
        f.unlink()
    reads = []
    for name in ("load_volume", "load_labels"):
        real = getattr(carmnav.ct, name)
        monkeypatch.setattr(carmnav.ct, name, lambda *a, _real=real, _n=name, **k: reads.append(_n) or _real(*a, **k))
    hit = _run(inputs, tmp_path / "b" / "r.json", "--cache", str(cache))
    assert hit.exit_code == 0, hit.output
    assert reads == []
    from_old = _run(inputs, tmp_path / "c" / "r.json", "--cache", str(old))
    assert from_old.exit_code == 0 and reads == ["load_labels"]  # the ROI is computed once more, then stored
    a, b, c = (json.loads((tmp_path / d / "r.json").read_text()) for d in "abc")
    assert c["cache"] == {**c["cache"], "status": "hit", "roi": "miss"} and len(list(old.glob("roi-*.json"))) == 1
    assert a["matrix"] == b["matrix"] == c["matrix"] and a["covariance"] == b["covariance"] == c["covariance"]


def _main_exit(argv, capsys) -> tuple[int, str]:
    from carmnav.cli._main import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code, capsys.readouterr().err


def test_cache_in_the_inputs_folder_or_on_a_file_exits_2(inputs, tmp_path, capsys):
    _, ct, xr, init, _, _ = inputs
    before = _snapshot(ct.parent)
    argv = ["register", str(ct), *xr, "--init", str(init), "--out", str(tmp_path / "r.json"), "--roi", "vertebrae_L3"]
    code, err = _main_exit([*argv, "--cache", str(ct.parent)], capsys)
    assert code == 2 and err.startswith("carmnav: error:") and "own folder" in err and len(err.splitlines()) == 1
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = _main_exit([*argv, "--cache", str(blocker)], capsys)
    assert code == 2 and err.startswith("carmnav: error:") and "cache folder" in err
    assert not (tmp_path / "r.json").exists() and _snapshot(ct.parent) == before
