"""Guidance of the C-arm to a plan: from the plan's joint targets and the live tracker, per joint the remaining
move (sign, unit), base first, tolerances per joint and for the final source pose, a done state; stale or missing
tracking stops it (never an old pose shown as current). A seeded simulated operator closes the loop.

Lengths mm, angles rad in code (mm / deg in the displayed moves), times s. docs/guidance.md.
"""

from carmnav.guidance._display import format_state, state_table
from carmnav.guidance._guide import BASE_FIRST_ORDER, GuidanceState, Guide, JointMove, Tolerances
from carmnav.guidance._operator import GuidanceRun, SimulatedOperator, simulate_guidance
from carmnav.guidance._target import GuidanceError, GuidanceTarget, target_from_plan

__all__ = [
    "BASE_FIRST_ORDER",
    "Guide",
    "GuidanceError",
    "GuidanceRun",
    "GuidanceState",
    "GuidanceTarget",
    "JointMove",
    "SimulatedOperator",
    "Tolerances",
    "format_state",
    "simulate_guidance",
    "state_table",
    "target_from_plan",
]
