"""The command line keeps its promise: bad input is one line ``carmnav: error: ...`` and exit code 2 (no
traceback), one spelling per option across commands, ``carmnav --version``."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version

import pytest
import typer
from typer.testing import CliRunner

from carmnav.cli import app

runner = CliRunner()


def _run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "carmnav", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def _one_error_line(res, *words):
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error:"), res.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def ph_dir(tmp_path_factory, phantom_coarse):
    d = tmp_path_factory.mktemp("promises")
    phantom_coarse.save(d / "ph")
    (d / "afile").write_text("I am a file, not a folder\n")
    return d


def test_version_prints_the_installed_package_version():
    res = _run_cli("--version")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"carmnav {version('carmnav')}"


@pytest.mark.parametrize("args", [
    ["demo", "--quick", "--out", "afile/demo"],
    ["phantom", "afile/ph", "--spacing-mm", "6"],
    ["drr", "ph/ct.nii.gz", "--source-pose", "0,-600,0,90,0,90", "--size", "8", "--out", "afile/drr.png"],
    ["plan", "ph/ct.nii.gz", "--roi", "vertebrae_L3", "--size", "32", "--spacing-mm", "8", "--out", "afile/plan.json"],
    ["fk", "--q", "0,0,0,225,0,100,0,0", "--out", "afile/fk.json"],
    # refused before the CT or the X-rays are read (so before the slow registration, not after it)
    ["register", "ph/ct.nii.gz", "no_such_xray.json", "--out", "afile/reg.json"],
], ids=["demo", "phantom", "drr", "plan", "fk", "register"])
def test_out_below_an_existing_file_is_one_line_exit_2(ph_dir, args):
    line = _one_error_line(_run_cli(*args, cwd=ph_dir), "afile", "existing file")
    assert "Traceback" not in line


@pytest.mark.parametrize("cmd", [["phantom", "ph_neg"], ["demo", "--quick", "--out", "demo_neg"]])
def test_negative_seed_is_one_line_exit_2(tmp_path, cmd):
    _one_error_line(_run_cli(*cmd, "--seed", "-1", cwd=tmp_path), "seed", "-1")


def _visible_options() -> dict[str, set[str]]:
    cmd = typer.main.get_command(app)
    out: dict[str, set[str]] = {}
    for name, sub in cmd.commands.items():
        for p in sub.params:
            if getattr(p, "hidden", False):
                continue
            for o in p.opts + list(getattr(p, "secondary_opts", [])):
                if o.startswith("--"):
                    out.setdefault(o, set()).add(name)
    return out


def test_one_spelling_per_option_across_commands():
    """An option with a unit suffix (--sdd-mm) has no unit-less twin (--sdd) in another command."""
    opts = _visible_options()
    clashes = {o: (opts[o], opts[o + sfx]) for o in opts for sfx in ("-mm", "-deg", "-px") if o + sfx in opts}
    assert not clashes, clashes


def test_hidden_old_spellings_still_work(ph_dir, tmp_path):
    from carmnav.io import read_xray

    common = [str(ph_dir / "ph" / "ct.nii.gz"), "--source-pose", "0,-600,0,90,0,90", "--size", "12"]
    a = runner.invoke(app, ["drr", *common, "--sdd", "800", "--spacing", "7", "--out", str(tmp_path / "a.npy")])
    b = runner.invoke(app, ["drr", *common, "--sdd-mm", "800", "--spacing-mm", "7", "--out", str(tmp_path / "b.npy")])
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    pa, pb = read_xray(tmp_path / "a.json").projector, read_xray(tmp_path / "b.json").projector
    assert pa.sdd_mm == pb.sdd_mm == 800.0 and pa.pixel_spacing_mm == pb.pixel_spacing_mm == (7.0, 7.0)
    assert "--sdd " not in runner.invoke(app, ["drr", "--help"]).output


def test_cli_doc_lists_every_command_and_the_version_flag():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text()
    for name in typer.main.get_command(app).commands:
        assert f"`carmnav {name}" in doc, name
    assert "carmnav --version" in doc
    for opt in ("--sdd-mm", "--image-up", "--spacing-mm"):  # drr's options, as in carmnav drr --help
        assert opt in doc.split("## `carmnav drr`")[1].split("\n## ")[0], opt
