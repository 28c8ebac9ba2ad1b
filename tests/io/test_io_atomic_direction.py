"""The shared atomic writer (``carmnav._atomic``): clear errors for output paths that cannot be written, and the
dependency direction (``carmnav.io`` knows no CT stage)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from carmnav.errors import InputError


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print(' '.join(m for m in sys.modules if m.startswith('carmnav')))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return set(res.stdout.split())


def test_io_does_not_import_ct():
    mods = _modules_after_import("carmnav.io")
    assert "carmnav.io" in mods
    assert not any(m == "carmnav.ct" or m.startswith("carmnav.ct.") for m in mods), sorted(mods)


def test_atomic_write_is_one_function_everywhere():
    import carmnav.ct
    import carmnav.io
    from carmnav._atomic import atomic_write

    assert carmnav.ct.atomic_write is atomic_write and carmnav.io.atomic_write is atomic_write


def test_writing_below_a_file_names_the_file(tmp_path):
    from carmnav.io import atomic_write, write_json

    (tmp_path / "afile").write_text("x")
    for target in (tmp_path / "afile" / "out.json", tmp_path / "afile" / "deeper" / "out.json"):
        with pytest.raises(InputError, match="afile.*existing file") as err:
            write_json(target, {"a": 1})
        assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="existing folder"):
        atomic_write(tmp_path, lambda p: p.write_text("x"))
    assert (tmp_path / "afile").read_text() == "x"


def test_every_writer_refuses_a_folder_below_a_file(tmp_path):
    from carmnav.ct import Volume, save_volume, write_label_table
    from carmnav.geometry import Projector
    from carmnav.io import write_image, write_transform, write_xray

    (tmp_path / "f").write_text("x")
    bad = tmp_path / "f"
    writers = [
        lambda: write_transform(bad / "t.json", np.eye(4), "ct", "tracker"),
        lambda: write_image(bad / "i.png", np.zeros((2, 2))),
        lambda: write_xray(bad / "x.json", np.zeros((2, 2)), Projector(1000.0, (2, 2), (1.0, 1.0))),
        lambda: save_volume(Volume(np.zeros((2, 2, 2), np.float32), np.eye(4)), bad / "v.nii.gz"),
        lambda: write_label_table({1: "a"}, bad / "labels.csv"),
    ]
    for w in writers:
        with pytest.raises(InputError, match="existing file"):
            w()


def test_ensure_folder_without_create_only_checks(tmp_path):
    from carmnav.io import ensure_folder

    assert ensure_folder(tmp_path / "a" / "b", create=False) == tmp_path / "a" / "b"
    assert not (tmp_path / "a").exists()
    ensure_folder(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir()
