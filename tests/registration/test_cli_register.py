import json

import numpy as np
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.io import read_transform, write_transform, write_xray
from carmnav.registration import mtre, perturb

runner = CliRunner()


def _write_inputs(scene, tmp_path, offset):
    paths = scene.phantom.save(tmp_path / "ph")
    xr = []
    for k, (img, p) in enumerate(scene.xrays):
        xr.append(str(write_xray(tmp_path / f"xray{k}.json", img, p)))
    init = perturb(scene.truth, offset, scene.centre_tracker)
    write_transform(tmp_path / "init.json", init, "ct", "tracker")
    return paths, xr


def test_cli_register_end_to_end(scene, tmp_path):
    offset = np.r_[np.deg2rad([1.5, -2.0, 2.0]), 5.0, -3.0, 4.0]
    paths, xr = _write_inputs(scene, tmp_path, offset)
    out = tmp_path / "result.json"
    # no --labels: the label map beside the CT is the default, as in plan, drr and info
    assert paths["labels"] == paths["ct"].parent / "labels.nii.gz"
    res = runner.invoke(app, ["register", str(paths["ct"]), *xr, "--init", str(tmp_path / "init.json"),
                              "--out", str(out), "--roi", "vertebrae_L3", "--metric", "gc"])
    assert res.exit_code == 0, res.output
    t = read_transform(out, expect_from="ct", expect_to="tracker")
    assert mtre(t, scene.truth, scene.target_ct) < 0.5
    data = json.loads(out.read_text())
    assert data["converged"] is True and len(data["covariance"]) == 6
    for name in data["overlays"]:
        png = tmp_path / name
        assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_register_failure_exits_nonzero(scene, tmp_path):
    offset = np.r_[np.deg2rad([25.0, 0.0, -20.0]), 0.0, 0.0, 45.0]
    paths, xr = _write_inputs(scene, tmp_path, offset)
    out = tmp_path / "result.json"
    res = runner.invoke(app, ["register", str(paths["ct"]), xr[0], "--init", str(tmp_path / "init.json"),
                              "--out", str(out), "--labels", str(paths["labels"]), "--roi", "vertebrae_L3",
                              "--no-global"])
    assert res.exit_code == 1, res.output
    assert "did not converge" in res.output
    assert json.loads(out.read_text())["converged"] is False


def test_cli_register_bad_geometry(scene, tmp_path):
    paths, xr = _write_inputs(scene, tmp_path, np.zeros(6))
    d = json.loads((tmp_path / "xray0.json").read_text())
    d["size_px"] = [64, 64]
    (tmp_path / "xray0.json").write_text(json.dumps(d))
    import pytest

    from carmnav.cli._main import main

    with pytest.raises(SystemExit) as e:
        main(["register", str(paths["ct"]), xr[0], "--out", str(tmp_path / "r.json")])
    assert e.value.code == 2


def test_cli_register_unreliable_depth_exits_nonzero(scene, tmp_path):
    """One near-parallel view (source 20 m away) cannot see depth: the CLI says so and exits 1."""
    from carmnav.registration import carm_view, simulate_views

    paths = scene.phantom.save(tmp_path / "ph")
    far = carm_view(scene.centre_tracker, sad_mm=20000.0, sdd_mm=20400.0, size_px=(128, 128),
                    pixel_spacing_mm=(1.6, 1.6))
    (img, proj), = simulate_views(scene.phantom.volume, scene.truth, [far], seed=1)
    xr = str(write_xray(tmp_path / "far.json", img, proj))
    write_transform(tmp_path / "init.json", perturb(scene.truth, np.r_[0.0, 0.0, 0.0, 4.0 * far.beam_direction],
                                                    scene.centre_tracker), "ct", "tracker")
    out = tmp_path / "result.json"
    res = runner.invoke(app, ["register", str(paths["ct"]), xr, "--init", str(tmp_path / "init.json"),
                              "--out", str(out), "--labels", str(paths["labels"]), "--roi", "vertebrae_L3"])
    assert res.exit_code == 1, res.output
    d = json.loads(out.read_text())
    assert d["depth_reliable"] is False and "depth along the beam unreliable" in res.output
    # Converged in the image: the hint is a second view (else the verdict's own reason comes first).
    assert ("second X-ray" in res.output) == d["converged"]


def test_cli_register_roi_without_a_label_map_is_one_line_exit_2(scene, tmp_path, capsys):
    import pytest

    from carmnav.cli._main import main

    paths, xr = _write_inputs(scene, tmp_path, np.zeros(6))
    paths["labels"].unlink()
    with pytest.raises(SystemExit) as e:
        main(["register", str(paths["ct"]), xr[0], "--roi", "vertebrae_L3", "--out", str(tmp_path / "r.json")])
    assert e.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "label map not found" in lines[0] and "--labels" in lines[0]
