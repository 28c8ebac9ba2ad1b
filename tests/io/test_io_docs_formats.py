"""Every JSON example of docs/conventions.md parses with the carmnav reader of its format, so the specification
cannot drift from the code."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "conventions.md"
FORMATS = {"transform", "joints", "ik_target", "xray", "fk_output", "ik_output", "plan", "intrinsics",
           "camera_poses", "markers"}


def _examples() -> list[tuple[str, str]]:
    text = DOC.read_text()
    return re.findall(r"<!-- format: (\w+) -->\s*```json\n(.*?)```", text, flags=re.S)


def test_every_format_has_an_example():
    found = {name for name, _ in _examples()}
    assert found == FORMATS, (FORMATS - found, found - FORMATS)


def _check_transform(path, data):
    from carmnav.io import read_transform

    np.testing.assert_array_equal(read_transform(path, data["from"], data["to"]), data["matrix"])


def _check_joints(path, data):
    from carmnav.kinematics import joints_to_dict, read_joints

    q, device = read_joints(path)
    assert device == data["device"]
    assert joints_to_dict(q) == pytest.approx(data["joints"])


def _check_ik_target(path, data):
    from carmnav.kinematics import read_ik_target

    t = read_ik_target(path)
    assert t.six_dof == ("roll_deg" in data or "base_from_source" in data)
    if "source_position_mm" in data:
        np.testing.assert_allclose(t.source_position_mm, data["source_position_mm"])


def _check_xray(path, data):
    from carmnav.io import read_xray

    rows, cols = data["size_px"]
    np.save(path.parent / data["image"], np.zeros((rows, cols), np.float32))
    xr = read_xray(path)
    p = xr.projector
    assert (p.sdd_mm, list(p.size_px), list(p.pixel_spacing_mm)) == (data["sdd_mm"], data["size_px"],
                                                                     data["pixel_spacing_mm"])
    assert list(p.principal_point_px) == data["principal_point_px"] and xr.values == data["values"]
    np.testing.assert_array_equal(p.tracker_from_source, data["tracker_from_source"])


def _check_fk_output(path, data):
    from carmnav.io import parse_matrix
    from carmnav.kinematics import read_joints

    read_joints(path)
    parse_matrix(data["base_from_source"], "base_from_source")
    for name, m in data["frames"].items():
        parse_matrix(m, name)
    assert isinstance(data["within_limits"], bool)


def _check_ik_output(path, data):
    from carmnav.kinematics import joints_from_dict, joints_to_dict, read_joints

    read_joints(path)  # an IK result is a joint configuration too
    for s in data["solutions"]:
        joints_from_dict(s["joints"])
    keys = set(joints_to_dict(np.zeros(8)))
    assert all(m["joint"] in keys for m in data["moves"])
    assert {"reachable", "residual_mm", "residual_deg", "within_limits"} <= set(data)


def _check_plan(path, data):
    from carmnav.geometry import Projector, SourcePose, transform_from_source_pose
    from carmnav.io import parse_matrix
    from carmnav.planning import read_plan

    plan = read_plan(path)
    assert plan["cone"] in ("rectangular", "circular") and plan["inputs"]["cone"] == plan["cone"]
    assert {"method", "near_mm", "far_mm", "margin_mm", "hands"} <= set(plan["inputs"])
    sp = data["source_pose"]
    pose = SourcePose(sp["x_mm"], sp["y_mm"], sp["z_mm"],
                      *np.radians([sp["alpha_deg"], sp["beta_deg"], sp["gamma_deg"]]), roll=np.radians(sp["roll_deg"]))
    np.testing.assert_allclose(transform_from_source_pose(pose), parse_matrix(data["tracker_from_source"], "plan"),
                               atol=1e-9)
    Projector(**data["detector"])
    assert {"tracker_from_base", "joints_fixed_base", "joints_mobile_base", "clearances_mm", "mode", "method",
            "cost"} <= set(data)


def _check_intrinsics(path, data):
    from carmnav.io import read_json

    read_json(path, "camera intrinsics")
    assert data["model"] in ("PINHOLE", "OPENCV")
    assert data["cx"] == (data["width"] - 1) / 2 and data["cy"] == (data["height"] - 1) / 2  # OpenCV centres
    assert len(data["distortion"]) == 4


def _check_camera_poses(path, data):
    from carmnav.io import parse_matrix, read_json

    read_json(path, "camera poses")
    for im in data["images"]:
        parse_matrix(im["tracker_from_camera"], im["file"])


def _check_markers(path, data):
    from carmnav.io import read_json
    from carmnav.phantom import PhantomConfig, make_phantom

    read_json(path, "markers")
    written = make_phantom(0, PhantomConfig(spacing_mm=8.0, n_markers=2)).markers_json()
    assert set(data) - {"version"} == set(written)  # the phantom writes exactly these keys
    assert all(set(m) == {"id", "position_mm"} and len(m["position_mm"]) == 3 for m in data["markers"])


@pytest.mark.parametrize("k", range(len(_examples()) or 1))
def test_example_parses_with_its_reader(tmp_path, k):
    examples = _examples()
    assert examples, f"no format examples in {DOC}"
    name, text = examples[k]
    data = json.loads(text)
    path = tmp_path / f"{name}.json"
    path.write_text(text)
    globals()[f"_check_{name}"](path, data)
