"""``carmnav view``: bad input is one line and exit 2 (a port in use names the next free one), ``--snapshot``
writes a picture, ``--serve-s`` serves the page and stops."""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
from typer.testing import CliRunner

from _igtl_peer import free_port as _free_port
from carmnav.cli import app

runner = CliRunner()


def _run(capsys, *args):
    """``carmnav view ARGS`` through the CLI's entry point (as the installed command runs it), in this process:
    (exit code, stderr)."""
    from carmnav.cli import main

    with pytest.raises(SystemExit) as ex:
        main(["view", *args])
    return ex.value.code, capsys.readouterr().err


def _one_line_exit_2(res, *words):
    code, err = res
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error: "), err
    for w in words:
        assert w in lines[0]
    return lines[0]


def test_port_in_use_names_the_next_free_port(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        line = _one_line_exit_2(_run(capsys, "--demo", "--port", str(busy)), f"port {busy}", "in use")
        suggested = int(line.rsplit("--port ", 1)[1])
        assert suggested > busy
        with socket.socket() as t:  # the suggestion is free: we can listen on it
            t.bind(("127.0.0.1", suggested))
            t.listen()


@pytest.mark.parametrize("args, words", [
    ([], ["--demo", "--session"]),
    (["--demo", "--session", "."], ["exactly one"]),
    (["--demo", "--plan-view", "sideways"], ["--plan-view", "sideways"]),
    (["--demo", "--snapshot", "scene.bmp"], ["--snapshot"]),
    (["--demo", "--snapshot", "plan.json"], ["--snapshot"]),  # never a session input's name: those are not pictures
    (["--demo", "--port", "70000"], ["--port", "70000"]),
    (["--demo", "--serve-s", "-1"], ["--serve-s"]),
    (["--demo", "--tracker", "optitrack"], ["--tracker", "optitrack"]),
    (["--demo", "--tracker", "igtl://127.0.0.1:99999"], ["igtl://HOST:PORT", "99999"]),
    (["--demo", "--tracker", "igtl://127.0.0.1:18944", "--snapshot", "s.png"], ["--snapshot", "igtl"]),
    (["--demo", "--plan-view", "bullseye", "--bullseye-axis", "0,0"], ["--bullseye-axis", "0,0"]),
    (["--demo", "--plan-view", "bullseye", "--bullseye-axis", "0,0,0"], ["--bullseye-axis", "non-zero"]),
    (["--demo", "--bullseye-axis", "up"], ["--bullseye-axis", "'up'"]),
    (["--session", "no_such_folder"], ["no_such_folder", "does not exist"]),
])
def test_bad_input_is_one_line_exit_2(tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    _one_line_exit_2(_run(capsys, *args), *words)


def test_snapshot_writes_a_picture_of_the_scene(tmp_path):
    from PIL import Image

    out = tmp_path / "pics" / "scene.png"
    res = runner.invoke(app, ["view", "--session", str(tmp_path), "--snapshot", str(out)])
    assert res.exit_code == 0, res.output
    assert "missing: ct.nii.gz" in res.output  # an empty session: what exists is drawn, the rest named
    img = np.asarray(Image.open(io.BytesIO(out.read_bytes())).convert("RGB")).astype(float)
    assert img.shape[0] > 200 and img.std() > 10  # not a blank picture


def test_serve_s_serves_the_page_then_stops():
    port = _free_port()
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "carmnav", "view", "--demo", "--port", str(port), "--serve-s",
                             "4", "--tracker", "sim"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        html, deadline = None, time.monotonic() + 60
        while html is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                html = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read().decode()
            except OSError:
                time.sleep(0.2)
        print(f"carmnav view --demo: page served after {time.perf_counter() - t0:.1f} s")
        assert html is not None and "<html" in html.lower()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert f"serving the scene at http://127.0.0.1:{port}" in out
