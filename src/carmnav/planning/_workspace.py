"""The per-call workspace of :func:`carmnav.planning.plan_view`: everything a planning call computes and keeps
while it runs (the surface k-d tree, reachability results, the unreachable candidates it tried), so that the
frozen :class:`PlanRequest` is never written to and a plan depends only on its request and arguments.
"""

from __future__ import annotations

import numpy as np

from carmnav.geometry import make_transform
from carmnav.planning._joints import reach_check

__all__ = ["MAX_IK_REJECTIONS", "PlanWorkspace", "ReachSearch", "Unreachable"]

MAX_IK_REJECTIONS = 25
"""Unreachable candidates one search tries before it gives up (each costs an IK solve)."""


class Unreachable(Exception):
    """A search tried :data:`MAX_IK_REJECTIONS` unreachable candidates (or only unreachable ones were left)."""


class ReachSearch:
    """The reachability budget of one search (the paper's Algorithm 1, or the default method's grid): the
    unreachable candidates it has tried. A search run inside another (the paper's inside the default method)
    gets its own, so it behaves exactly as when it runs alone."""

    def __init__(self):
        self.unreachable: set[tuple] = set()


class PlanWorkspace:
    """State of one planning call, created by ``plan_view`` and dropped when it returns.

    request : the :class:`PlanRequest` (read only); cone : the :class:`carmnav.geometry.XRayCone` in use.
    reach_memo : beam key -> whether the device reaches it (a pure function of the request, shared by the
        searches of this call to save IK solves).
    unreachable : every candidate key found unreachable during the call (for the error message).
    blocked_paths : candidate key -> why no collision-free path reaches it (with a motion environment).
    """

    def __init__(self, request, cone):
        self.request = request
        self.cone = cone
        self.reach_memo: dict[tuple, bool] = {}
        self.unreachable: set[tuple] = set()
        self.blocked_paths: dict[tuple, str] = {}
        self._surface_tree = None

    @property
    def surface_tree(self):
        """``scipy.spatial.cKDTree`` of the request's surface points (built on first use), or None."""
        pts = self.request.surface_points_mm
        if pts is None or not len(pts):
            return None
        if self._surface_tree is None:
            from scipy.spatial import cKDTree

            self._surface_tree = cKDTree(pts)
        return self._surface_tree

    def reachable(self, one, search: ReachSearch) -> bool:
        """Beam reachability of the single candidate ``one`` (the roll does not matter to a 5-DoF beam target).

        Raises :class:`Unreachable` when ``search`` has already tried :data:`MAX_IK_REJECTIONS` unreachable
        candidates and ``one`` is not one of them."""
        request = self.request
        if request.device is None or request.reach == "none":
            return True
        key = tuple(np.round(np.r_[one.source[0], one.beam[0] * 1e3], 3))
        if self.reach_memo.get(key) is True:
            return True
        if key in search.unreachable:
            return False
        if len(search.unreachable) >= MAX_IK_REJECTIONS:
            raise Unreachable
        if key not in self.reach_memo:
            why = reach_check(request, make_transform(one.rotation[0], one.source[0]))
            self.reach_memo[key] = why is None
            if why is not None and why.startswith("path: "):
                self.blocked_paths[key] = why[len("path: "):]
        if not self.reach_memo[key]:
            search.unreachable.add(key)
            self.unreachable.add(key)
        return self.reach_memo[key]
