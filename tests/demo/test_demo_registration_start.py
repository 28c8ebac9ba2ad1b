"""The demo's registration starts from the appearance model's surface-to-CT pose when that stage left one
(issue 11: "the demo starts 2D/3D registration from it"), and reports the start it used."""

import numpy as np

from carmnav.ct import roi
from carmnav.demo import _stage_registration as stage
from carmnav.demo._context import DemoContext
from carmnav.demo._room import default_room
from carmnav.geometry import apply
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.registration import mtre, perturb


def test_registration_starts_from_the_surface_pose(tmp_path):
    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    truth = default_room(ph).tracker_from_ct
    centre = apply(truth, roi(ph.labels, stage.ROI).centre_ct)
    surface = perturb(truth, np.r_[np.deg2rad([0.5, -0.4, 0.3]), 1.5, -1.0, 0.8], centre)
    ctx = DemoContext(tmp_path, quick=True)
    ctx.state.update(phantom=ph, tracker_from_ct_surface=surface)
    res = stage.run(ctx).results
    assert res["start"].startswith("the appearance model")
    lab = ph.labels
    target = apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of(stage.ROI))[::5])
    assert np.isclose(res["initial_mtre_mm"], mtre(surface, truth, target))
    assert res["biplane"]["converged"] and res["biplane"]["mtre_mm"] < 0.5
