"""Kinematics of the mobile C-arm as a mobile manipulator (8 joints: base x, y, yaw; lift, swivel, horizontal,
angular, orbital) with the X-ray source as the end effector.

Model/data split as in Pinocchio: a :class:`Device` (loaded with :func:`load_device`) never changes; per-thread
buffers live in ``device.workspace()``. Lengths in mm, angles in rad; transforms ``base_from_<frame>``.
The chain, its frames and the IK derivations: docs/kinematics.md.
"""

from carmnav.kinematics._chain import FRAME_NAMES, ets, ets_frames, fk_numpy, jacobian_numpy
from carmnav.kinematics._ik import REACH_TOL_MM, REACH_TOL_RAD, IKResult, Move, Solution, ik_beam, ik_pose
from carmnav.kinematics._profile import (
    IS_ANGLE,
    JOINT_KEYS,
    JOINT_NAMES,
    Device,
    DeviceError,
    Workspace,
    device_from_dict,
    list_devices,
    load_device,
    random_configuration,
)

__all__ = [
    "FRAME_NAMES",
    "IS_ANGLE",
    "JOINT_KEYS",
    "JOINT_NAMES",
    "REACH_TOL_MM",
    "REACH_TOL_RAD",
    "Device",
    "DeviceError",
    "IKResult",
    "Move",
    "Solution",
    "Workspace",
    "device_from_dict",
    "ets",
    "ets_frames",
    "fk_numpy",
    "ik_beam",
    "ik_pose",
    "jacobian_numpy",
    "list_devices",
    "load_device",
    "random_configuration",
]
