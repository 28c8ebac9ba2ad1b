"""Reference-pose planning: the X-ray source pose that images the ROI at the lowest dose with the hands out of
the beam (the paper's Algorithm 1 as ``method="paper"``, and a constrained optimisation as the default).

Everything is in the tracker frame, mm and rad.
"""

from carmnav.planning._clearance import CONE_SHAPES
from carmnav.planning._figure import FIGURE_FORMATS, plan_figure
from carmnav.planning._files import plan_inputs, plan_to_dict, read_plan, write_plan
from carmnav.planning._plan import METHODS, Plan, plan_view
from carmnav.planning._request import Hand, PlanningError, PlanRequest, Table
from carmnav.planning._roi_request import request_for_roi, surface_from_mesh
from carmnav.planning._uncertainty import plan_uncertainty
from carmnav.planning._views import VIEW_KINDS, anatomical_axes, roll_for_image_up, view_direction

__all__ = [
    "CONE_SHAPES",
    "FIGURE_FORMATS",
    "METHODS",
    "VIEW_KINDS",
    "Hand",
    "Plan",
    "PlanRequest",
    "PlanningError",
    "Table",
    "anatomical_axes",
    "plan_figure",
    "plan_inputs",
    "plan_to_dict",
    "plan_uncertainty",
    "plan_view",
    "read_plan",
    "request_for_roi",
    "roll_for_image_up",
    "surface_from_mesh",
    "view_direction",
    "write_plan",
]
