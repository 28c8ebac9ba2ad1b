"""Tracking: timestamped marker frames from a tracker, rigid bodies fitted to them, the paper's source frame
from the housing markers, and the C-arm's joint readings (cart pose -> base joints; source pose -> arm joints by
IK). A body seen by too few markers is reported missing, never guessed.

Frames: tracker (the room), cart and source (the C-arm's kinematic frames), housing (the paper's marker frame on
the source housing). Lengths mm, angles rad, times s. OpenIGTLink (pyigtl, optional): :mod:`carmnav.tracking.igtl`
(carmnav as the server) and :mod:`carmnav.tracking.igtl_source` (carmnav as a client of PLUS or Slicer).
"""

from carmnav.tracking._bodies import BodyPose, RigidBody, fit_body, source_frame_from_markers
from carmnav.tracking._carm import CarmBodies, CarmReading, default_carm_bodies, read_carm, tracker_from_cart_of
from carmnav.tracking._sim import SimulatedTracker
from carmnav.tracking._tracker import Tracker, TrackerFrame

__all__ = [
    "BodyPose",
    "CarmBodies",
    "CarmReading",
    "RigidBody",
    "SimulatedTracker",
    "Tracker",
    "TrackerFrame",
    "default_carm_bodies",
    "fit_body",
    "read_carm",
    "source_frame_from_markers",
    "tracker_from_cart_of",
]
