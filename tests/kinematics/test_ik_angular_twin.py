"""The angular joint spans more than a turn (+-190 deg on the Arcadis Varic), so a pose near 180 deg has two angular
values; base-fixed IK returns the one near the current angular (no full turn shown to the operator)."""

import numpy as np
import pytest

from carmnav.kinematics import ik_beam, ik_pose, load_device

DEVICE = load_device("arcadis-varic")


def _configs(n=40, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = DEVICE.home.copy()
        q[3], q[4], q[5] = rng.uniform(50, 400), rng.uniform(-0.2, 0.2), rng.uniform(20, 180)
        q[6] = rng.choice([1.0, -1.0]) * rng.uniform(np.pi - 0.15, np.pi + 0.15)
        q[7] = rng.uniform(-0.7, 1.5)
        if DEVICE.within_limits(q):
            yield q


@pytest.mark.parametrize("solver", ["pose", "beam"])
def test_the_returned_angular_is_the_twin_near_the_current_one(solver):
    n = 0
    for q in _configs():
        t = DEVICE.fk(q)
        twin = q.copy()
        twin[6] -= np.sign(q[6]) * 2 * np.pi
        for current in (q, twin) if DEVICE.within_limits(twin) else (q,):
            res = (ik_pose(DEVICE, t, base="fixed", current=current) if solver == "pose" else
                   ik_beam(DEVICE, t[:3, 3], t[:3, 2], base="fixed", current=current))
            assert res.reachable
            assert np.allclose(DEVICE.fk(res.q)[:3, 3], t[:3, 3], atol=1e-6)
            assert abs(res.q[6] - current[6]) < 0.5, (q[6], current[6], res.q[6])
            n += 1
    assert n >= 20
