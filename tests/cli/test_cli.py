import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from carmnav.cli import app
from carmnav.ct import load_volume

runner = CliRunner()


def test_help_lists_subcommands():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    for cmd in ("demo", "phantom", "info"):
        assert cmd in res.output


def test_phantom_and_info(tmp_path):
    res = runner.invoke(app, ["phantom", str(tmp_path / "ph"), "--seed", "2", "--spacing-mm", "3"])
    assert res.exit_code == 0, res.output
    for f in ("ct.nii.gz", "labels.nii.gz", "labels.csv", "markers.json", "skin.ply"):
        assert (tmp_path / "ph" / f).exists()
    vol = load_volume(tmp_path / "ph" / "ct.nii.gz")
    assert np.allclose(vol.spacing, 3.0)
    res = runner.invoke(app, ["info", str(tmp_path / "ph" / "ct.nii.gz")])
    assert res.exit_code == 0, res.output
    assert "RAS" in res.output and "vertebrae_L3" in res.output and "3 x 3 x 3" in res.output


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "carmnav", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("content", [None, b"not a nifti at all", b"\x1f\x8b\x08\x00truncated"])
def test_bad_ct_file_is_one_line_exit_2(tmp_path, content):
    path = tmp_path / "ct.nii.gz"
    if content is not None:
        path.write_bytes(content)
    res = _run_cli("info", str(path))
    assert res.returncode == 2
    assert res.stderr.startswith("carmnav: error:") and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_demo_quick(tmp_path):
    res = runner.invoke(app, ["demo", "--out", str(tmp_path / "d"), "--quick"])
    assert res.exit_code == 0, res.output
    html = (tmp_path / "d" / "report.html").read_text()
    assert "<img" in html and "data:image/png;base64," in html
    results = json.loads((tmp_path / "d" / "results.json").read_text())
    assert results["version"] == 1
    assert results["stages"]["phantom"]["n_markers"] == 11
