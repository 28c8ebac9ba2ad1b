"""Kinematics of the mobile C-arm as a mobile manipulator (8 joints: base x, y, yaw; lift, swivel, horizontal,
angular, orbital) with the X-ray source as the end effector.

Model/data split as in Pinocchio: a :class:`Device` (loaded with :func:`load_device`) never changes; per-thread
buffers live in ``device.workspace()``. Lengths in mm, angles in rad; transforms ``base_from_<frame>``.
The chain, its frames and the IK derivations: docs/kinematics.md.
"""

from carmnav.kinematics._calibration import (
    DEFAULT_PARAMETERS,
    PARAMETER_INDEX,
    CalibrationResult,
    Ellipse,
    OrbitalFit,
    fit_circle,
    fit_ellipse,
    fit_orbital_sweep,
    fit_plane,
    identify_parameters,
)
from carmnav.kinematics._chain import FRAME_NAMES, ets, ets_frames, fk_numpy, jacobian_numpy
from carmnav.kinematics._ik import IKResult, Move, Solution, ik_beam, ik_pose
from carmnav.kinematics._joint_files import (
    IKTarget,
    ik_result_to_dict,
    joints_from_dict,
    joints_to_dict,
    parse_joints,
    read_ik_target,
    read_joints,
    write_joints,
)
from carmnav.kinematics._profile import (
    IS_ANGLE,
    JOINT_KEYS,
    JOINT_NAMES,
    JOINT_UNITS,
    Device,
    DeviceError,
    Workspace,
    device_from_dict,
    joints_from_user,
    joints_to_user,
    list_devices,
    load_device,
    random_configuration,
)
from carmnav.kinematics._tolerances import CURRENT_TOL, LIMIT_TOL, REACH_TOL_MM, REACH_TOL_RAD
from carmnav.kinematics._workspace import WorkspaceReport, home_isocentre, sample_beam_targets, workspace_ratio

__all__ = [
    "CURRENT_TOL",
    "DEFAULT_PARAMETERS",
    "FRAME_NAMES",
    "IS_ANGLE",
    "JOINT_KEYS",
    "JOINT_NAMES",
    "JOINT_UNITS",
    "LIMIT_TOL",
    "PARAMETER_INDEX",
    "REACH_TOL_MM",
    "REACH_TOL_RAD",
    "CalibrationResult",
    "Device",
    "DeviceError",
    "Ellipse",
    "IKResult",
    "IKTarget",
    "Move",
    "OrbitalFit",
    "Solution",
    "Workspace",
    "WorkspaceReport",
    "device_from_dict",
    "ets",
    "ets_frames",
    "fit_circle",
    "fit_ellipse",
    "fit_orbital_sweep",
    "fit_plane",
    "fk_numpy",
    "home_isocentre",
    "identify_parameters",
    "ik_beam",
    "ik_pose",
    "ik_result_to_dict",
    "parse_joints",
    "jacobian_numpy",
    "joints_from_dict",
    "joints_from_user",
    "joints_to_dict",
    "joints_to_user",
    "list_devices",
    "load_device",
    "random_configuration",
    "read_ik_target",
    "read_joints",
    "sample_beam_targets",
    "workspace_ratio",
    "write_joints",
]
