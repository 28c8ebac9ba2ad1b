"""The patient surface as a collision body: the demo scene's real skin mesh (the 2 mm phantom) against the scene's
own point-sample clearance (no fcl) and the phantom's anatomy (its centre is inside the body)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fcl")

from carmnav.geometry import apply  # noqa: E402
from carmnav.motion import box_obstacle, environment_from_scene, obstacle_distance, pose_clearance  # noqa: E402


@pytest.fixture(scope="module")
def scene(phantom_coarse):
    from carmnav.demo._stage_scene import demo_scene

    return demo_scene(phantom_coarse, quick=True)


def test_tube_to_skin_agrees_with_the_scene_point_samples(scene):
    env = environment_from_scene(scene)
    assert [o.name for o in env.obstacles] == ["table", "skin", "hand/0"]
    c = pose_clearance(scene.device, scene.q, env, all_pairs=True)
    ref = scene.collision_clearances_mm()["tube_to_surface"]  # sphere centre to skin vertices, minus the radius
    assert 0.0 < c.pairs[("tube", "skin")] == pytest.approx(ref, abs=3.0)


def test_tube_lifted_into_the_patient_collides(scene):
    """Without the table, raising the lift to 300 mm pushes the tube housing up into the patient's front."""
    env = environment_from_scene(scene, table=False, hands=False)
    q = scene.device.home.copy()
    q[3] = 300.0
    assert pose_clearance(scene.device, q, env, all_pairs=True).pairs[("tube", "skin")] == 0.0
    scene.set_joints(q)
    assert scene.collision_clearances_mm()["tube_to_surface"] < 0.0


def test_a_body_wholly_inside_the_patient_is_a_collision(scene, phantom_coarse):
    """A 20 mm cube at the CT centre (inside the phantom's body) touches no skin triangle, yet collides; the same
    cube 400 mm above the back is clear by about 400 mm less the body's half-depth."""
    skin = environment_from_scene(scene, table=False, hands=False).obstacles[0]
    vol = phantom_coarse.volume
    centre_ct = apply(vol.ct_from_voxel, (np.array(vol.hu.shape) - 1) / 2.0)
    centre = apply(scene.tracker_from_ct, centre_ct)
    inside = box_obstacle("probe", centre - 10.0, centre + 10.0)
    import fcl

    raw = fcl.distance(skin.collision_object(), inside.collision_object(), fcl.DistanceRequest(), fcl.DistanceResult())
    assert raw > 20.0  # fcl alone measures to the skin surface around it
    assert obstacle_distance(skin, inside) == 0.0
    above = box_obstacle("probe", centre + [-10.0, -10.0, 390.0], centre + [10.0, 10.0, 410.0])
    top = float(skin.hi_mm[2])
    assert obstacle_distance(skin, above) == pytest.approx(centre[2] + 390.0 - top, abs=5.0)
