"""The paper's Fig. 15/16 as a picture: the plane of the hand and the beam axis, with the cone, the hand, the
candidate source positions and the chosen pose."""

from __future__ import annotations

import numpy as np

from carmnav.planning._candidates import _perp_basis
from carmnav.planning._clearance import cone_shape, cone_signed_distance

__all__ = ["plan_figure"]


def plan_figure(plan, request, cone: str = "rectangular") -> bytes:
    """PNG bytes of the planning plane (mm): lateral axis towards the first hand, vertical axis along the wanted
    beam; the chosen cone filled, hands with their margin, candidates (green feasible, grey rejected)."""
    from carmnav.report import png_bytes
    from carmnav.report._figures import _plt

    plt = _plt()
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

    fig, ax = plt.subplots(figsize=(7, 7))
    src = to_plane(plan.tracker_from_source[:3, 3])[0]
    span = max(plan.distance_mm, request.far_mm) * 1.1
    xs = np.linspace(-span * 0.6, span * 0.6, 260)
    ys = np.linspace(-span, plan.projector.sdd_mm - plan.distance_mm + 50, 300)
    gx, gy = np.meshgrid(xs, ys)
    pts = c + gx[..., None] * e + gy[..., None] * b0
    p_src = (pts - plan.tracker_from_source[:3, 3]) @ plan.tracker_from_source[:3, :3]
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
        for p in hp[[0, -1]]:
            ax.add_patch(plt.Circle(p, hand.radius_mm + request.margin_mm, fill=False, ls="--", ec="tab:red"))
    ax.plot([0], [0], "k+", ms=14, mew=2, label="ROI centre")
    ax.plot([src[0]], [src[1]], "*", c="tab:blue", ms=16, label=f"chosen source ({plan.mode})")
    det_c = to_plane(plan.tracker_from_source[:3, 3] + plan.projector.sdd_mm * plan.tracker_from_source[:3, 2])[0]
    ax.plot([src[0], det_c[0]], [src[1], det_c[1]], c="tab:blue", lw=0.8)
    near_far = [to_plane(c - d * b0)[0] for d in (request.near_mm, request.far_mm)]
    ax.plot([p[0] for p in near_far], [p[1] for p in near_far], c="k", lw=3, alpha=0.3, label="[near, far] on axis")
    ax.set_aspect("equal")
    ax.set_xlabel("towards the hand (mm)")
    ax.set_ylabel("along the wanted beam (mm)")
    ax.set_title(f"{plan.method} plan: {plan.mode}, distance {plan.distance_mm:.0f} mm, "
                 f"tilt {np.degrees(plan.tilt_rad):.1f} deg")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    return png_bytes(fig)
