"""Tracking: rigid bodies, the paper's source frame, joint readings, the simulated tracker's fault model."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from carmnav.errors import GeometryError, InputError
from carmnav.geometry import apply, from_euler, invert, make_transform
from carmnav.kinematics import load_device, random_configuration
from carmnav.tracking import (
    RigidBody,
    SimulatedTracker,
    TrackerFrame,
    default_carm_bodies,
    fit_body,
    read_carm,
    source_frame_from_markers,
)

DEVICE = load_device("arcadis-varic")
T_BASE = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])


def _random_pose(rng):
    return make_transform(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.uniform(-500, 500, 3))


def test_source_frame_is_the_papers_construction():
    rng = np.random.default_rng(0)
    for _ in range(20):
        t = _random_pose(rng)
        d, c, e = rng.uniform(20, 200), rng.uniform(20, 200), rng.uniform(-100, 100)
        # S1, S2 on the frame's z axis either side of its origin, S3 along +x with a z part Gram-Schmidt removes
        s1, s2, s3 = apply(t, [[0, 0, -d], [0, 0, d], [c, 0, e]])
        assert np.allclose(source_frame_from_markers(s1, s2, s3), t, atol=1e-9)
    with pytest.raises(GeometryError, match="coincide"):
        source_frame_from_markers([0, 0, 0], [0, 0, 0], [1, 0, 0])
    with pytest.raises(GeometryError, match="on the line"):
        source_frame_from_markers([0, 0, 0], [0, 0, 1], [0, 0, 5])


def test_fit_body_recovers_pose_reports_residual_and_missing():
    rng = np.random.default_rng(1)
    body = RigidBody("b", ("A", "B", "C", "D", "E"), rng.uniform(-100, 100, (5, 3)))
    t = _random_pose(rng)
    p = apply(t, body.p_body)
    exact = fit_body(body, dict(zip(body.marker_ids, p, strict=True)), 1.5)
    assert not exact.missing and exact.timestamp_s == 1.5 and exact.n_markers == 5
    assert np.allclose(exact.tracker_from_body, t, atol=1e-9) and exact.rms_mm < 1e-9
    # Gaussian noise sigma per axis: the RMS residual of a 5-marker fit is below the 3D noise RMS sqrt(3) sigma
    sigma = 0.3
    rms = [fit_body(body, dict(zip(body.marker_ids, p + rng.normal(0, sigma, p.shape), strict=True)), 0).rms_mm
           for _ in range(200)]
    assert 0.3 * sigma < np.mean(rms) < np.sqrt(3) * sigma
    # two of five seen: missing, with the count, never a guessed pose
    two = fit_body(body, {"A": p[0], "B": p[1], "Z": [0, 0, 0]}, 2.0)
    assert two.missing and two.tracker_from_body is None and "2 of 5 markers" in two.reason
    # a NaN position counts as not seen
    assert fit_body(body, {"A": p[0], "B": p[1], "C": [np.nan] * 3}, 0).missing
    # a swapped pair of markers: a bad fit, reported missing with its residual
    swapped = dict(zip(body.marker_ids, p, strict=True))
    swapped["A"], swapped["B"] = p[1], p[0]
    bad = fit_body(body, swapped, 0)
    assert bad.missing and bad.rms_mm > body.max_rms_mm and "residual" in bad.reason


def test_rigid_body_refuses_bad_models():
    with pytest.raises(InputError, match="collinear"):
        RigidBody("b", ("A", "B", "C"), [[0, 0, 0], [1, 0, 0], [50, 0, 0]])
    with pytest.raises(InputError, match="unique"):
        RigidBody("b", ("A", "A", "C"), [[0, 0, 0], [100, 0, 0], [0, 100, 0]])


def test_readings_are_exact_without_noise_including_the_angular_turns():
    rng = np.random.default_rng(2)
    qs = random_configuration(DEVICE, rng, n=60)
    qs[:, 7] = np.clip(qs[:, 7], -0.7, 0.9)  # outside the simulated orbital occlusion
    qs[:10, 6] = rng.uniform(np.pi, DEVICE.upper[6], 10)  # angular beyond half a turn: a 2 pi twin exists
    for q in qs:
        sim = SimulatedTracker(DEVICE, T_BASE, q, noise_mm=0.0, latency_s=0.0)
        r = read_carm(sim.latest(1.0), DEVICE, T_BASE, previous_q=q + 0.01)
        assert r.complete, r.problems
        assert np.allclose(r.q, q, atol=1e-6), (r.q - q)
        assert np.allclose(r.tracker_from_source, T_BASE @ DEVICE.fk(q), atol=1e-6)


def test_readings_with_marker_noise_stay_sub_mm_and_sub_degree():
    rng = np.random.default_rng(3)
    errs = []
    for q in random_configuration(DEVICE, rng, n=40):
        q[7] = 0.2
        sim = SimulatedTracker(DEVICE, T_BASE, q, noise_mm=0.25, seed=int(rng.integers(1000)))
        r = read_carm(sim.latest(1.0), DEVICE, T_BASE, previous_q=q)
        assert r.complete, r.problems
        true_src = T_BASE @ DEVICE.fk(q)
        errs.append([np.linalg.norm(r.tracker_from_source[:3, 3] - true_src[:3, 3]),
                     np.degrees(np.arccos(np.clip(r.tracker_from_source[:3, 2] @ true_src[:3, 2], -1, 1))),
                     np.linalg.norm(r.q[:2] - q[:2]), np.degrees(abs(r.q[2] - q[2]))])
    e = np.median(errs, axis=0)
    assert e[0] < 1.0 and e[1] < 0.3 and e[2] < 1.0 and e[3] < 0.1, e


def test_simulated_tracker_latency_rate_and_determinism():
    q = DEVICE.home.copy()
    sim = SimulatedTracker(DEVICE, T_BASE, q, rate_hz=50.0, latency_s=0.04, seed=7)
    for now in np.linspace(0.05, 3.0, 37):
        f = sim.latest(now)
        assert now - 0.04 - 1 / 50 - 1e-9 < f.timestamp_s <= now - 0.04 + 1e-9
        assert np.isclose(f.timestamp_s, f.index / 50.0)
    a, b = sim.frame(12), sim.frame(12)
    assert all(np.array_equal(a.markers[k], b.markers[k]) for k in a.markers)
    assert sim.latest(0.01) is None  # nothing captured and delivered yet


def test_simulated_dropout_fraction_and_orbital_occlusion():
    sim = SimulatedTracker(DEVICE, T_BASE, DEVICE.home, dropout=0.2, dropout_burst=4, seed=3)
    lost = np.array([sim.dropped(k) for k in range(8000)])
    blocks = lost.reshape(-1, 4)
    assert np.all(blocks.all(axis=1) | ~blocks.any(axis=1))  # whole bursts are lost
    n = len(blocks)
    assert abs(blocks[:, 0].mean() - 0.2) < 4 * np.sqrt(0.2 * 0.8 / n)  # binomial, 4 sigma
    q = DEVICE.home.copy()
    q[7] = np.radians(70.0)  # inside the default occluded orbital range
    occ = SimulatedTracker(DEVICE, T_BASE, q)
    f = occ.latest(1.0)
    assert not any(k.startswith("S") for k in f.markers) and all(f"C{i}" in f.markers for i in range(1, 5))
    r = read_carm(f, DEVICE, T_BASE)
    assert not r.complete and r.tracker_from_source is None and any("source markers" in p for p in r.problems)
    assert np.all(np.isnan(r.q[3:])) and np.all(np.isfinite(r.q[:3]))


def test_a_wrong_base_pose_is_flagged():
    q = DEVICE.home.copy()
    sim = SimulatedTracker(DEVICE, T_BASE, q, noise_mm=0.0)
    lifted = T_BASE @ make_transform(None, [0, 0, 50.0])
    r = read_carm(sim.latest(1.0), DEVICE, lifted)
    assert not r.complete and any("off the floor" in p for p in r.problems)
    far = T_BASE @ make_transform(None, [-5000.0, 0, 0])  # the cart 5 m outside the base joints' range
    r = read_carm(sim.latest(1.0), DEVICE, far)
    assert not r.complete and any("outside the base joints' range" in p for p in r.problems)


def test_default_bodies_follow_the_papers_frame():
    b = default_carm_bodies()
    # the housing frame built from the model's own S1..S3 is the body frame itself
    assert np.allclose(source_frame_from_markers(*b.source.p_body[:3]), np.eye(4), atol=1e-12)
    assert np.allclose(invert(b.source_from_housing) @ b.source_from_housing, np.eye(4))


def test_tracker_frame_marker_array():
    f = TrackerFrame(0.0, 0, {"A": np.array([1.0, 2, 3])})
    arr = f.marker_array(["A", "B"])
    assert np.allclose(arr[0], [1, 2, 3]) and np.all(np.isnan(arr[1]))
