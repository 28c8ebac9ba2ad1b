"""Joint configuration and IK target files: re-exported from :mod:`carmnav.kinematics._joint_files`, which
reads and writes them with the kinematics' one representation of the joint vector (names, keys, mm / deg
conversion in :mod:`carmnav.kinematics._profile`). Kept so that ``carmnav.io._joints`` imports keep working.
"""

from carmnav.kinematics._joint_files import (
    KEYS,
    IKTarget,
    ik_result_to_dict,
    joints_from_dict,
    joints_to_dict,
    read_ik_target,
    read_joints,
    write_joints,
)

__all__ = ["IKTarget", "joints_from_dict", "joints_to_dict", "read_joints", "write_joints", "read_ik_target",
           "ik_result_to_dict", "KEYS"]
