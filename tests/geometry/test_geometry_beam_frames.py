"""One beam-frame formula: the vectorised beam frames (used by the planner's candidate batches) against the scalar
``beam_frame`` over random poses, including beams at and next to straight up and straight down."""

from __future__ import annotations

import numpy as np
import pytest

from carmnav.errors import GeometryError
from carmnav.geometry import beam_frame, beam_frames


def _beams(rng):
    b = rng.normal(size=(400, 3))
    near = []
    for eps in (1e-3, 1e-5, 1e-7, 1e-9, 1e-12):  # just off straight down and straight up
        for sign in (-1.0, 1.0):
            for az in (0.0, 1.0, 2.5, -2.0):
                near.append([eps * np.cos(az), eps * np.sin(az), sign])
    exact = [[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, -3.0]]
    return np.concatenate([b, near, exact])


def test_vectorised_matches_scalar_on_random_and_near_vertical_beams():
    rng = np.random.default_rng(7)
    b = _beams(rng)
    roll = rng.uniform(-np.pi, np.pi, len(b))
    frames = beam_frames(b, roll)
    for k in range(len(b)):
        np.testing.assert_allclose(frames[k], beam_frame(b[k], roll[k]), atol=1e-15)


def test_frames_are_rotations_with_the_beam_as_z_even_next_to_straight_down():
    rng = np.random.default_rng(8)
    b = _beams(rng)
    unit = b / np.linalg.norm(b, axis=1, keepdims=True)
    frames = beam_frames(b, rng.uniform(-np.pi, np.pi, len(b)))
    eye = np.broadcast_to(np.eye(3), frames.shape)
    np.testing.assert_allclose(np.swapaxes(frames, 1, 2) @ frames, eye, atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-14)
    np.testing.assert_allclose(frames[:, :, 2], unit, atol=1e-15)


def test_vertical_beams_follow_the_documented_convention():
    up, down = beam_frames([[0, 0, 1.0], [0, 0, -1.0]], 0.0)
    np.testing.assert_array_equal(up, np.eye(3))
    np.testing.assert_array_equal(down, np.diag([1.0, -1.0, -1.0]))  # pi about tracker +x


def test_roll_turns_the_frame_about_the_beam():
    b = np.array([[0.3, -0.4, 0.5]])
    r0 = beam_frames(b, 0.0)[0]
    r1 = beam_frames(b, 0.4)[0]
    rel = r0.T @ r1
    np.testing.assert_allclose(rel, [[np.cos(0.4), -np.sin(0.4), 0], [np.sin(0.4), np.cos(0.4), 0], [0, 0, 1]],
                               atol=1e-15)


def test_bad_directions_are_refused():
    with pytest.raises(GeometryError, match="zero or not finite"):
        beam_frames([[0, 0, 1.0], [0, 0, 0]])
    with pytest.raises(GeometryError, match="zero or not finite"):
        beam_frames([[np.nan, 0, 1.0]])
    with pytest.raises(GeometryError, match=r"\(M, 3\)"):
        beam_frames([0, 0, 1.0])
