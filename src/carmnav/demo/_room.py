"""The demo's operating room: where the subject (the phantom or a user's CT) lies, the table, the surgeon's hands
and the imager, in the tracker frame (mm, +z up, origin on the floor under the table centre).

The patient lies prone (back up) along tracker +x (head towards +x) on a table whose top is at z = 900 mm. So
CT posterior (-y) points up (+z), CT superior (+z) along +x, and, by right-handedness, the patient's right (CT +x)
towards tracker -y. The tube is under the table: an AP view's beam goes up, anterior to posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.geometry import Projector, make_transform

__all__ = ["Room", "default_room", "table_point_ct", "TABLE_TOP_Z_MM"]

TABLE_TOP_Z_MM = 900.0


@dataclass(frozen=True)
class Room:
    """tracker_from_ct : the true pose of the phantom; table_min_mm / table_max_mm : the table box;
    imager : the detector model (its pose is set per shot)."""

    tracker_from_ct: np.ndarray
    table_min_mm: np.ndarray
    table_max_mm: np.ndarray
    imager: Projector


def table_point_ct(subject) -> np.ndarray:
    """(3,) the CT point (mm) the room puts on the table top over the table's centre: the subject's most
    anterior skin, at the body's LR centre and the SI position to image.

    A :class:`carmnav.demo._subject.CtSubject` gives it from its skin (``table_point_ct``); the phantom's block is
    centred on the CT origin with its anterior face at y = body_size_mm[1] / 2 exactly (the analytic surface its
    skin mesh samples), so the phantom's is (0, body_size_mm[1] / 2, 0)."""
    p = getattr(subject, "table_point_ct", None)
    if p is not None:
        return np.asarray(p, dtype=float)
    return np.array([0.0, subject.config.body_size_mm[1] / 2, 0.0])


def default_room(phantom, sdd_mm: float = 1000.0, detector_px: int = 256, pixel_mm: float = 1.2) -> Room:
    """The room for ``phantom`` (a :class:`carmnav.phantom.Phantom` or a CT subject): its anterior skin rests on
    the table top, :func:`table_point_ct` over the table's centre."""
    # columns: where CT +x (right), +y (anterior), +z (superior) point in the tracker
    rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    tracker_from_ct = make_transform(rot, np.array([0.0, 0.0, TABLE_TOP_Z_MM]) - rot @ table_point_ct(phantom))
    return Room(
        tracker_from_ct=tracker_from_ct,
        table_min_mm=np.array([-1000.0, -250.0, TABLE_TOP_Z_MM - 30.0]),
        table_max_mm=np.array([1000.0, 250.0, TABLE_TOP_Z_MM]),
        imager=Projector(sdd_mm, (detector_px, detector_px), (pixel_mm, pixel_mm)),
    )


def demo_base_pose() -> np.ndarray:
    """``tracker_from_base`` of the demo C-arm: its base frame 0 on the floor 1611 mm from the table's long axis
    on the -y side, turned +90 deg so the arm reaches across the table (the Arcadis Varic home pose then puts the
    source under the table centre)."""
    from carmnav.geometry import from_euler

    return from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])
