"""Frames, rigid transforms, point-set fitting, the paper's source pose, the imager's projection and the X-ray
cone.

Transforms are 4x4 float64 arrays named ``a_from_b`` (``p_a = a_from_b @ p_b``); lengths in mm, angles in rad.
"""

from carmnav.geometry._cone import XRayCone
from carmnav.geometry._fit import fit_rigid, fit_similarity
from carmnav.geometry._projector import MAX_DETECTOR_PIXELS, Projector
from carmnav.geometry._source_pose import (
    SourcePose,
    beam_frame,
    beam_frames,
    source_pose_from_transform,
    transform_from_source_pose,
)
from carmnav.geometry._transforms import (
    apply,
    apply_direction,
    check_rigid,
    from_axis_angle,
    from_euler,
    from_rotvec,
    interpolate,
    invert,
    make_transform,
    rotation_angle,
    translation,
)

__all__ = [
    "MAX_DETECTOR_PIXELS",
    "Projector",
    "SourcePose",
    "XRayCone",
    "apply",
    "apply_direction",
    "beam_frame",
    "beam_frames",
    "check_rigid",
    "fit_rigid",
    "fit_similarity",
    "from_axis_angle",
    "from_euler",
    "from_rotvec",
    "interpolate",
    "invert",
    "make_transform",
    "rotation_angle",
    "source_pose_from_transform",
    "transform_from_source_pose",
    "translation",
]
