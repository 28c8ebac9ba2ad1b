"""RegistrationSettings.depth_render_method: one view's depth refinement rendered by another DRR method."""

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.registration import _register as reg
from carmnav.registration import mtre, perturb, prepared_volume, register_once

OFFSET = np.r_[np.deg2rad([1.0, -1.0, 0.5]), 2.0, -1.5, 2.0]


def test_unknown_depth_render_method_is_refused_naming_the_setting(scene):
    with pytest.raises(InputError, match="depth_render_method must be 'fast' or 'joseph'"):
        register_once(None, scene.xrays[:1], scene.truth, depth_render_method="siddon")


def test_joseph_renders_only_the_depth_refinement_and_lands_on_the_truth(scene, monkeypatch):
    calls = []
    real = reg.render

    def spy(vol, poses, projector, method="fast", **kw):
        calls.append((method, np.asarray(poses).reshape(-1, 4, 4).shape[0]))
        return real(vol, poses, projector, method=method, **kw)

    monkeypatch.setattr(reg, "render", spy)
    vol = prepared_volume(scene.phantom.volume)
    init = perturb(scene.truth, OFFSET, scene.centre_tracker)
    opts = {"global_search": False, "max_iterations": 6}
    res = register_once(vol, scene.xrays[:1], init, roi=scene.roi, depth_render_method="joseph", **opts)
    methods = [m for m, _ in calls]
    assert "joseph" in methods and "fast" in methods
    # The depth refinement (profiles and its 6-DoF LM) comes after every coarse level: the joseph renders form one
    # block, and the verdict's stage after it renders "fast" again.
    first, last = methods.index("joseph"), len(methods) - 1 - methods[::-1].index("joseph")
    assert set(methods[first:last + 1]) == {"joseph"} and "fast" in methods[last + 1:]
    assert res.depth_search is not None and res.depth_search["renders"] == sum(
        n for m, n in calls if m == "joseph")
    # Against the simulation's truth: the pose is as good as with the default method on this scene (both within
    # the scene's one-view error; the 2 mm phantom's DRR-made X-rays).
    calls.clear()
    fast = register_once(vol, scene.xrays[:1], init, roi=scene.roi, **opts)
    assert set(m for m, _ in calls) == {"fast"}
    e_j = mtre(res.tracker_from_ct, scene.truth, scene.target_ct)
    e_f = mtre(fast.tracker_from_ct, scene.truth, scene.target_ct)
    assert e_j < 1.5 and e_f < 1.5, (e_j, e_f)
    assert not np.allclose(res.tracker_from_ct, fast.tracker_from_ct)
