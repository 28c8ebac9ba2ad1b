"""Calibration: Fitzgibbon's ellipse fit, plane and circle fits, the orbital sweep, parameter identification."""

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.geometry import apply
from carmnav.kinematics import (
    fit_circle,
    fit_ellipse,
    fit_orbital_sweep,
    fit_plane,
    identify_parameters,
    load_device,
    random_configuration,
)


def _ellipse_points(a, b, angle, centre, t):
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return (r @ np.vstack([a * np.cos(t), b * np.sin(t)])).T + centre


def test_ellipse_exact_and_noisy():
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    e = fit_ellipse(_ellipse_points(300.0, 120.0, 0.4, [5.0, -7.0], t))
    assert np.allclose(e.centre, [5, -7], atol=1e-8)
    assert np.allclose(e.semi_axes, (300, 120), atol=1e-8) and e.angle == pytest.approx(0.4, abs=1e-10)
    rng = np.random.default_rng(0)
    # the paper's orbital sweep: axes 656.4 and 655.4 mm, marker noise 0.25 mm, a 135 deg arc
    t = rng.uniform(np.radians(-45), np.radians(90), 400)
    xy = _ellipse_points(656.4, 655.4, 1.0, [100.0, 200.0], t) + rng.normal(0, 0.25, (400, 2))
    e = fit_ellipse(xy)
    assert np.allclose(e.centre, [100, 200], atol=1.0)
    assert np.allclose(e.semi_axes, (656.4, 655.4), atol=1.0)
    assert 0.15 < e.rms < 0.35


def test_ellipse_bad_input():
    with pytest.raises(InputError, match="at least 6"):
        fit_ellipse(np.zeros((5, 2)))
    with pytest.raises(InputError, match="NaN"):
        fit_ellipse(np.full((8, 2), np.nan))
    with pytest.raises(InputError):
        fit_ellipse(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))


def test_plane_and_circle():
    rng = np.random.default_rng(1)
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    u = np.cross(n, [1, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    t = rng.uniform(0, 2, 300)
    c = np.array([10.0, 20.0, 30.0])
    p = c + 250.0 * (np.outer(np.cos(t), u) + np.outer(np.sin(t), v)) + rng.normal(0, 0.1, (300, 3))
    cen, nn, rms = fit_plane(p)
    assert abs(abs(nn @ n) - 1) < 1e-5 and rms < 0.15
    cen, nn, r, rms = fit_circle(p)
    assert np.allclose(cen, c, atol=0.2) and r == pytest.approx(250.0, abs=0.1) and rms < 0.2


def test_orbital_sweep_from_the_chain():
    """A marker on the C during an orbital sweep traces a circle about the orbital axis: its fitted centre lies
    on that axis and its radius is the marker's distance from it."""
    dev = load_device("arcadis-varic")
    q = np.tile(dev.home, (60, 1))
    q[:, 7] = np.linspace(dev.lower[7], dev.upper[7], 60)
    q[:, 6] = 0.3
    marker_orbital = np.array([0.0, 40.0, -656.0])  # in the orbital frame
    fr = [dev.frames(qi)["orbital"] for qi in q]
    pts = np.array([apply(f, marker_orbital) for f in fr])
    pts += np.random.default_rng(2).normal(0, 0.1, pts.shape)
    fit = fit_orbital_sweep(pts)
    axis = fr[0][:3, 1]
    origin = fr[0][:3, 3]
    assert abs(abs(fit.normal @ axis) - 1) < 1e-3
    off = fit.centre - origin
    assert np.linalg.norm(off - (off @ axis) * axis) < 0.5
    assert off @ axis == pytest.approx(40.0, abs=0.5)
    assert fit.radius_mm == pytest.approx(656.0, abs=0.5)


def test_identification_recovers_perturbed_parameters():
    nominal = load_device("arcadis-varic")
    truth = nominal.with_params(a1_mm=1163.2, a2_mm=99.1, a3_mm=4.0, a4_mm=603.5,
                                zeros=np.array([0, 0, 0, 0, 0, 0, 0.012, -0.021]))
    rng = np.random.default_rng(3)
    q = random_configuration(nominal, rng, n=60)
    q[:, :3] = 0.0
    tracker_from_base = np.eye(4)
    tracker_from_base[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    tracker_from_base[:3, 3] = [500.0, -300.0, 100.0]
    meas = tracker_from_base @ truth.fk(q)
    meas[:, :3, 3] += rng.normal(0, 0.05, (60, 3))
    res = identify_parameters(nominal, q, meas)
    est = res.estimates
    assert est["a1_mm"] == pytest.approx(1163.2, abs=0.1)
    assert est["a2_mm"] == pytest.approx(99.1, abs=0.1)
    assert est["a3_mm"] == pytest.approx(4.0, abs=0.1)
    assert est["a4_mm"] == pytest.approx(603.5, abs=0.1)
    assert est["zero_angular"] == pytest.approx(0.012, abs=2e-4)
    assert est["zero_orbital"] == pytest.approx(-0.021, abs=2e-4)
    assert np.allclose(res.tracker_from_base, tracker_from_base, atol=0.2)
    assert res.rms_mm < 0.15 and res.residuals_mm.shape == (60,)
    # the identified device predicts the measurements; the nominal one does not
    pred = res.tracker_from_base @ res.device.fk(q)
    assert np.abs(pred[:, :3, 3] - meas[:, :3, 3]).max() < 0.3
    assert np.abs(tracker_from_base @ nominal.fk(q) - meas)[:, :3, 3].max() > 3.0
    assert all(v < 0.1 for v in res.std.values())
    with pytest.raises(InputError, match="unknown calibration parameters"):
        identify_parameters(nominal, q, meas, parameters=("elbow",))
    with pytest.raises(InputError, match="too few"):
        identify_parameters(nominal, q[:1], meas[:1])
