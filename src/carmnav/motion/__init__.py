"""Collision-free motion of the C-arm: collision bodies for its links (the scene's solids posed by forward
kinematics), the table, the patient surface and the hands; distances by python-fcl (the ``motion`` extra,
imported on first use); a sampled check of a one-joint-at-a-time path; and the search for a base-first joint
order that reaches the goal clear (issue 12, item 2).

Joints q (8,) in mm and rad, distances in mm, everything in the tracker frame. docs/motion.md.
"""

from carmnav.motion._bodies import (
    CARM_LINK_PARTS,
    Environment,
    Obstacle,
    box_obstacle,
    capsule_obstacle,
    environment_from_scene,
    hand_obstacle,
    mesh_obstacle,
    obstacle_distance,
    table_obstacle,
)
from carmnav.motion._path import (
    ARM_JOINTS,
    BASE_FIRST_ORDER,
    BASE_JOINTS,
    Contact,
    OrderPlan,
    PathCheck,
    PoseClearance,
    check_path,
    plan_order,
    pose_clearance,
)

__all__ = [
    "ARM_JOINTS",
    "BASE_FIRST_ORDER",
    "BASE_JOINTS",
    "CARM_LINK_PARTS",
    "Contact",
    "Environment",
    "Obstacle",
    "OrderPlan",
    "PathCheck",
    "PoseClearance",
    "box_obstacle",
    "capsule_obstacle",
    "check_path",
    "environment_from_scene",
    "hand_obstacle",
    "mesh_obstacle",
    "obstacle_distance",
    "plan_order",
    "pose_clearance",
    "table_obstacle",
]
