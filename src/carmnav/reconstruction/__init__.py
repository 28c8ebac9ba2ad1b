"""The appearance model: the patient's surface and skin markers from the gantry camera, metric, in the tracker
frame (mm). Camera simulation, SfM (pycolmap), a robust Sim3 onto the tracked camera centres, marker
triangulation and matching, dense points and mesh, and the surface-to-CT registration.

Heavy libraries (open3d, pycolmap, opencv) are imported inside the functions that need them.
"""

from carmnav.reconstruction._camera_sim import (
    TEXTURES,
    Capture,
    CaptureConfig,
    default_intrinsics,
    gantry_mount,
    render_view,
    simulate_capture,
)
from carmnav.reconstruction._dense import surface_distances, visible_coverage
from carmnav.reconstruction._evaluate import evaluate
from carmnav.reconstruction._intrinsics import (
    Intrinsics,
    intrinsics_from_dict,
    read_camera_poses,
    read_intrinsics,
    write_camera_poses,
    write_intrinsics,
)
from carmnav.reconstruction._markers import (
    Detection,
    MarkerMatch,
    detect_markers,
    distance_errors_from_first,
    match_markers,
    triangulate_markers,
)
from carmnav.reconstruction._reconstruct import (
    DRIFT_ANGLE_DEG,
    DRIFT_CENTRE_RMS_MM,
    MIN_IMAGES,
    AppearanceModel,
    drift_warning,
    load_images,
    reconstruct,
)
from carmnav.reconstruction._sfm import ReconstructionError, robust_similarity, similarity_from_poses
from carmnav.reconstruction._surface_ct import SurfaceRegistration, ct_fiducials, register_surface_to_ct

__all__ = [
    "DRIFT_ANGLE_DEG",
    "DRIFT_CENTRE_RMS_MM",
    "MIN_IMAGES",
    "TEXTURES",
    "AppearanceModel",
    "Detection",
    "MarkerMatch",
    "ReconstructionError",
    "SurfaceRegistration",
    "ct_fiducials",
    "detect_markers",
    "drift_warning",
    "distance_errors_from_first",
    "evaluate",
    "load_images",
    "match_markers",
    "reconstruct",
    "register_surface_to_ct",
    "robust_similarity",
    "similarity_from_poses",
    "surface_distances",
    "triangulate_markers",
    "visible_coverage",
    "Capture",
    "CaptureConfig",
    "Intrinsics",
    "default_intrinsics",
    "gantry_mount",
    "intrinsics_from_dict",
    "read_camera_poses",
    "read_intrinsics",
    "render_view",
    "simulate_capture",
    "write_camera_poses",
    "write_intrinsics",
]
