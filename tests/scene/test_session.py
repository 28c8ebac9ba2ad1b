"""A session folder: the scene shows what exists and names what is missing."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.scene import load_session


def test_empty_session_shows_the_carm_and_names_every_missing_part(tmp_path):
    m = load_session(tmp_path)
    kinds = {p.kind for p in m.parts.values()}
    assert {"carm", "cone"} <= kinds and not kinds & {"skin", "bone", "roi"}
    text = " ".join(m.missing)
    for name in ("joints.json", "plan.json", "tracker_from_base.json", "ct.nii.gz", "labels.nii.gz", "mesh.ply"):
        assert name in text
    assert m.preview() is None
    assert np.allclose(m.q, m.device.home)
    assert any(w.startswith("missing: model/mesh.ply") for w in m.warnings())


def test_session_with_the_phantom_files(tmp_path, phantom_coarse):
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.io import write_transform
    from carmnav.kinematics import load_device, write_joints

    phantom_coarse.save(tmp_path)
    room = default_room(phantom_coarse)
    write_transform(tmp_path / "tracker_from_ct.json", room.tracker_from_ct, "ct", "tracker")
    write_transform(tmp_path / "tracker_from_base.json", demo_base_pose(), "base", "tracker")
    dev = load_device("arcadis-varic")
    q = dev.home.copy()
    q[7] = np.radians(15.0)
    write_joints(tmp_path / "joints.json", q, dev.name)
    m = load_session(tmp_path)
    assert {"skin", "bone", "roi"} <= set(m.parts)
    assert np.allclose(m.q, q)
    assert np.allclose(m.frames()["ct"], room.tracker_from_ct)
    assert np.allclose(m.tracker_from_base, demo_base_pose())
    assert m.roi_name == "vertebrae_L1"  # the first label present
    assert m.preview(16).max() > 0
    assert any("mesh.ply" in x for x in m.missing) and not any("ct.nii.gz" in x for x in m.missing)
    # the skin is the session's skin.ply (CT frame), unchanged
    from carmnav.ct import read_ply

    assert np.allclose(m.parts["skin"].vertices_mm, read_ply(tmp_path / "skin.ply").vertices)


def test_session_ct_without_its_pose_is_not_shown(tmp_path, phantom_coarse):
    phantom_coarse.save(tmp_path)
    m = load_session(tmp_path)
    assert "skin" not in m.parts and m.preview() is None
    assert any(x.startswith("tracker_from_ct.json") for x in m.missing)


def test_missing_session_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_session(tmp_path / "nope")


def test_session_plan_gives_the_ghost_hands_and_table(tmp_path, demo_model):
    from carmnav.io import write_transform
    from carmnav.planning import write_plan

    plan = demo_model.run_plan("ap")
    write_plan(tmp_path / "plan.json", plan)
    write_transform(tmp_path / "tracker_from_base.json", demo_model.tracker_from_base, "base", "tracker")
    m = load_session(tmp_path)
    # the plan file's joints (degrees, mm) give the same ghost as the plan in memory
    assert np.allclose(m.ghost_q, demo_model.ghost_q, atol=1e-9)
    assert np.allclose(m.frames()["ghost/source"][:3, 3], plan.tracker_from_source[:3, 3], atol=1e-4)
    assert [h.name for h in m.hands] == [h.name for h in demo_model.hands]
    assert np.allclose(m.hands[0].p1_mm, demo_model.hands[0].p1_mm)
    assert np.allclose(m.table.max_mm, demo_model.table.max_mm)
    assert m.cone_shape == "circular"
    assert not any(x.startswith("plan.json") for x in m.missing)
