"""The simulated operating room and the paper's positioning experiment (issue 12, items 4 and 5).

- :func:`room_spec` / :func:`make_room` / :func:`room_from_spec`: the room (:class:`SimRoom`): the phantom on the
  table at its TRUE pose (nominal plus an optional offset), the C-arm from a device profile and where its base
  stands, the table and skin as collision bodies, the physical X-ray model.
- :func:`take_xray` (physics, at the TRUE joints and CT pose), :func:`floating_image` (the DRR the plan promised:
  REGISTERED CT pose, PLANNED source pose), :func:`image_cc` (their correlation coefficient on log images over the
  detector).
- :func:`manual_positioning` (setting 1, a seeded operator error model), :func:`guided_positioning` (settings 2
  and 3: tracker -> guidance -> simulated operator, joint order by :func:`carmnav.motion.plan_order`),
  :func:`check_executed_path` (an independent, finer swept collision check of the TRUE trajectory).
- :func:`acceptance_threshold`: the CC an image must reach, from exposures on the pose tolerance's boundary.
- :func:`cc_sensitivity` / :func:`fine_from_sensitivity`: what a pose error costs in CC at the plan, and the
  fine-alignment tolerances of guidance derived from it; :func:`error_chain` / :func:`summarise_budget`: a guided
  run's error budget (registration, IK model, accepted residual, tracker noise, motion after the reading).
- :func:`run_experiment`: the three settings N times each on :func:`carmnav.evaluation.run_cases`, statistics.

Lengths mm, angles rad, everything in the tracker frame. docs/experiment.md.
"""

from carmnav.sim._acceptance import (
    ACCEPT_BEAM_DEG,
    ACCEPT_QUANTILE,
    ACCEPT_SOURCE_MM,
    CALIBRATION_SEED,
    CALIBRATION_SHOTS,
    acceptance_threshold,
    boundary_poses,
)
from carmnav.sim._budget import TERMS, error_chain, pose_delta, summarise_budget
from carmnav.sim._errors import EXPOSURE_TIME_S, JOINT_SPEEDS, roll_error_deg, source_errors
from carmnav.sim._experiment import GOAL_MEAN_CC, GOAL_ONE_EXPOSURE, run_experiment, summarise
from carmnav.sim._guided import GUIDED_MAX_EXPOSURES, TRACKER_SETTINGS, fixed_base_reachable, guided_positioning
from carmnav.sim._imaging import floating_image, image_cc, take_xray, xray_at_source
from carmnav.sim._manual import MANUAL_MAX_EXPOSURES, manual_first_shot, manual_positioning, manual_sigmas
from carmnav.sim._path_check import (
    CHECK_STEP_MM,
    CONTACT_MARGIN_MM,
    PathVerdict,
    check_executed_path,
    one_joint_moves,
)
from carmnav.sim._room import DETECTOR_FACTOR, SimRoom, make_room, remember_room, room_from_spec, room_spec
from carmnav.sim._sensitivity import cc_sensitivity, fine_from_sensitivity
from carmnav.sim._starts import anywhere_start, near_start

__all__ = [
    "ACCEPT_BEAM_DEG",
    "ACCEPT_QUANTILE",
    "ACCEPT_SOURCE_MM",
    "CALIBRATION_SEED",
    "CALIBRATION_SHOTS",
    "CHECK_STEP_MM",
    "CONTACT_MARGIN_MM",
    "DETECTOR_FACTOR",
    "EXPOSURE_TIME_S",
    "GOAL_MEAN_CC",
    "GOAL_ONE_EXPOSURE",
    "GUIDED_MAX_EXPOSURES",
    "JOINT_SPEEDS",
    "MANUAL_MAX_EXPOSURES",
    "TRACKER_SETTINGS",
    "PathVerdict",
    "SimRoom",
    "TERMS",
    "acceptance_threshold",
    "anywhere_start",
    "boundary_poses",
    "cc_sensitivity",
    "check_executed_path",
    "error_chain",
    "fine_from_sensitivity",
    "fixed_base_reachable",
    "floating_image",
    "guided_positioning",
    "image_cc",
    "make_room",
    "manual_first_shot",
    "manual_positioning",
    "manual_sigmas",
    "near_start",
    "one_joint_moves",
    "pose_delta",
    "remember_room",
    "roll_error_deg",
    "room_from_spec",
    "room_spec",
    "run_experiment",
    "source_errors",
    "summarise",
    "summarise_budget",
    "take_xray",
    "xray_at_source",
]
