"""Inverse kinematics: round trips, completeness of the closed form (against a brute-force scan of the scalar
equation with an independent chain), degenerate configurations, limits always respected, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carmnav.errors import GeometryError, InputError
from carmnav.kinematics import (
    JOINT_NAMES,
    REACH_TOL_MM,
    REACH_TOL_RAD,
    ets_frames,
    ik_beam,
    ik_pose,
    load_device,
    random_configuration,
)
from carmnav.kinematics import _kernels as K

DEVICES = ["arcadis-varic", "generic-isocentric"]


def _beam_err(dev, q, p, b):
    t = ets_frames(q[None], dev.params)["source"][0]  # independent chain
    return np.linalg.norm(t[:3, 3] - p), np.arctan2(np.linalg.norm(np.cross(t[:3, 2], b)), t[:3, 2] @ b)


def _angle_close(a, b, tol=1e-6):
    d = a - b
    d[[2, 4, 6, 7]] = np.angle(np.exp(1j * d[[2, 4, 6, 7]]))
    return np.abs(d).max() < tol


@pytest.mark.parametrize("name", DEVICES)
def test_fixed_beam_round_trip(name):
    dev = load_device(name)
    qs = random_configuration(dev, 11, n=300)
    for q in qs:
        t = dev.fk(q)
        r = ik_beam(dev, t[:3, 3], t[:3, 2], base="fixed", current=q)
        assert r.reachable and dev.within_limits(r.q)
        assert any(_angle_close(s.q, q) for s in r.solutions), "the configuration itself is one branch"
        for s in r.solutions:
            ep, ea = _beam_err(dev, s.q, t[:3, 3], t[:3, 2])
            assert ep < 1e-6 and ea < 1e-7
            assert s.within_limits == bool(dev.within_limits(s.q))
        ep, ea = _beam_err(dev, r.q, t[:3, 3], t[:3, 2])
        assert ep < 1e-2 and ea < 1e-3


@pytest.mark.parametrize("name", DEVICES)
def test_fixed_pose_round_trip_and_residual(name):
    dev = load_device(name)
    for q in random_configuration(dev, 12, n=100):
        t = dev.fk(q)
        r = ik_pose(dev, t, base="fixed", current=q)
        assert r.reachable and _angle_close(r.q, q, 1e-6)
    # a pose whose roll the five joints cannot give: residual reported, q in limits, beam kept
    q = dev.home.copy()
    q[6], q[7] = 0.3, 0.2
    t = dev.fk(q)
    roll = np.eye(4)
    roll[:2, :2] = [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]]
    r = ik_pose(dev, t @ roll, base="fixed", current=q)
    assert not r.reachable and dev.within_limits(r.q) and r.residual_rad > 0.05


def _scan_roots(dev, p, b, qbase, n=40_000):
    """Count swivel angles solving the beam target by scanning an independent residual: for each swivel t and
    orbital branch, angular/orbital come from the beam, then the source error's component along the swivel
    frame's y axis (untouched by lift and horizontal) must vanish."""
    t = np.linspace(-np.pi, np.pi, n, endpoint=False)
    prm = dev.params
    th = qbase[2] + prm[10]
    c3, s3 = np.cos(th), np.sin(th)
    bc = np.array([c3 * b[0] + s3 * b[1], -s3 * b[0] + c3 * b[1], b[2]])
    count = 0
    for sigma in (1.0, -1.0):
        vx = np.cos(t) * bc[0] + np.sin(t) * bc[1]
        vy = -np.sin(t) * bc[0] + np.cos(t) * bc[1]
        c8 = sigma * np.sqrt(1 - vx**2)
        th8 = np.arctan2(vx, c8)
        th7 = np.arctan2(-vy * sigma, bc[2] * sigma)
        q = np.zeros((n, 8))
        q[:, :3] = qbase
        q[:, 4] = t - prm[12]
        q[:, 6] = th7 - prm[14]
        q[:, 7] = th8 - prm[15]
        fr = ets_frames(q, prm)
        err = p - fr["source"][:, :3, 3]
        ey = np.einsum("ni,ni->n", err, fr["swivel"][:, :3, 1])
        count += int(np.sum(np.sign(ey) != np.sign(np.roll(ey, 1))))
    return count


@pytest.mark.parametrize("a3", [0.0, 40.0])
def test_closed_form_finds_every_branch(a3):
    dev = load_device("arcadis-varic").with_params(a3_mm=a3)
    rng = np.random.default_rng(5)
    for _ in range(8):
        q = rng.uniform([-50, -50, -1, 0, -1.5, 0, -3, -1.4], [50, 50, 1, 450, 1.5, 200, 3, 1.4])
        t = dev.fk(q)
        wide = np.full(8, 1e9)
        qs, pe, ae = K.beam_ik_fixed(t[:3, 3], t[:3, 2], q[:3].copy(), dev.params, -wide, wide, 0.0, REACH_TOL_MM,
                                     REACH_TOL_RAD)
        assert len(qs) == _scan_roots(dev, t[:3, 3], t[:3, 2], q[:3])
        assert len(qs) >= 2


@pytest.mark.parametrize("name", DEVICES)
def test_lateral_view(name):
    dev = load_device(name)
    for ang in (np.pi / 2, -np.pi / 2):
        q = dev.home.copy()
        q[6] = ang
        q[7] = np.radians(20.0)
        q[4] = np.radians(5.0)
        t = dev.fk(q)
        r = ik_beam(dev, t[:3, 3], t[:3, 2], base="fixed", current=q)
        assert r.reachable and any(_angle_close(s.q, q) for s in r.solutions)
        rp = ik_pose(dev, t, base="fixed", current=q)
        assert rp.reachable


@pytest.mark.parametrize("name", DEVICES)
def test_orbital_ninety(name):
    """Beam parallel to the angular axis: angular follows from the position (non-isocentric) or is free."""
    dev = load_device(name)
    q = dev.home.copy()
    q[7] = np.pi / 2
    q[6] = np.radians(30.0)
    q[4] = np.radians(4.0)
    t = dev.fk(q)
    r = ik_beam(dev, t[:3, 3], t[:3, 2], base="fixed", current=q)
    assert r.reachable and dev.within_limits(r.q)
    for s in r.solutions:
        ep, ea = _beam_err(dev, s.q, t[:3, 3], t[:3, 2])
        assert ep < 1e-6 and ea < 1e-7
    if not dev.isocentric:
        assert any(_angle_close(s.q, q) for s in r.solutions)


@pytest.mark.parametrize("name", DEVICES)
def test_mobile_round_trip_inside_limits(name):
    dev = load_device(name)
    rng = np.random.default_rng(21)
    for _ in range(150):
        qt = random_configuration(dev, rng)
        cur = random_configuration(dev, rng)
        t = dev.fk(qt)
        r = ik_beam(dev, t[:3, 3], t[:3, 2], base="mobile", current=cur)
        assert r.reachable and dev.within_limits(r.q)
        ep, ea = _beam_err(dev, r.q, t[:3, 3], t[:3, 2])
        assert ep < 1e-6 and ea < 1e-8
        names = [m.joint for m in r.moves]
        assert names == sorted(names, key=JOINT_NAMES.index)  # base first, then chain order
        for m in r.moves:
            i = JOINT_NAMES.index(m.joint)
            assert m.start == pytest.approx(cur[i]) and m.end == pytest.approx(r.q[i])


def test_mobile_pose_and_clik():
    dev = load_device("arcadis-varic")
    rng = np.random.default_rng(4)
    for _ in range(30):
        qt = random_configuration(dev, rng)
        t = dev.fk(qt)
        r = ik_pose(dev, t, base="mobile", current=dev.home)
        assert r.reachable and dev.within_limits(r.q) and np.allclose(dev.fk(r.q), t, atol=1e-6)
        rc = ik_beam(dev, t[:3, 3], t[:3, 2], base="mobile", method="clik", current=dev.home)
        assert rc.method == "clik" and rc.reachable and dev.within_limits(rc.q)


def test_clik_from_current_converges_and_improves_h():
    """The paper's CLIK alone (seeded from the current configuration) reaches a nearby target; the gradient
    projection lowers the joint-limit cost h without leaving the target."""
    dev = load_device("generic-isocentric")
    cur = dev.home.copy()
    qt = cur.copy()
    qt[[0, 1, 3, 6, 7]] += [40.0, -30.0, 50.0, 0.2, 0.15]
    t = dev.fk(qt)
    r = ik_beam(dev, t[:3, 3], t[:3, 2], base="mobile", method="clik", seed="current", current=cur)
    assert r.reachable and dev.within_limits(r.q)
    mid, rng = (dev.lower + dev.upper) / 2, np.minimum(dev.upper - dev.lower, 1e6)

    def h(q):
        return np.sum(((q - mid) / rng) ** 2)

    assert h(r.q) <= h(qt) + 1e-9


def test_keep_out_zone_respected():
    dev = load_device("arcadis-varic")
    q = dev.home.copy()
    q[7] = 0.5
    t = dev.fk(q)
    box = [[-200.0, 200.0, -200.0, 200.0]]  # the current base position is forbidden
    r = ik_beam(dev, t[:3, 3], t[:3, 2], base="mobile", current=dev.home, keep_out=box)
    assert r.reachable
    x, y = r.q[:2]
    assert not (-200 < x < 200 and -200 < y < 200)


def test_unreachable_returns_closest_inside_limits():
    dev = load_device("arcadis-varic")
    p, b = np.array([4000.0, 4000.0, 3000.0]), np.array([0.0, 0.0, 1.0])
    for base in ("fixed", "mobile"):
        r = ik_beam(dev, p, b, base=base)
        assert not r.reachable and dev.within_limits(r.q) and r.residual_mm > 100
        # no random in-limit configuration is closer (independent check of "closest")
        qs = random_configuration(dev, 3, n=20000)
        if base == "fixed":
            qs[:, :3] = dev.home[:3]
        t = dev.fk(qs)
        cost = np.sum((t[:, :3, 3] - p) ** 2, 1) + 1e6 * np.sum((t[:, :3, 2] - b) ** 2, 1)
        tr = dev.fk(r.q)
        mine = np.sum((tr[:3, 3] - p) ** 2) + 1e6 * np.sum((tr[:3, 2] - b) ** 2)
        assert mine <= cost.min() * (1 + 1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3000, 3000), min_size=3, max_size=3),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
       st.sampled_from(["fixed", "mobile"]), st.sampled_from(DEVICES))
def test_property_every_q_inside_limits(p, b, base, name):
    dev = load_device(name)
    r = ik_beam(dev, p, b, base=base)
    assert dev.within_limits(r.q)
    bn = np.asarray(b) / np.linalg.norm(b)
    ep, ea = _beam_err(dev, r.q, np.asarray(p), bn)
    assert ep == pytest.approx(r.residual_mm, abs=1e-6) and ea == pytest.approx(r.residual_rad, abs=1e-6)
    if r.reachable:
        assert ep < 1e-5 and ea < 1e-6
    for s in r.solutions:
        assert s.within_limits == bool(dev.within_limits(s.q))


def test_bad_targets():
    dev = load_device("arcadis-varic")
    with pytest.raises(GeometryError, match="NaN"):
        ik_beam(dev, [np.nan, 0, 0], [0, 0, 1])
    with pytest.raises(GeometryError, match="zero"):
        ik_beam(dev, [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match="base must be"):
        ik_beam(dev, [0, 0, 0], [0, 0, 1], base="floating")
    with pytest.raises(InputError, match="outside the joint limits"):
        ik_beam(dev, [0, 0, 0], [0, 0, 1], current=np.full(8, 1e5))
    with pytest.raises(GeometryError):
        ik_pose(dev, np.diag([2.0, 1, 1, 1]))
    # a non-unit direction is normalised: the same answer as the unit one
    t = dev.fk(dev.home)
    r1 = ik_beam(dev, t[:3, 3], 5.0 * t[:3, 2])
    r2 = ik_beam(dev, t[:3, 3], t[:3, 2])
    assert r1.reachable and np.allclose(r1.q, r2.q)


def test_workspace_fast_path_matches_ik_beam():
    """Workspace.ik_beam_fixed returns the same best branch as the checked ik_beam, or None when it has none."""
    from carmnav.kinematics import ik_beam, load_device, random_configuration

    dev = load_device("arcadis-varic")
    ws = dev.workspace()
    rng = np.random.default_rng(11)
    qs = random_configuration(dev, rng, 60)
    for q in qs:
        t = dev.fk(q)
        cur = np.concatenate([q[:3], dev.home[3:]])
        p, b = t[:3, 3].copy(), t[:3, 2].copy()
        fast = ws.ik_beam_fixed(p, b, cur)
        ref = ik_beam(dev, p, b, base="fixed", current=cur)
        assert fast is not None and ref.reachable
        assert np.allclose(fast, ref.q, atol=1e-12)
    # a target out of reach: no branch inside the limits
    far = dev.fk(dev.home)
    assert ws.ik_beam_fixed(far[:3, 3] + [0, 0, 5000.0], far[:3, 2].copy(), dev.home.copy()) is None
