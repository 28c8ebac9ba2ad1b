"""What an IK result or an FK call says is true of what it returns (issue 9): flags and residuals come from the
returned q after its last change, with the named tolerances; FK refuses a joint vector it would read past."""

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.kinematics import (
    CURRENT_TOL,
    LIMIT_TOL,
    REACH_TOL_MM,
    REACH_TOL_RAD,
    ets_frames,
    ik_beam,
    ik_pose,
    load_device,
    random_configuration,
)
from carmnav.kinematics import _kernels as K


def _inside(dev, q):
    """Independent of Device.within_limits: an explicit comparison with the profile's limits."""
    q = np.asarray(q)
    return bool(np.all(q >= dev.lower - LIMIT_TOL) and np.all(q <= dev.upper + LIMIT_TOL))


def _residuals(dev, q, p, b=None, r_des=None):
    """Residuals of q by the ETS chain (a second FK implementation): mm, and beam or rotation angle (rad)."""
    t = ets_frames(np.asarray(q)[None], dev.params)["source"][0]
    ep = float(np.linalg.norm(t[:3, 3] - p))
    if r_des is None:
        return ep, float(np.arctan2(np.linalg.norm(np.cross(t[:3, 2], b)), t[:3, 2] @ b))
    e = t[:3, :3].T @ r_des
    w = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    return ep, float(np.arctan2(0.5 * np.linalg.norm(w), 0.5 * (np.trace(e) - 1.0)))


def _check_result(dev, r, p, b=None, r_des=None):
    assert r.within_limits == _inside(dev, r.q)
    ep, ea = _residuals(dev, r.q, p, b, r_des)
    assert r.residual_mm == pytest.approx(ep, abs=1e-9) and r.residual_rad == pytest.approx(ea, abs=1e-10)
    assert r.reachable == (r.within_limits and ep <= REACH_TOL_MM and ea <= REACH_TOL_RAD)
    for s in r.solutions:
        assert s.within_limits == _inside(dev, s.q)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@pytest.mark.parametrize("roll", [0.0, 5e-9, 3e-7, 1e-3])
def test_pose_reachable_uses_the_named_tolerance(roll):
    """A fixed base cannot give an arbitrary image roll: a pose rotated about its own beam by ``roll`` leaves a
    roll residual, and ``reachable`` must follow REACH_TOL_RAD (today's main said reachable at 3e-7 rad, 30 times
    the REACH_TOL_RAD it exports)."""
    dev = load_device("arcadis-varic")
    for q in random_configuration(dev, 21, n=20):
        t = dev.fk(q) @ _rz(roll)
        r = ik_pose(dev, t, base="fixed", current=q)
        _check_result(dev, r, t[:3, 3], r_des=t[:3, :3])
        if roll >= 3e-7:
            assert not r.reachable and r.residual_rad > REACH_TOL_RAD


def test_beam_results_tell_the_truth_on_random_targets():
    dev = load_device("generic-isocentric")
    rng = np.random.default_rng(3)
    home = dev.fk(dev.home)
    for _ in range(40):
        p = home[:3, 3] + rng.uniform(-900, 900, 3)
        b = rng.normal(size=3)
        b /= np.linalg.norm(b)
        for base in ("fixed", "mobile"):
            _check_result(dev, ik_beam(dev, p, b, base=base), p, b)
    # some branches of a reachable target lie outside the limits, and say so
    q = random_configuration(dev, 4)
    t = dev.fk(q)
    r = ik_beam(dev, t[:3, 3], t[:3, 2], current=np.r_[q[:3], dev.home[3:]])
    assert r.reachable and any(not s.within_limits for s in r.solutions) and r.solutions[0].within_limits


def test_a_clipped_result_reports_the_residual_of_the_clipped_joints(monkeypatch):
    """The 8-DoF search hands back a q whose swivel lies 0.2 rad past its limit (a stand-in for any stage that
    leaves the limits); the result must be that q clipped, with the residual of the clipped joints recomputed by
    FK (today's main computed it before the clip and reported 0 mm, reachable)."""
    dev = load_device("arcadis-varic")
    q_out = dev.home.copy()
    q_out[4] = dev.upper[4] + 0.2
    t = dev.fk(q_out)
    p, b = t[:3, 3].copy(), t[:3, 2].copy()
    monkeypatch.setattr(K, "mobile_search", lambda *a: (q_out.copy(), 0.0))
    r = ik_beam(dev, p, b, base="mobile")
    assert r.q[4] == dev.upper[4] and r.within_limits
    ep, ea = _residuals(dev, r.q, p, b)
    assert ep > 50.0  # the clip moved the source by tens of mm
    _check_result(dev, r, p, b)
    assert not r.reachable
    assert r.solutions[0].residual_mm == pytest.approx(ep, abs=1e-9)


def test_current_just_outside_the_limits_keeps_a_fixed_base_fixed():
    """A current reading within CURRENT_TOL past a base limit is clipped onto it, and a fixed base does not move
    (today's main moved base_x by the excess on the fast path and listed it as a move)."""
    dev = load_device("arcadis-varic")
    cur = dev.home.copy()
    cur[0] = dev.upper[0] + 0.5 * CURRENT_TOL
    q = cur.copy()
    q[0] = dev.upper[0]
    q[6], q[7] = 0.3, 0.2
    t = dev.fk(q)
    for p, b in ((t[:3, 3], t[:3, 2]), (list(t[:3, 3]), list(t[:3, 2]))):  # fast path and checked path
        r = ik_beam(dev, p, b, base="fixed", current=cur)
        assert r.q[0] == dev.upper[0] and r.reachable
        assert not [m for m in r.moves if m.joint in ("base_x", "base_y", "base_yaw")]
        _check_result(dev, r, t[:3, 3], t[:3, 2])
    with pytest.raises(InputError, match="outside the joint limits"):
        ik_beam(dev, t[:3, 3], t[:3, 2], current=cur + np.eye(8)[0] * 2 * CURRENT_TOL)


BAD_Q = {"7 values": np.zeros(7), "9 values": np.zeros(9), "NaN": np.r_[np.zeros(7), np.nan],
         "inf": np.r_[np.inf, np.zeros(7)]}


@pytest.mark.parametrize("what", list(BAD_Q))
def test_fk_and_jacobian_refuse_bad_joint_vectors(what):
    dev = load_device("arcadis-varic")
    ws = dev.workspace()
    q = BAD_Q[what]
    match = "NaN or infinite" if what in ("NaN", "inf") else "8 values"
    for call in (dev.fk, dev.jacobian, ws.fk, ws.jacobian):
        with pytest.raises(InputError, match=match):
            call(q)
    batch = np.zeros((3, q.size))
    batch[1] = q
    for call in (dev.fk, dev.jacobian):
        with pytest.raises(InputError, match=match):
            call(batch)
    for bad in (np.zeros((2, 2, 8)), np.float64(1.0), [[1, 2], [3]]):
        with pytest.raises(InputError):
            dev.fk(bad)


def test_checked_fk_is_unchanged():
    """The checks do not change a valid answer (independent ETS frames as the oracle). Their cost is measured by
    benchmarks/kinematics.py, not asserted here."""
    dev = load_device("arcadis-varic")
    ws = dev.workspace()
    qs = random_configuration(dev, 1, n=50)
    ref = ets_frames(qs, dev.params)["source"]
    assert np.allclose(dev.fk(qs), ref, atol=1e-9)
    assert np.allclose(np.array([ws.fk(q).copy() for q in qs]), ref, atol=1e-9)
