"""The workspace numbers in benchmarks/README_kinematics.md and docs/kinematics.md are the ones that
``benchmarks/kinematics.py --workspace`` prints (issue 9: numbers in documents come from code)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("kinematics_bench", ROOT / "benchmarks" / "kinematics.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_workspace_table_is_the_scripts_output():
    printed = _bench().workspace_table()
    rows = [line for line in printed.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == 3  # header + one row per device
    readme = (ROOT / "benchmarks" / "README_kinematics.md").read_text()
    docs = (ROOT / "docs" / "kinematics.md").read_text()
    assert printed in readme, "README_kinematics.md: paste the output of python benchmarks/kinematics.py --workspace"
    assert "python benchmarks/kinematics.py --workspace" in readme
    for row in rows:
        assert row in docs, f"docs/kinematics.md lacks the printed row {row!r}"
    assert "python benchmarks/kinematics.py --workspace" in docs
