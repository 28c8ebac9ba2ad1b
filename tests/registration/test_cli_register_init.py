"""``carmnav register --init``: the file's frames are checked (issue 9); the covariance is reported uncalibrated."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.cli._main import main
from carmnav.io import write_transform, write_xray
from carmnav.registration import perturb

runner = CliRunner()


@pytest.fixture(scope="module")
def inputs(scene, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reg_init")
    paths = scene.phantom.save(tmp / "ph")
    xr = str(write_xray(tmp / "xray0.json", *scene.xrays[0]))
    init = perturb(scene.truth, np.r_[np.deg2rad([1.0, -1.0, 1.0]), 2.0, -2.0, 2.0], scene.centre_tracker)
    return tmp, paths, xr, init


@pytest.mark.parametrize(("frm", "to", "hint"), [
    ("tracker", "ct", "invert the matrix"),
    ("ct", "source", "from ct to tracker"),
    (None, None, "from ct to tracker"),
])
def test_init_with_other_frames_is_refused(inputs, capsys, frm, to, hint):
    tmp, paths, xr, init = inputs
    path = tmp / f"init_{frm}_{to}.json"
    if frm is None:
        path.write_text(json.dumps({"version": 1, "matrix": init.tolist()}))
    else:
        matrix = np.linalg.inv(init) if frm == "tracker" else init
        write_transform(path, matrix, frm, to)
    with pytest.raises(SystemExit) as e:
        main(["register", str(paths["ct"]), xr, "--init", str(path), "--out", str(tmp / "r.json")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("carmnav: error: ") and hint in err[0]
    assert not (tmp / "r.json").exists()


def test_result_says_whether_the_covariance_is_calibrated(inputs):
    tmp, paths, xr, init = inputs
    path = tmp / "init.json"
    write_transform(path, init, "ct", "tracker")
    out = tmp / "result.json"
    res = runner.invoke(app, ["register", str(paths["ct"]), xr, "--init", str(path), "--out", str(out),
                              "--labels", str(paths["labels"]), "--roi", "vertebrae_L3", "--no-global",
                              "--fine-px", "64"])
    assert res.exit_code in (0, 1), res.output
    d = json.loads(out.read_text())
    # Calibrated only for a converged result of the calibrated kind (gc, scatter, no mask); the CLI says which.
    assert d["covariance_calibrated"] == (d["covariance_scale"] != 1.0)
    assert d["covariance_calibrated"] <= d["converged"]
    assert ("covariance: calibrated" if d["covariance_calibrated"] else "covariance: uncalibrated") in res.output
