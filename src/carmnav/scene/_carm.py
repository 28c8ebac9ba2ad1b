"""The articulated C-arm model: one solid per link, each fixed in a frame of the kinematic chain.

Every part is in the local frame of a link of :meth:`carmnav.kinematics.Device.frames` (``base_from_<link>``), mm,
so posing the C-arm is posing its frames by forward kinematics, and the geometry never changes. The tube and
detector housings are the planner's clearance model (a sphere of ``tube_radius_mm`` about the focal spot, a box
``detector_depth_mm`` deep behind the detector), so what the scene shows is what the planner checks.
"""

from __future__ import annotations

import numpy as np

from carmnav.scene import _shapes as S

__all__ = ["carm_parts", "CARM_COLORS"]

CARM_COLORS = {
    "cart": (120, 130, 145), "column": (165, 170, 180), "carriage": (140, 150, 165), "arm": (190, 195, 205),
    "holder": (150, 155, 170), "c": (225, 228, 235), "tube": (90, 110, 160), "detector": (70, 80, 95),
}
"""RGB (0-255) of each C-arm part."""


def carm_parts(device, projector=None, tube_radius_mm: float = 120.0, detector_depth_mm: float = 100.0
               ) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """The C-arm solids of ``device`` as ``(part, link frame, vertices_mm (V, 3), faces (F, 3))``.

    device : :class:`carmnav.kinematics.Device` (link lengths a1..a4, column offset, limits, SDD).
    projector : the imager (detector extent); default ``device.projector(np.eye(4))``.
    Links: cart (on the floor, frame "cart"), column (frame "column", the swivel axis at lift 0), carriage (frame
    "swivel", rides the lift and turns with the swivel), arm (frame "horizontal", to the C holder), holder (frame
    "angular"), the C (frame "orbital": an arc through the source and detector closed on the column side), the
    tube housing (frame "source") and the detector housing (frame "source", behind the detector plane).
    """
    proj = projector if projector is not None else device.projector(np.eye(4))
    a1, a3, a4, sdd = device.a1_mm, device.a3_mm, device.a4_mm, device.sdd_mm
    cx, cy, cz = device.column_offset_mm
    lift_max = float(device.upper[3])
    parts = []
    # cart: a low box around the base origin, reaching up to below the column top
    parts.append(("cart", "cart", *S.box([-450.0, -320.0, 80.0], [max(cx, 0.0) + 150.0, 320.0, 0.75 * cz])))
    # column: the tower the lift climbs, from the cart top to above the highest arm position
    parts.append(("column", "column", *S.box([-110.0, -110.0, -0.3 * cz], [110.0, 110.0, lift_max + 150.0])))
    parts.append(("carriage", "swivel", *S.box([-150.0, -150.0, -120.0], [150.0, 150.0, 120.0])))
    # the C: arc about the beam centre through source and detector, closed on the -x (column) side
    r_c = sdd / 2.0 + 60.0
    centre_o = np.array([a3, 0.0, -a4 + sdd / 2.0])  # orbital frame
    x_back = a3 - r_c  # the C's back (closed side) in the orbital frame, at orbital = 0
    arm_end = a1 + x_back  # horizontal frame x of the holder
    parts.append(("arm", "horizontal", *S.box([-150.0, -70.0, -70.0], [max(arm_end, -140.0), 70.0, 70.0])))
    parts.append(("holder", "angular", *S.box([x_back - 60.0, -90.0, -90.0 + min(0.0, centre_o[2])],
                                               [x_back + 60.0, 90.0, 90.0 + max(0.0, centre_o[2])])))
    parts.append(("c", "orbital", *S.tube_arc(centre_o, r_c, np.pi / 2 + 0.12, 3 * np.pi / 2 - 0.12, 45.0, 60.0)))
    parts.append(("tube", "source", *S.capsule([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], tube_radius_mm, n=20, n_lat=8)))
    x0, x1, y0, y1 = proj.detector_extent_mm
    parts.append(("detector", "source", *S.box([x0 - 20.0, y0 - 20.0, sdd], [x1 + 20.0, y1 + 20.0,
                                                                            sdd + detector_depth_mm])))
    return parts
