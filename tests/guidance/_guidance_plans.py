"""What the guidance tests share: the device, its base in the tracker frame, a target within reach, and a plan
dict as carmnav.planning.read_plan gives it for those joints."""

import numpy as np

from carmnav.geometry import from_euler
from carmnav.kinematics import joints_to_dict, load_device

DEVICE = load_device("arcadis-varic")
T_BASE = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])
Q_TARGET = DEVICE.home + np.array([250.0, -180.0, 0.15, 60.0, 0.08, 40.0, 0.25, 0.35])


def plan_for(q=Q_TARGET, device="arcadis-varic") -> dict:
    """A mobile-base plan whose joint targets are ``q`` (mm, rad) for ``device``, its source pose FK of ``q``."""
    return {"tracker_from_base": T_BASE, "tracker_from_source": T_BASE @ DEVICE.fk(q),
            "joints_mobile_base": {"device": device, "joints": joints_to_dict(q), "reachable": True},
            "joints_fixed_base": None}
