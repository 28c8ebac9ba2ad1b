"""The paper's Fig. 15/16 as a picture: the plane of the hand and the beam axis, with the cone, the hand, the
candidate source positions and the chosen pose.

Drawn with matplotlib's object API (a :class:`matplotlib.figure.Figure` on an Agg canvas): no pyplot state, no
report internals, safe in threads.
"""

from __future__ import annotations

import io

import numpy as np

from carmnav.geometry import apply, invert
from carmnav.planning._candidates import _perp_basis
from carmnav.planning._clearance import cone_shape, cone_signed_distance
from carmnav.planning._request import PlanningError

__all__ = ["FIGURE_FORMATS", "plan_figure"]

FIGURE_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".pdf": "pdf", ".svg": "svg"}
"""File suffix -> the format :func:`plan_figure` writes for it."""


def plan_figure(plan, request, cone: str | None = None, format: str = "png") -> bytes:
    """The planning plane (mm) as image bytes: lateral axis towards the first hand, vertical axis along the wanted
    beam; the chosen cone filled, hands with their margin, candidates (green feasible, grey rejected), the chosen
    source. The legend sits outside the axes, so it never hides the data.

    cone : the cone shape to draw (default: the one the plan was made with, ``plan.cone``).
    format : "png", "jpeg", "pdf" or "svg" (the values of :data:`FIGURE_FORMATS`).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    formats = sorted(set(FIGURE_FORMATS.values()))
    if format not in formats:
        raise PlanningError(f"unknown figure format {format!r}; use one of {', '.join(formats)}")
    cone = cone or getattr(plan, "cone", "rectangular")
    c = request.roi_centre_mm
    b0 = request.beam_direction
    if request.hands:
        h = request.hands[0].samples().mean(axis=0) - c
        e = h - (h @ b0) * b0
        e = e / np.linalg.norm(e) if np.linalg.norm(e) > 1e-9 else _perp_basis(b0)[0]
    else:
        e = _perp_basis(b0)[0]

    def to_plane(p):
        d = np.atleast_2d(p) - c
        return np.c_[d @ e, d @ b0]

    fig = Figure(figsize=(9.5, 7))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    tracker_from_source = plan.tracker_from_source
    src = to_plane(tracker_from_source[:3, 3])[0]
    span = max(plan.distance_mm, request.far_mm) * 1.1
    xs = np.linspace(-span * 0.6, span * 0.6, 260)
    ys = np.linspace(-span, plan.projector.sdd_mm - plan.distance_mm + 50, 300)
    gx, gy = np.meshgrid(xs, ys)
    pts = c + gx[..., None] * e + gy[..., None] * b0
    p_src = apply(invert(tracker_from_source), pts)
    sd = cone_signed_distance(p_src, cone_shape(request.projector, cone))
    sd[p_src[..., 2] > plan.projector.sdd_mm] = np.inf
    ax.contourf(gx, gy, sd, levels=[-1e9, 0], colors=["#ffe9a8"])
    ax.contour(gx, gy, sd, levels=[0], colors=["#c99700"], linewidths=1)
    tr = plan.trace
    if tr:
        q = to_plane(tr["source"])
        ok = tr["feasible"]
        step = max(1, len(q) // 4000)
        ax.scatter(q[::step][~ok[::step], 0], q[::step][~ok[::step], 1], s=4, c="0.7", label="rejected candidates")
        ax.scatter(q[::step][ok[::step], 0], q[::step][ok[::step], 1], s=4, c="tab:green", label="feasible candidates")
    for i, hand in enumerate(request.hands):
        hp = to_plane(hand.samples())
        ax.plot(hp[:, 0], hp[:, 1], "o-", c="tab:red", ms=6, label="hand" if i == 0 else None)
        for j, p in enumerate(hp[[0, -1]]):
            ax.add_patch(Circle(p, hand.radius_mm + request.margin_mm, fill=False, ls="--", ec="tab:red",
                                label="hand radius + margin" if i == 0 and j == 0 else None))
    ax.plot([0], [0], "k+", ms=14, mew=2, label="ROI centre")
    det_c = to_plane(apply(tracker_from_source, [0.0, 0.0, plan.projector.sdd_mm]))[0]  # detector centre
    ax.plot([src[0], det_c[0]], [src[1], det_c[1]], c="tab:blue", lw=0.8, label="central beam")
    near_far = [to_plane(c - d * b0)[0] for d in (request.near_mm, request.far_mm)]
    ax.plot([p[0] for p in near_far], [p[1] for p in near_far], c="k", lw=3, alpha=0.3, label="[near, far] on axis")
    ax.plot([src[0]], [src[1]], "*", c="tab:blue", mec="k", ms=16, zorder=5, label=f"chosen source ({plan.mode})")
    ax.set_aspect("equal")
    ax.set_xlabel("towards the hand (mm)")
    ax.set_ylabel("along the wanted beam (mm)")
    ax.set_title(f"{plan.method} plan: {plan.mode}, distance {plan.distance_mm:.0f} mm, "
                 f"tilt {np.degrees(plan.tilt_rad):.1f} deg, {cone} cone")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format=format, dpi=110, bbox_inches="tight")
    return buf.getvalue()
