"""Workspace ratio, joint/target JSON files and the fk / ik commands."""

import json

import numpy as np
import pytest

from carmnav.cli import main
from carmnav.errors import FormatError
from carmnav.kinematics import (
    ik_beam,
    joints_from_dict,
    joints_to_dict,
    load_device,
    random_configuration,
    read_ik_target,
    read_joints,
    workspace_ratio,
    write_joints,
)


def test_workspace_ratio():
    rep = workspace_ratio("arcadis-varic", n=60, rng=0)
    assert rep.reached_8dof >= rep.reached_5dof and rep.reached_8dof == 60
    assert rep.ratio > 1.0
    # the counts agree with the full IK on a few targets
    from carmnav.kinematics import sample_beam_targets
    from carmnav.kinematics._workspace import reachable_fixed

    dev = load_device("arcadis-varic")
    src, beam, _, _ = sample_beam_targets(dev, 60, 0)
    for p, b in zip(src[:12], beam[:12], strict=True):
        assert ik_beam(dev, p, b).reachable == reachable_fixed(dev, p, b)


def test_joint_files(tmp_path):
    dev = load_device("arcadis-varic")
    q = random_configuration(dev, 0)
    write_joints(tmp_path / "q.json", q, dev.name)
    q2, name = read_joints(tmp_path / "q.json")
    assert name == "arcadis-varic" and np.allclose(q, q2)
    d = joints_to_dict(q)
    assert d["orbital_deg"] == pytest.approx(np.degrees(q[7]))
    with pytest.raises(FormatError, match="unknown joint"):
        joints_from_dict({"elbow_deg": 3})
    with pytest.raises(FormatError, match="missing joint"):
        joints_from_dict({"lift_mm": 3})
    with pytest.raises(FormatError, match="finite"):
        joints_from_dict({**d, "lift_mm": float("nan")})


def test_target_files(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"version": 1, "frame": "base", "source_position_mm": [1, 2, 3],
                             "beam_direction": [0, 0, 2], "roll_deg": 90}))
    t = read_ik_target(p)
    assert t.six_dof and np.allclose(t.base_from_source[:3, 2], [0, 0, 1])
    p.write_text(json.dumps({"version": 1, "frame": "tracker", "source_position_mm": [1, 2, 3],
                             "beam_direction": [0, 0, 1]}))
    with pytest.raises(FormatError, match="base frame"):
        read_ik_target(p)
    p.write_text('{"version": 1, "source_position_mm": [NaN, 0, 0], "beam_direction": [0, 0, 1]}')
    with pytest.raises(FormatError, match="NaN"):
        read_ik_target(p)


def test_cli_fk_ik(tmp_path, capsys):
    dev = load_device("arcadis-varic")
    q = dev.home.copy()
    q[6], q[7] = 0.2, 0.3
    write_joints(tmp_path / "q.json", q, dev.name)
    with pytest.raises(SystemExit) as ex:
        main(["fk", "--device", "arcadis-varic", "--q", str(tmp_path / "q.json"), "--out", str(tmp_path / "fk.json")])
    assert ex.value.code == 0
    fk = json.loads((tmp_path / "fk.json").read_text())
    t = np.array(fk["base_from_source"])
    assert np.allclose(t, dev.fk(q)) and "detector" in fk["frames"]
    target = {"version": 1, "frame": "base", "source_position_mm": t[:3, 3].tolist(),
              "beam_direction": t[:3, 2].tolist()}
    (tmp_path / "target.json").write_text(json.dumps(target))
    for base in ("fixed", "mobile"):
        with pytest.raises(SystemExit) as ex:
            main(["ik", "--device", "arcadis-varic", "--target", str(tmp_path / "target.json"), "--base", base,
                  "--current", "0,0,0,225,0,100,0,0", "--out", str(tmp_path / f"ik_{base}.json")])
        assert ex.value.code == 0
        out = json.loads((tmp_path / f"ik_{base}.json").read_text())
        assert out["version"] == 1 and out["reachable"] and out["residual_mm"] < 1e-3
        assert all(k in out for k in ("solutions", "residual_deg", "moves", "joints"))
        qo, _ = read_joints(tmp_path / f"ik_{base}.json")
        assert np.allclose(dev.fk(qo)[:3, 3], t[:3, 3], atol=1e-6)
        if base == "fixed":
            assert len(out["solutions"]) >= 2 and all("within_limits" in s for s in out["solutions"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**target, "beam_direction": [0, 0, 0]}))
    with pytest.raises(SystemExit) as ex:
        main(["ik", "--target", str(bad)])
    assert ex.value.code == 2
    assert "beam_direction is zero" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["fk", "--q", "1,2,3"])
    assert ex.value.code == 2
