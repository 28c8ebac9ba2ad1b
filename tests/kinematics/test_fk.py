"""FK and Jacobian against an independent chain (generic product of elementary transforms) and finite
differences; batch against single calls; frames and the imager."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from carmnav.geometry import invert
from carmnav.kinematics import ets_frames, fk_numpy, jacobian_numpy, load_device, random_configuration

DEVICES = ["arcadis-varic", "generic-isocentric"]


def _perturbed(name):
    # non-zero a3, zeros and column offsets exercise every term
    d = load_device(name)
    return d.with_params(a3_mm=37.0, column_offset_mm=(310.0, -45.0, 980.0),
                         zeros=np.array([1.0, -2.0, 0.01, 3.0, -0.02, 4.0, 0.03, -0.04]))


@pytest.mark.parametrize("name", DEVICES)
def test_fk_matches_independent_chain(name):
    for dev in (load_device(name), _perturbed(name)):
        q = random_configuration(dev, 0, n=500)
        ref = ets_frames(q, dev.params)["source"]
        assert np.abs(dev.fk(q) - ref).max() < 1e-9
        assert np.abs(fk_numpy(q, dev.params) - ref).max() < 1e-9
        for i in range(20):
            assert np.abs(dev.fk(q[i]) - ref[i]).max() < 1e-9
        # wide joint values outside the limits too (the chain is defined everywhere)
        qw = np.random.default_rng(1).uniform(-10, 10, (200, 8)) * [300, 300, 1, 100, 1, 100, 1, 1]
        assert np.abs(dev.fk(qw) - ets_frames(qw, dev.params)["source"]).max() < 1e-9


def test_fk_by_hand_at_home():
    d = load_device("arcadis-varic")
    q = np.zeros(8)
    t = d.fk(q)
    cx, cy, cz = d.column_offset_mm
    # beam straight up, source a4 below the orbital origin, which is a2 above the arm end
    assert np.allclose(t[:3, :3], np.eye(3))
    assert np.allclose(t[:3, 3], [cx + d.a1_mm + d.a3_mm, cy, cz + d.a2_mm - d.a4_mm])
    # orbital +90 deg turns the beam onto the arm axis (+x)
    q[7] = np.pi / 2
    assert np.allclose(d.fk(q)[:3, 2], [1, 0, 0])
    # angular +90 deg (lateral): beam horizontal, perpendicular to the arm
    q[7], q[6] = 0.0, np.pi / 2
    assert np.allclose(d.fk(q)[:3, 2], [0, -1, 0])


@pytest.mark.parametrize("name", DEVICES)
def test_jacobian_matches_finite_differences(name):
    dev = _perturbed(name)
    q = random_configuration(dev, 2, n=50)
    jac = dev.jacobian(q)
    assert np.abs(jac - jacobian_numpy(q, dev.params)).max() < 1e-8
    h = 1e-6
    for i in range(10):
        fd = np.zeros((6, 8))
        for j in range(8):
            dq = np.zeros(8)
            dq[j] = h
            tp, tm = dev.fk(q[i] + dq), dev.fk(q[i] - dq)
            fd[:3, j] = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
            rel = tp[:3, :3] @ tm[:3, :3].T
            fd[3:, j] = Rotation.from_matrix(rel).as_rotvec() / (2 * h)
        assert np.abs(jac[i] - fd).max() < 1e-5 * max(1.0, np.abs(fd).max())
        assert np.abs(dev.jacobian(q[i]) - jac[i]).max() < 1e-12


def test_base_yaw_and_swivel_columns_differ():
    d = load_device("arcadis-varic")
    q = random_configuration(d, 5, n=100)
    j = d.jacobian(q)
    diff = np.linalg.norm(j[:, :, 2] - j[:, :, 4], axis=1)
    assert diff.min() > 100.0  # mm per rad: the column offset
    assert np.all(np.linalg.matrix_rank(j) == 6)


def test_frames_and_projector():
    d = load_device("arcadis-varic")
    q = random_configuration(d, 7)
    f = d.frames(q)
    assert {"base", "cart", "swivel", "angular", "orbital", "source", "detector"} <= set(f)
    assert np.allclose(f["source"], d.fk(q))
    det = invert(f["source"]) @ f["detector"]
    assert np.allclose(det[:3, 3], [0, 0, d.sdd_mm]) and np.allclose(det[:3, :3], np.eye(3))
    tb = np.eye(4)
    tb[:3, 3] = [10, 20, 30]
    pr = d.projector(q=q, tracker_from_base=tb)
    assert pr.sdd_mm == d.sdd_mm and pr.size_px == d.size_px
    iso = pr.source_position + 600.0 * pr.beam_direction
    assert np.allclose(pr.project(iso[None])[0], pr.principal_point_px)
    ws = d.workspace()
    assert np.allclose(ws.fk(q), d.fk(q)) and np.allclose(ws.jacobian(q), d.jacobian(q))


def test_bad_q():
    d = load_device("arcadis-varic")
    with pytest.raises(ValueError, match="8 values"):
        d.frames(np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        d.frames(np.full(8, np.nan))
