"""The paper's source pose [x, y, z, alpha, beta, gamma] (+ roll) and tracker_from_source."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carmnav.errors import GeometryError
from carmnav.geometry import (
    SourcePose,
    beam_frame,
    check_rigid,
    from_axis_angle,
    from_rotvec,
    rotation_angle,
    source_pose_from_transform,
    transform_from_source_pose,
)

SETTINGS = settings(max_examples=80, deadline=None, derandomize=True, database=None)

unit3 = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 1e-3)
    .map(lambda v: v / np.linalg.norm(v))
)
# Include the two vertical beams, where the zero-roll frame needs care.
direction = st.one_of(unit3, st.sampled_from([np.array([0.0, 0, 1]), np.array([0.0, 0, -1]),
                                              np.array([1.0, 0, 0]), np.array([0.0, 1, 0])]))
roll = st.floats(-np.pi + 1e-9, np.pi, allow_nan=False)
coord = st.floats(-2000, 2000, allow_nan=False)


def _pose_from_direction(d, r, x=0.0, y=0.0, z=0.0):
    a, b, g = np.arccos(np.clip(d, -1, 1))
    return SourcePose(x, y, z, a, b, g, r)


@SETTINGS
@given(direction, roll, coord, coord, coord)
def test_pose_to_transform_to_pose(d, r, x, y, z):
    pose = _pose_from_direction(d, r, x, y, z)
    t = transform_from_source_pose(pose)
    check_rigid(t)
    np.testing.assert_allclose(t[:3, 2], d, atol=1e-9)  # +z of the source is the beam
    np.testing.assert_allclose(t[:3, 3], [x, y, z])
    back = source_pose_from_transform(t)
    np.testing.assert_allclose(back.position, [x, y, z])
    np.testing.assert_allclose(back.direction, d, atol=1e-9)
    np.testing.assert_allclose(np.cos(back.alpha) ** 2 + np.cos(back.beta) ** 2 + np.cos(back.gamma) ** 2, 1,
                               atol=1e-12)
    # Roll compared on the circle.
    assert abs(np.angle(np.exp(1j * (back.roll - r)))) < 1e-7


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_transform_to_pose_to_transform(seed):
    rng = np.random.default_rng(seed)
    t = from_rotvec(rng.normal(size=3) * 2, rng.normal(size=3) * 500)
    t2 = transform_from_source_pose(source_pose_from_transform(t))
    np.testing.assert_allclose(t2, t, atol=1e-9)


@SETTINGS
@given(unit3)
def test_zero_roll_frame_is_the_smallest_rotation(d):
    # Independent construction: rotate about z x d by the angle between z and d.
    z = np.array([0.0, 0, 1])
    r0 = beam_frame(d)
    axis = np.cross(z, d)
    if np.linalg.norm(axis) < 1e-6:
        return
    expected = from_axis_angle(axis, np.arccos(np.clip(d @ z, -1, 1)))[:3, :3]
    np.testing.assert_allclose(r0, expected, atol=1e-7)
    assert rotation_angle(np.pad(r0, (0, 1))) == pytest.approx(np.arccos(d[2]), abs=1e-7)


@SETTINGS
@given(unit3, roll)
def test_roll_turns_about_the_beam_right_handed(d, r):
    r0 = beam_frame(d)
    rr = beam_frame(d, r)
    # rr = R_about_beam(r) @ r0 (active rotation about the beam in the tracker frame).
    np.testing.assert_allclose(rr, from_axis_angle(d, r)[:3, :3] @ r0, atol=1e-9)


def test_documented_vertical_beams():
    up = beam_frame([0, 0, 1])
    np.testing.assert_allclose(up, np.eye(3), atol=1e-15)
    down = beam_frame([0, 0, -1])
    np.testing.assert_allclose(down, np.diag([1.0, -1.0, -1.0]))
    # Roll of +90 deg on the up beam: image columns (+x) turn onto tracker +y.
    np.testing.assert_allclose(beam_frame([0, 0, 1], np.pi / 2)[:, 0], [0, 1, 0], atol=1e-15)


def test_direction_angles_of_known_beams():
    # Beam along +x: alpha = 0, beta = gamma = 90 deg. Beam straight down: gamma = 180 deg.
    p = source_pose_from_transform(transform_from_source_pose(SourcePose(1, 2, 3, 0, np.pi / 2, np.pi / 2)))
    np.testing.assert_allclose([p.alpha, p.beta, p.gamma], [0, np.pi / 2, np.pi / 2], atol=1e-12)
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    p = source_pose_from_transform(t)
    np.testing.assert_allclose([p.alpha, p.beta, p.gamma, p.roll], [np.pi / 2, np.pi / 2, np.pi, 0], atol=1e-12)
    d = p.to_dict_deg()
    assert d["gamma_deg"] == pytest.approx(180.0) and d["roll_deg"] == pytest.approx(0.0)
    assert set(d) == {"x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg", "roll_deg"}


def test_near_vertical_down_beam_is_continuous():
    # Poses just off the straight-down beam still round-trip.
    for eps in (1e-13, 1e-10, 1e-6):
        d = np.array([eps, 0.0, -1.0])
        d /= np.linalg.norm(d)
        t = transform_from_source_pose(_pose_from_direction(d, 0.3))
        check_rigid(t)
        np.testing.assert_allclose(t[:3, 2], d, atol=1e-9)
        np.testing.assert_allclose(transform_from_source_pose(source_pose_from_transform(t)), t, atol=1e-8)


@pytest.mark.parametrize(
    "pose",
    [
        SourcePose(0, 0, 0, 0.1, 0.1, 0.1),  # cosines do not have unit norm
        SourcePose(np.nan, 0, 0, np.pi / 2, np.pi / 2, 0),
        SourcePose(0, 0, 0, np.pi / 2, np.pi / 2, 0, roll=np.inf),
        SourcePose("a", 0, 0, np.pi / 2, np.pi / 2, 0),
    ],
)
def test_bad_pose_rejected(pose):
    with pytest.raises(GeometryError):
        transform_from_source_pose(pose)


@pytest.mark.parametrize("bad", [np.full((4, 4), np.nan), np.diag([1.0, 1, -1, 1]), np.eye(3), np.zeros((4, 4))])
def test_bad_transform_rejected(bad):
    with pytest.raises(GeometryError):
        source_pose_from_transform(bad)


def test_zero_beam_direction_rejected():
    with pytest.raises(GeometryError, match="zero"):
        beam_frame([0, 0, 0])
