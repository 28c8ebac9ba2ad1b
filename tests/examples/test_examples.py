"""The scripts in examples/ run (as a user would: ``python examples/X.py OUT_DIR``), write what they say, and use
only the public API (``carmnav.<stage>`` exports, no private module or name)."""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("*.py"))
# the files each example must write into its output folder
WRITES = {
    "drr_of_the_phantom.py": ["phantom/ct.nii.gz", "phantom/labels.nii.gz", "pa.json", "pa.npy", "pa_xray.json"],
    "register_a_simulated_xray.py": ["tracker_from_ct.json"],
    "kinematics_fk_ik.py": ["q_fk.json", "q_mobile.json"],
    "plan_a_view.py": ["plan.json"],
    "json_files.py": ["tracker_from_ct.json", "q.json", "target.json", "xray.json", "xray.npy"],
}


def test_every_example_is_listed():
    assert sorted(p.name for p in SCRIPTS) == sorted(WRITES)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_uses_only_the_public_api(script):
    tree = ast.parse(script.read_text())
    assert ast.get_docstring(tree), f"{script.name}: a module docstring says what it shows and how to run it"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("carmnav"):
            assert not any(part.startswith("_") for part in node.module.split(".")), node.module
            public = importlib.import_module(node.module).__all__
            for alias in node.names:
                assert alias.name in public, f"{script.name}: {node.module}.{alias.name} is not exported"


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_runs_and_writes_its_files(script, tmp_path):
    res = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    for rel in WRITES[script.name]:
        assert (tmp_path / rel).is_file(), f"{script.name} did not write {rel}"
    for p in tmp_path.rglob("*.json"):
        assert json.loads(p.read_text())["version"] == 1, p
    CHECKS.get(script.name, lambda _: None)(tmp_path)


def _registration_recovers_the_pose(out: Path) -> None:
    """The written transform is a ct -> tracker file close to the example's own ground truth."""
    from carmnav.geometry import from_euler
    from carmnav.io import read_transform

    found = read_transform(out / "tracker_from_ct.json", expect_from="ct", expect_to="tracker")
    truth = from_euler("z", [np.pi / 2], [0.0, 0.0, 1000.0])  # as written in the example
    assert np.linalg.norm(found[:3, 3] - truth[:3, 3]) < 1.0
    assert np.allclose(found[:3, :3], truth[:3, :3], atol=0.01)


def _drr_is_a_line_integral_image(out: Path) -> None:
    """The DRR file holds the sidecar's size, and its values are line integrals of the phantom (positive, finite)."""
    from carmnav.io import read_xray

    xray = read_xray(out / "pa.json")
    assert xray.image.shape == tuple(xray.projector.size_px)
    assert np.isfinite(xray.image).all() and 1.0 < xray.image.max() < 20.0


CHECKS = {"register_a_simulated_xray.py": _registration_recovers_the_pose,
          "drr_of_the_phantom.py": _drr_is_a_line_integral_image}
