"""`carmnav fk` warns on joints outside the limits and keeps "one line, exit 2"; the joint vector has one
representation (names, keys, mm / deg conversion) shared by kinematics, io and cli (issue 9)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import carmnav
from carmnav.cli import main
from carmnav.kinematics import (
    JOINT_KEYS,
    joints_from_dict,
    joints_from_user,
    joints_to_dict,
    joints_to_user,
    load_device,
    random_configuration,
)

SRC = Path(carmnav.__file__).parent


def _fk(args, capsys):
    with pytest.raises(SystemExit) as ex:
        main(["fk", *args])
    cap = capsys.readouterr()
    return ex.value.code, cap.out, cap.err


def test_fk_warns_on_joints_outside_the_limits(capsys, tmp_path):
    # swivel 20 deg (limits +-12.5) and orbital 100 deg (limits -45..90): two warnings, in user units; exit 0
    code, out, err = _fk(["--q", "0,0,0,225,20,100,0,100"], capsys)
    assert code == 0
    assert json.loads(out)["within_limits"] is False
    lines = [x for x in err.splitlines() if x]
    assert len(lines) == 2 and all(x.startswith("carmnav: warning: ") for x in lines)
    assert "swivel_deg = 20 " in lines[0] and "[-12.5, 12.5]" in lines[0] and "arcadis-varic" in lines[0]
    assert "orbital_deg = 100 " in lines[1] and "[-45, 90]" in lines[1]
    # the same from a joint file, written to --out: still a warning, still exit 0
    dev = load_device("arcadis-varic")
    q = dev.home.copy()
    q[3] = dev.upper[3] + 10.0
    (tmp_path / "q.json").write_text(json.dumps({"version": 1, "joints": joints_to_dict(q)}))
    code, _, err = _fk(["--q", str(tmp_path / "q.json"), "--out", str(tmp_path / "fk.json")], capsys)
    assert code == 0 and err.count("carmnav: warning:") == 1 and "lift_mm = 460 " in err and "[0, 450]" in err
    assert json.loads((tmp_path / "fk.json").read_text())["within_limits"] is False
    # inside the limits: silent
    code, _, err = _fk(["--q", "0,0,0,225,0,100,0,0"], capsys)
    assert code == 0 and err == ""


def test_fk_out_under_an_existing_file_is_one_line_exit_2(capsys, tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    code, _, err = _fk(["--q", "0,0,0,225,0,100,0,0", "--out", str(blocker / "fk.json")], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error: ") and "Traceback" not in err


def test_one_representation_of_the_joint_vector(capsys):
    import carmnav.kinematics._joint_files as files
    import carmnav.kinematics._profile as profile

    assert files.KEYS is JOINT_KEYS and profile.JOINT_KEYS is JOINT_KEYS
    dev = load_device("generic-isocentric")
    q = random_configuration(dev, 7)
    user = joints_to_user(q)
    assert np.allclose(user, [np.degrees(v) if k.endswith("_deg") else v for k, v in zip(JOINT_KEYS, q, strict=True)])
    assert np.allclose(joints_from_user(user), q) and np.allclose(joints_from_dict(joints_to_dict(q)), q)
    assert list(joints_to_dict(q).values()) == user.tolist()
    # the CLI's "8 numbers" are read with the same conversion
    code, out, _ = _fk(["--device", dev.name, "--q", ",".join(repr(v) for v in user.tolist())], capsys)
    assert code == 0
    assert np.allclose(np.array(json.loads(out)["base_from_source"]), dev.fk(joints_from_user(user)), atol=1e-9)


def test_no_hand_written_joint_conversion_or_point_transform():
    """No module re-defines the joint names or converts joint vectors by hand (IS_ANGLE with radians/degrees
    outside _profile.py), and the kinematics' own files map points with carmnav.geometry.apply, not
    ``R @ p + t`` by hand (numba kernels excepted)."""
    conv = re.compile(r"np\.(radians|degrees)\([^\n]*_ANGLE|_ANGLE\][^\n]*np\.(radians|degrees)")
    names = re.compile(r"\(\s*\"base_x\",\s*\"base_y\"")
    for f in SRC.rglob("*.py"):
        if f.name == "_profile.py" and f.parent.name == "kinematics":
            continue
        text = f.read_text()
        assert not conv.search(text), f"{f}: joint degrees converted by hand; use joints_from_user / joints_to_user"
        assert not names.search(text), f"{f}: joint names re-defined; import JOINT_NAMES"
    by_hand = re.compile(r"\[:3, :3\] @ [^\n]*\+ [^\n]*\[:3, 3\]")
    mine = [*(SRC / "kinematics").glob("*.py"), SRC / "demo" / "_stage_kinematics.py", SRC / "cli" / "_kinematics.py",
            *(Path(__file__).parent).glob("*.py")]
    for f in mine:
        if f.name in ("_kernels.py", Path(__file__).name):
            continue
        assert not by_hand.search(f.read_text()), f"{f}: a point transform written by hand; use geometry.apply"
