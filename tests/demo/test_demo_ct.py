"""``carmnav demo --ct CT --roi NAME`` on the real chest CT (issue 12, item 5): the stages run on the user's CT, the
plan aims at the chosen vertebra, the registration lands on the room's truth, and bad input is one line, exit 2.

The chest-CT tests skip when ../shared/data/chest-ct is absent (a fresh clone). The expectations are independent
of the demo's subject preparation: the L1 centroid and the mTRE are computed here from the ORIGINAL
full-resolution label map, mapped by the room's true ``tracker_from_ct``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CHEST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "chest-ct"
CT, LABELS = CHEST / "ct.nii.gz", CHEST / "labels.nii.gz"
ROI = "vertebrae_L1"
needs_chest = pytest.mark.skipif(not CT.exists() or not LABELS.exists(),
                                 reason=f"the chest CT is not in {CHEST} (../shared/data from the project root)")


# The command this test runs, as docs/cli.md shows it (with --quick: about 2 mm voxels).
COMMAND = ["demo", "--ct", str(CT), "--roi", ROI, "--quick"]


@pytest.fixture(scope="module")
def ct_run(tmp_path_factory):
    """``carmnav demo --ct CT --roi vertebrae_L1 --quick`` in a subprocess: (the subject it ran on, rebuilt here the
    same way; results.json; the plan file)."""
    import json

    from carmnav.demo._context import demo_context
    from carmnav.planning import read_plan

    out = tmp_path_factory.mktemp("demo-ct") / "out"
    res = subprocess.run([sys.executable, "-m", "carmnav", *COMMAND, "--out", str(out)], capture_output=True,
                         text=True, encoding="utf-8", timeout=1200)
    assert res.returncode == 0, res.stderr[-2000:]
    subject = demo_context(out.parent / "unused", quick=True, ct=CT, roi=ROI).subject
    results = json.loads((out / "results.json").read_text())["stages"]
    return subject, results, read_plan(out / "planning" / "plan.json")


@pytest.fixture(scope="module")
def l1_full_res():
    """(centroid (3,), voxel points (N, 3)) of L1 in the CT frame, from the original label map (mm)."""
    from carmnav.ct import load_labels
    from carmnav.geometry import apply

    lab = load_labels(LABELS)
    p = apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of(ROI)).astype(float))
    return p.mean(axis=0), p[::7]


@needs_chest
@pytest.mark.slow
def test_the_plan_aims_at_l1_where_it_truly_lies(ct_run, l1_full_res):
    from carmnav.demo._room import default_room
    from carmnav.geometry import apply

    sub, res, plan = ct_run
    truth = default_room(sub).tracker_from_ct
    true_centre = apply(truth, l1_full_res[0])
    aimed = np.asarray(res["planning"]["roi_centre_tracker_mm"])
    assert res["planning"]["roi"] == ROI
    # the planner aims at the registered pose: off by the registration error and the 2 mm resampling only
    assert np.linalg.norm(aimed - true_centre) < 3.0
    t = plan["tracker_from_source"]
    beam = t[:3, 2]
    miss = np.linalg.norm(np.cross(true_centre - t[:3, 3], beam))  # distance of the true centre from the beam
    assert miss < 3.0


@needs_chest
@pytest.mark.slow
def test_registration_error_against_the_room_truth_is_reported_and_small(ct_run, l1_full_res):
    from carmnav.demo._room import default_room
    from carmnav.registration import mtre

    sub, res, _ = ct_run
    reg = res["registration"]
    truth = default_room(sub).tracker_from_ct
    own = mtre(np.asarray(reg["tracker_from_ct"]), truth, l1_full_res[1])
    assert reg["roi"] == ROI and reg["biplane"]["mtre_mm"] < 2.0
    assert own < 2.5 and abs(own - reg["biplane"]["mtre_mm"]) < 1.0


@needs_chest
@pytest.mark.slow
def test_the_subject_lies_on_the_table_and_every_stage_reports(ct_run):
    from carmnav.demo._room import TABLE_TOP_Z_MM, default_room
    from carmnav.geometry import apply

    sub, res, _ = ct_run
    skin_tr = apply(default_room(sub).tracker_from_ct, sub.skin_mesh().vertices)
    # prone: the lowest skin point (anterior) on the table top, none below it (within a voxel)
    assert abs(skin_tr[:, 2].min() - TABLE_TOP_Z_MM) < 3.0
    assert res["phantom"]["subject"] == "ct" and res["phantom"]["n_markers"] == 11
    assert set(res) >= {"phantom", "drr", "xray", "registration", "planning", "guidance", "scene"}


def _cli(args):
    """The real command in a subprocess (main() turns an InputError into one line on stderr and exit 2)."""
    return subprocess.run([sys.executable, "-m", "carmnav", "demo", *args], capture_output=True, text=True,
                          timeout=120)


@needs_chest
@pytest.mark.parametrize("case", ["missing_ct", "unknown_roi", "other_grid"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, case):
    if case == "missing_ct":
        args, want = ["--ct", str(tmp_path / "nope.nii.gz"), "--roi", ROI], "does not exist"
    elif case == "unknown_roi":
        args, want = ["--ct", str(CT), "--roi", "vertebrae_L5"], "vertebrae_L1"
    else:
        from carmnav.phantom import PhantomConfig, make_phantom

        paths = make_phantom(0, PhantomConfig(spacing_mm=4.0)).save(tmp_path / "ph")
        args, want = ["--ct", str(CT), "--labels", str(paths["labels"]), "--roi", ROI], "grid"
    res = _cli([*args, "--out", str(tmp_path / "out"), "--quick"])
    assert res.returncode == 2, res.stderr
    err = res.stderr.strip()
    assert err.startswith("carmnav: error:") and len(err.splitlines()) == 1 and want in err, err
    assert not (tmp_path / "out").exists()  # nothing ran


def test_registration_rejects_a_surface_pose_that_disagrees_with_the_pre_registration(tmp_path):
    """On a real CT the quick camera sweep may triangulate too few markers and the appearance model's pose be far
    off: the registration must then start from the pre-registration and say so (a far surface pose given here)."""
    from carmnav.ct import roi
    from carmnav.demo import _stage_registration as stage
    from carmnav.demo._context import DemoContext
    from carmnav.demo._room import default_room
    from carmnav.geometry import apply
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.registration import perturb

    ph = make_phantom(0, PhantomConfig(spacing_mm=3.0))
    truth = default_room(ph).tracker_from_ct
    centre = apply(truth, roi(ph.labels, "vertebrae_L2").centre_ct)
    far = perturb(truth, np.r_[np.deg2rad([0.0, 30.0, 0.0]), 120.0, 0.0, 0.0], centre)
    ctx = DemoContext(tmp_path, quick=True, roi="vertebrae_L2")
    ctx.state.update(phantom=ph, tracker_from_ct_surface=far)
    res = stage.run(ctx).results
    assert res["roi"] == "vertebrae_L2"
    assert res["start"].startswith("a rough pre-registration") and "not used" in res["start"]
    rej = res["surface_start_rejected"]
    assert rej["rotation_deg"] > stage.SURFACE_AGREEMENT[1] or rej["roi_centre_mm"] > stage.SURFACE_AGREEMENT[0]
    assert 8.0 < res["initial_mtre_mm"] < 12.0  # the 9 mm / 4.5 deg pre-registration, not the far pose
    assert res["biplane"]["mtre_mm"] < 1.0
