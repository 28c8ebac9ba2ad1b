"""The tolerances of the kinematics, named once. Every flag an IK result carries (``reachable``,
``within_limits``) and every exactness test of a closed-form branch uses these; the kernels receive them as
arguments (numba would freeze a module global into its on-disk cache)."""

from __future__ import annotations

__all__ = ["REACH_TOL_MM", "REACH_TOL_RAD", "LIMIT_TOL", "CURRENT_TOL"]

REACH_TOL_MM = 1e-6
"""A target is reached when the source lies within this distance of it (mm). It is also the exactness test of a
closed-form branch: the polished roots meet reachable targets to about 1e-9 mm."""

REACH_TOL_RAD = 1e-8
"""A target is reached when the central beam (5-DoF target) or the source orientation (6-DoF target) is within
this angle of it (rad; a beam offset of 1e-5 mm at 1 m). Angles are computed with atan2, precise near 0."""

LIMIT_TOL = 1e-9
"""Slack (mm for prismatic, rad for revolute joints) when judging a computed configuration inside the joint
limits. Every configuration the IK returns is clipped into the limits, then judged with this slack."""

CURRENT_TOL = 1e-6
"""Slack (mm or rad) accepted on a *given* current configuration (a reading, or a value rounded in a file)
before it is refused as outside the limits; inside the slack it is clipped onto the limit."""
