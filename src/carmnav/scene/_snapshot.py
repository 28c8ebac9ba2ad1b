"""A renderer-independent picture of the scene: a matplotlib 3D view (Agg, no display) of every part."""

from __future__ import annotations

import io

import numpy as np

from carmnav.geometry import apply
from carmnav.scene._model import COLORS

__all__ = ["snapshot_figure"]

_ORDER = ("table", "carm", "appearance", "skin", "bone", "roi", "hand", "cone", "tracked", "ghost")
_MAX_FACES = 6000  # per part: larger meshes are drawn with every k-th face (a picture, not a measurement)
_MAX_POINTS = 5000  # per point cloud, likewise


def snapshot_figure(model, *, elev_deg: float = 28.0, azim_deg: float = 35.0, size_in=(7.0, 5.5),
                    format: str = "png", dpi: int = 110, title: str | None = None) -> bytes:
    """The scene from the viewing direction (``elev_deg``, ``azim_deg``: matplotlib's camera angles about the
    tracker z axis) as image bytes; tracker frame, mm, equal axes. The cone is red when a hand is in the beam; a
    ghost or tracked link that stands where the live one does (e.g. the cart when the base stays) is not drawn twice."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    frames = model.frames()
    hit = any(model.hands_in_beam())
    fig = Figure(figsize=size_in)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # drawn in _ORDER: the patient over the table
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    light = np.array([0.3, -0.4, 0.87])
    for part in sorted(model.parts.values(), key=lambda p: _ORDER.index(p.kind) if p.kind in _ORDER else 0):
        if part.frame not in frames:
            continue  # e.g. the ghost without a plan
        live = frames.get("carm/" + part.frame.split("/", 1)[-1])
        if part.kind in ("ghost", "tracked") and live is not None and np.allclose(frames[part.frame], live, atol=1e-6):
            continue
        v = apply(frames[part.frame], part.vertices_mm)
        f = part.faces[:: max(1, len(part.faces) // _MAX_FACES)]
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = 0.55 + 0.45 * np.abs(n @ light)
        color = part.color
        if part.kind == "cone":
            color = COLORS["cone_hit"] if hit else COLORS["cone_clear"]
        rgba = np.column_stack([np.outer(shade, np.asarray(color) / 255.0), np.full(len(f), part.opacity)])
        ax.add_collection3d(Poly3DCollection(tri, facecolors=np.clip(rgba, 0, 1), edgecolors="none"))
        if part.kind not in ("table",):
            lo, hi = np.minimum(lo, v.min(axis=0)), np.maximum(hi, v.max(axis=0))
    for pc in model.point_clouds.values():
        if pc.frame not in frames:
            continue
        p = apply(frames[pc.frame], pc.points_mm)
        k = max(1, len(p) // _MAX_POINTS)
        rgb = (np.asarray(pc.colors[::k], float) / 255.0 if pc.colors is not None else
               np.tile(np.asarray(COLORS["points"]) / 255.0, (len(p[::k]), 1)))
        ax.scatter(p[::k, 0], p[::k, 1], p[::k, 2], c=rgb, s=1.5, depthshade=False, linewidths=0)
        if len(p):
            lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
    lo[2] = 0.0  # the floor
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(0.0, 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev_deg, azim=azim_deg)
    ax.set_xlabel("tracker x (mm)")
    ax.set_ylabel("tracker y (mm)")
    ax.set_zlabel("z (mm)")
    if title:
        ax.set_title(title)
    buf = io.BytesIO()
    fig.savefig(buf, format=format, dpi=dpi, bbox_inches="tight")
    return buf.getvalue()
