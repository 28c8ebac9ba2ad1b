"""Reference-pose planning: the X-ray source pose that images the ROI at the lowest dose with the hands out of
the beam (the paper's Algorithm 1 as ``method="paper"``, and a constrained optimisation as the default).

Everything is in the tracker frame, mm and rad.
"""

from carmnav.planning._plan import METHODS, Plan, plan_view
from carmnav.planning._request import Hand, PlanningError, PlanRequest, Table
from carmnav.planning._views import VIEW_KINDS, anatomical_axes, view_direction

__all__ = [
    "METHODS",
    "VIEW_KINDS",
    "Hand",
    "Plan",
    "PlanRequest",
    "PlanningError",
    "Table",
    "anatomical_axes",
    "plan_view",
    "view_direction",
]
