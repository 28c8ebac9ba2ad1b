"""``carmnav experiment`` (registered on its own app here; the lead adds it to cli/_main.py's COMMAND_MODULES):
a quick run writes experiment.json with the three settings; bad options are refused before anything runs."""

import json

import pytest
import typer
from typer.testing import CliRunner

from carmnav.cli import _experiment
from carmnav.errors import InputError


def _app():
    app = typer.Typer()
    _experiment.register(app)

    @app.command()
    def other():  # a second command, so that typer keeps the command name
        pass

    return app


def test_quick_experiment_writes_results(tmp_path):
    out = tmp_path / "exp"
    r = CliRunner().invoke(_app(), ["experiment", "--out", str(out), "--n", "1", "--threads", "--quick",
                                    "--no-registration"])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "experiment.json").read_text())
    assert set(data["summary"]["settings"]) == {"manual", "fixed", "mobile"}
    assert "per setting:" in r.stdout and "results:" in r.stdout


def test_no_fine_ends_guidance_at_the_coarse_tolerances(tmp_path):
    out = tmp_path / "exp"
    r = CliRunner().invoke(_app(), ["experiment", "--out", str(out), "--n", "1", "--threads", "--quick",
                                    "--no-registration", "--no-fine-alignment"])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "experiment.json").read_text())
    assert data["fine"] is None and data["sensitivity"] is None
    guided = [c for c in data["cases"].values() if c["setting"] in (2, 3)]  # 2, 3: the guided settings
    assert len(guided) == 2 and all(c["fine_phase"] is False and "fine_met" not in c for c in guided)


@pytest.mark.parametrize("args, msg", [(["--n", "0"], "--n"), (["--workers", "0"], "--workers"),
                                       (["--seed", "-1"], "--seed")])
def test_bad_options(tmp_path, args, msg):
    r = CliRunner().invoke(_app(), ["experiment", "--out", str(tmp_path / "o"), *args])
    assert isinstance(r.exception, InputError) and msg in str(r.exception)
    assert not (tmp_path / "o").exists()
