"""Geometry: a bright voxel lands on the pixel the Projector predicts; left/right and up/down come out as the
frames say."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at, oblique_affine

from carmnav.ct import Volume
from carmnav.drr import render
from carmnav.geometry import Projector, from_euler, make_transform


def _bright_voxel_volume(index=(27, 12, 30), shape=(41, 37, 45)):
    hu = np.full(shape, -1000.0, np.float32)
    hu[index] = 3000.0
    vol = Volume(hu, oblique_affine(shape, (1.0, 1.25, 0.8)))
    return vol, vol.ct_from_voxel @ np.r_[np.array(index, float), 1.0]


@pytest.mark.parametrize("method", ["fast", "exact", "joseph"])
def test_bright_voxel_projects_where_projector_predicts(method):
    vol, p_ct = _bright_voxel_volume()
    tracker_from_ct = from_euler("xyz", [0.4, -0.3, 0.2], [30.0, -50.0, 12.0])
    p_tracker = (tracker_from_ct @ np.r_[p_ct[:3], 1.0])[:3]
    for direction, roll in (([0.3, -0.6, 0.75], 0.4), ([-1.0, 0.2, 0.1], -1.2)):
        # Aim 7 mm beside the voxel so that it does not sit on the principal point.
        proj = look_at(p_tracker + [7.0, -4.0, 3.0], direction, 500.0, sdd_mm=1000.0, size=(61, 67), spacing=0.5,
                       roll_rad=roll)
        img = render(vol, tracker_from_ct, proj, method=method)
        (u_pred, v_pred), = proj.project(p_tracker)
        v, u = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
        w = img / img.sum()
        centroid = np.array([(w * u).sum(), (w * v).sum()])
        assert abs(u_pred - (proj.cols - 1) / 2) > 3 and abs(v_pred - (proj.rows - 1) / 2) > 3
        np.testing.assert_allclose(centroid, [u_pred, v_pred], atol=0.15)
        assert img[round(v_pred), round(u_pred)] > 0.5 * img.max()  # the predicted pixel is in the footprint


def test_left_right_and_up_down_in_an_anterior_view():
    """Source anterior of the patient, beam to posterior; image columns towards the patient's left (RAS -x),
    rows towards inferior (-z): the view Plastimatch gives with ``-n "0 -1 0" --vup "0 0 1"`` (row 0 superior,
    the patient's left at high columns). A block on the patient's left must appear at high columns, a block
    towards the head at low rows."""
    shape = (60, 40, 70)
    hu = np.full(shape, 0.0, np.float32)
    aff = np.diag([1.0, 1.0, 1.0, 1.0])
    aff[:3, 3] = -(np.array(shape) - 1) / 2.0  # RAS, centred on the origin
    left = hu.copy()
    left[5:20, 10:30, 30:40] = 2000.0  # x = -25..-10 mm: the patient's LEFT (RAS +x is right)
    head = hu.copy()
    head[25:35, 10:30, 55:68] = 2000.0  # z = +20..+33 mm: superior
    x_s, y_s, z_s = [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]
    rot = np.array([x_s, y_s, z_s]).T
    proj = Projector(1000.0, (80, 80), (1.5, 1.5), tracker_from_source=make_transform(rot, [0.0, 600.0, 0.0]))
    base = render(Volume(hu, aff), np.eye(4), proj)
    img_left = render(Volume(left, aff), np.eye(4), proj) - base
    img_head = render(Volume(head, aff), np.eye(4), proj) - base
    cols = img_left.sum(axis=0)
    rows = img_head.sum(axis=1)
    assert np.argmax(cols) > 55  # high columns
    assert cols[:40].max() < 1e-3 * cols.max()
    assert np.argmax(rows) < 25  # low rows (top of the image)
    assert rows[40:].max() < 1e-3 * rows.max()


def test_documented_default_rolls():
    """docs/drr.md: PA (beam +y) with roll 0 is head-up, patient's right at high columns; AP (beam -y) with roll 0
    is head-down, and roll 180 gives the head-up, patient's-left-at-high-columns view of the test above."""
    from carmnav.geometry import SourcePose, transform_from_source_pose

    def frame(a, b, g, roll):
        t = transform_from_source_pose(SourcePose(0.0, 0.0, 0.0, *np.radians([a, b, g]), roll=np.radians(roll)))
        return t[:3, :3]

    np.testing.assert_allclose(frame(90, 0, 90, 0), np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).T, atol=1e-12)
    np.testing.assert_allclose(frame(90, 180, 90, 0), np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T, atol=1e-12)
    np.testing.assert_allclose(frame(90, 180, 90, 180), np.array([[-1, 0, 0], [0, 0, -1], [0, -1, 0]]).T,
                               atol=1e-12)
