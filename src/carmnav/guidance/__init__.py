"""Guidance of the C-arm to a plan: from the plan's joint targets and the live tracker, per joint the remaining
move (sign, unit), base first, tolerances per joint and for the final source pose, a done state; stale or missing
tracking stops it (never an old pose shown as current); an optional fine-alignment phase on a reading averaged
over a still period (:class:`FineAlignment`). A seeded simulated operator closes the loop.

Lengths mm, angles rad in code (mm / deg in the displayed moves), times s. docs/guidance.md.
"""

from carmnav.guidance._display import format_state, state_table
from carmnav.guidance._fine import (
    FineAlignment,
    average_frames,
    fine_joint_tolerances,
    frames_needed,
    pose_components,
    reading_tilt_sd_deg,
)
from carmnav.guidance._guide import BASE_FIRST_ORDER, GuidanceState, Guide, JointMove, Tolerances
from carmnav.guidance._operator import (
    FINE_TRAVEL_MM,
    GuidanceRun,
    SimulatedOperator,
    simulate_guidance,
)
from carmnav.guidance._target import GuidanceError, GuidanceTarget, target_from_plan

__all__ = [
    "BASE_FIRST_ORDER",
    "FINE_TRAVEL_MM",
    "FineAlignment",
    "Guide",
    "GuidanceError",
    "GuidanceRun",
    "GuidanceState",
    "GuidanceTarget",
    "JointMove",
    "SimulatedOperator",
    "Tolerances",
    "average_frames",
    "fine_joint_tolerances",
    "format_state",
    "frames_needed",
    "pose_components",
    "reading_tilt_sd_deg",
    "simulate_guidance",
    "state_table",
    "target_from_plan",
]
