"""Demo stage: the C-arm model: its frames at home, an orbital-sweep calibration, and the workspace gain of the
mobile base."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.geometry import apply
from carmnav.report import Section, png_bytes

NAME = "kinematics"


# Drawing dimensions (mm) of the parts the profile does not give; the joint frames, link lengths, the
# source-to-detector distance and the detector size come from the profile and FK.
_CART_LENGTH_MM, _CART_TOP_MM, _WHEEL_MM = 900.0, 850.0, 75.0
_COLUMN_HALF_WIDTH_MM, _ARM_HALF_HEIGHT_MM, _C_HALF_WIDTH_MM = 70.0, 45.0, 35.0
_SOURCE_HOUSING_MM = (220.0, 190.0)  # across, along the beam (behind the focal spot)
_DETECTOR_HOUSING_MM = 110.0  # thickness behind the image plane


def _xz(p) -> np.ndarray:
    """Side view: base x and z of points (..., 3)."""
    p = np.asarray(p, dtype=float)
    return p[..., [0, 2]]


def _box(frame, x0, x1, z0, z1) -> np.ndarray:
    """Corners (4, 2) of the rectangle [x0, x1] x [z0, z1] in ``frame``'s x-z plane, in the side view."""
    return _xz(apply(frame, [[x0, 0, z0], [x1, 0, z0], [x1, 0, z1], [x0, 0, z1]]))


def _carm_side_view(ax, device, q) -> dict[str, np.ndarray]:
    """Draw the C-arm at q as a side view (base x-z plane): cart, column, arm, the C's arc, source and detector
    housings, the X-ray cone; returns the side-view positions of the joint frames."""
    from matplotlib.patches import Circle, Polygon

    fr = device.frames(q)
    cart, col, lift, swv, ang, orb = (fr[k] for k in ("cart", "column", "lift", "swivel", "angular", "orbital"))
    src, det = fr["source"], fr["detector"]
    radius = device.a4_mm  # the C's track: the source housing sits on it (drawing)
    grey, dark = "#b9c2cc", "#4a5561"
    hw, ah = _COLUMN_HALF_WIDTH_MM, _ARM_HALF_HEIGHT_MM
    # cart on wheels, in the cart frame, around the column's foot
    col_x, _, col_z = apply(np.linalg.inv(cart) @ col, [0.0, 0.0, 0.0])
    x0, x1 = col_x - _CART_LENGTH_MM + 150.0, col_x + 150.0
    ax.add_patch(Polygon(_box(cart, x0, x1, _WHEEL_MM, _CART_TOP_MM), closed=True, fc=grey, ec=dark, lw=1.2,
                         label="cart (base joints: x, y, yaw)", zorder=2))
    for xw in (x0 + 120.0, x1 - 120.0):
        ax.add_patch(Circle(tuple(_xz(apply(cart, [xw, 0.0, _WHEEL_MM]))), _WHEEL_MM, fc=dark, ec=dark, zorder=3))
    # column, in the column frame: from the cart's top to just above the lift carriage
    lift_z = apply(np.linalg.inv(col) @ lift, [0.0, 0.0, 0.0])[2]
    ax.add_patch(Polygon(_box(col, -hw, hw, _CART_TOP_MM - col_z, lift_z + ah + 60.0), closed=True, fc="#d5dbe1",
                         ec=dark, lw=1.2, label="column (lift)", zorder=2))
    # the arm, in the swivel frame, from the column to the orbital sleeve on the C's back (the track point at
    # -radius along the arm from the orbital axis, fixed in the angular frame whatever the orbital angle)
    sleeve_in_ang = np.array([-radius, 0.0, 0.0]) + apply(np.linalg.inv(ang) @ orb, [0.0, 0.0, 0.0])
    arm_end = apply(np.linalg.inv(swv) @ ang, sleeve_in_ang * [1.0, 0.0, 0.0])[0]
    ax.add_patch(Polygon(_box(swv, -hw, arm_end, -ah, ah), closed=True, fc="#93a3b3", ec=dark, lw=1.2,
                         label="arm (swivel, horizontal)", zorder=3))
    ax.add_patch(Polygon(_box(ang, sleeve_in_ang[0] - 40.0, sleeve_in_ang[0] + 40.0, -ah, sleeve_in_ang[2] + 20.0),
                         closed=True, fc="#6b7b8c", ec=dark, lw=1.0, zorder=4))
    # the C: an arc of the orbital track from the source (bottom) round the back to the top, in the orbital frame
    t = np.linspace(0.0, np.pi, 121)
    outer = np.column_stack([-(radius + _C_HALF_WIDTH_MM) * np.sin(t), np.zeros_like(t),
                             -(radius + _C_HALF_WIDTH_MM) * np.cos(t)])
    inner = np.column_stack([-(radius - _C_HALF_WIDTH_MM) * np.sin(t), np.zeros_like(t),
                             -(radius - _C_HALF_WIDTH_MM) * np.cos(t)])
    ax.add_patch(Polygon(_xz(apply(orb, np.vstack([outer, inner[::-1]]))), closed=True, fc="#2f6f9f", ec="#1d4563",
                         lw=1.2, alpha=0.9, label="C (orbital track)", zorder=4))
    # source housing behind the focal spot; detector housing behind the image plane, on a bracket from the C's top
    w, h = _SOURCE_HOUSING_MM
    ax.add_patch(Polygon(_box(src, -w / 2, w / 2, -h, 25.0), closed=True, fc="#e0a526", ec="#7a5a10", lw=1.2,
                         label="source housing (X-ray tube)", zorder=5))
    half_det = 0.5 * device.size_px[1] * device.pixel_spacing_mm[1]
    ax.add_patch(Polygon(_box(det, -half_det, half_det, 0.0, _DETECTOR_HOUSING_MM), closed=True, fc="#7fb77e",
                         ec="#2e6b2d", lw=1.2, label="detector housing", zorder=5))
    top_of_c = apply(orb, [0.0, 0.0, radius])
    det_back = apply(det, [0.0, 0.0, _DETECTOR_HOUSING_MM])
    ax.plot(*_xz(np.array([top_of_c, det_back])).T, c="#1d4563", lw=4, solid_capstyle="butt", zorder=4)
    # the X-ray cone in this plane and the central beam
    edges = _xz(apply(det, [[-half_det, 0, 0], [half_det, 0, 0]]))
    s2 = _xz(src[:3, 3])
    ax.add_patch(Polygon(np.vstack([s2, edges]), closed=True, fc="#f4d35e", ec="none", alpha=0.25,
                         label="X-ray cone", zorder=1))
    ax.plot(*np.array([s2, _xz(det[:3, 3])]).T, "--", c="#b5651d", lw=1.2, label="central beam", zorder=6)
    ax.plot(*_xz(np.array([0.0, 0.0, 0.0])), "s", c="k", ms=5, zorder=7)
    return {n: _xz(fr[n][:3, 3]) for n in ("base", "cart", "column", "lift", "swivel", "horizontal", "angular",
                                           "orbital", "source", "detector")}


_LABEL_OFFSETS_PT = [(-38, 22), (38, 22), (-40, -22), (40, -22), (-55, 0), (55, 0), (0, 30), (0, -30),
                     (-50, 45), (50, 45), (-55, -45), (55, -45), (0, 60), (0, -60), (-95, 25), (95, 25)]


def _label_frames(ax, points: dict[str, np.ndarray]) -> list:
    """One label per joint-frame position (frames at the same point share it, e.g. "base, cart"), each with a
    leader line, placed greedily at the first offset whose box overlaps no earlier label and no frame marker."""
    from matplotlib.text import Text

    groups: list[tuple[list[str], np.ndarray]] = []
    for name, p in points.items():
        for names, q in groups:
            if np.linalg.norm(q - p) < 1.0:
                names.append(name)
                break
        else:
            groups.append(([name], p))
    pts = np.array([p for _, p in groups])
    ax.plot(pts[:, 0], pts[:, 1], "o", ms=5, mfc="white", mec="k", mew=1.2, zorder=8, label="joint frame origin")
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    disp = ax.transData.transform(pts)
    obstacles = [(x - 6, y - 6, x + 6, y + 6) for x, y in disp]
    placed, texts = [], []

    frame = ax.get_window_extent(renderer)

    def inside(bb):
        return bb.x0 > frame.x0 + 2 and bb.x1 < frame.x1 - 2 and bb.y0 > frame.y0 + 2 and bb.y1 < frame.y1 - 2

    def clear(bb):
        return all(bb.x1 < a or bb.x0 > c or bb.y1 < b or bb.y0 > d for a, b, c, d in obstacles + placed)

    def crosses(a0, a1, b0, b1):
        d = lambda p, q, r: np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))  # noqa: E731
        return d(a0, a1, b0) * d(a0, a1, b1) < 0 and d(b0, b1, a0) * d(b0, b1, a1) < 0

    def leader_ok(xy, bb, own):
        end = np.array([(bb.x0 + bb.x1) / 2, (bb.y0 + bb.y1) / 2])
        if any(crosses(xy, end, s0, s1) for s0, s1 in leaders):
            return False
        seg = end - xy
        for k, m in enumerate(disp):  # the leader passes no other frame marker
            if k == own:
                continue
            t = np.clip(np.dot(m - xy, seg) / max(np.dot(seg, seg), 1e-9), 0.0, 1.0)
            if np.linalg.norm(xy + t * seg - m) < 8.0:
                return False
        return True

    centre = disp.mean(axis=0)
    leaders: list[tuple[np.ndarray, np.ndarray]] = []
    for own, ((names, p), xy) in enumerate(zip(groups, disp, strict=True)):
        out = xy - centre
        out = out / (np.linalg.norm(out) + 1e-9)
        text = None
        # offsets pointing away from the middle of the drawing first, nearer ones before farther ones
        for off in sorted(_LABEL_OFFSETS_PT, key=lambda o: -np.dot(o, out) / np.hypot(*o) + np.hypot(*o) / 60.0):
            if text is not None:
                text.remove()
            text = ax.annotate(", ".join(names), tuple(p), xytext=off, textcoords="offset points", fontsize=8,
                               ha="center", va="center", zorder=9,
                               bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", lw=0.6),
                               arrowprops=dict(arrowstyle="-", color="0.35", lw=0.7, shrinkA=0, shrinkB=3))
            text.update_positions(renderer)
            bb = Text.get_window_extent(text, renderer)  # the label's box, without its leader line
            if clear(bb) and inside(bb) and leader_ok(xy, bb, own):
                break
        leaders.append((xy, np.array([(bb.x0 + bb.x1) / 2, (bb.y0 + bb.y1) / 2])))
        placed.append((bb.x0 - 4, bb.y0 - 4, bb.x1 + 4, bb.y1 + 4))
        texts.append(text)
    return texts


def _kinematics_figure(device, q, sweep, fit):
    """The demo's kinematics figure (a matplotlib Figure): the C-arm at q in side view with its joint frames,
    and the orbital-sweep ellipse fit."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.5, 6.2))
    FigureCanvasAgg(fig)  # attaches itself as fig.canvas (no pyplot, no global state)
    ax, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.45, 1.0]})
    points = _carm_side_view(ax, device, q)
    ax.axhline(0.0, c="0.5", lw=1.0, zorder=0)
    ax.set_aspect("equal")
    allp = np.array(list(points.values()))
    ax.set_xlim(min(allp[:, 0].min(), 0.0) - 700.0, allp[:, 0].max() + 750.0)
    ax.set_ylim(-200.0, allp[:, 1].max() + 450.0)
    ax.set_xlabel("base x (mm)")
    ax.set_ylabel("base z (mm)")
    pose = "the home pose" if np.array_equal(q, device.home) else "the given pose"
    ax.set_title(f"{device.name} at {pose}: side view (base x-z plane)", fontsize=10)
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    _label_frames(ax, points)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=8, frameon=False)
    u = fit.major_axis
    v = np.cross(fit.normal, u)
    d = sweep - fit.centre
    ax2.scatter(d @ u, d @ v, s=12, c="tab:green", label="tracked marker (noisy)")
    t = np.linspace(0, 2 * np.pi, 400)
    a, b = fit.semi_axes
    ax2.plot(a * np.cos(t), b * np.sin(t), c="k", lw=1, label="fitted ellipse (Fitzgibbon)")
    ax2.plot([0], [0], "k+", ms=12, label="orbital centre")
    ax2.set_aspect("equal")
    ax2.set_xlabel("along the major axis (mm)")
    ax2.set_ylabel("along the minor axis (mm)")
    ax2.set_title(f"orbital sweep: semi-axes {a:.1f} / {b:.1f} mm", fontsize=10)
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    return fig


def _figure(device, q, sweep, fit) -> bytes:
    return png_bytes(_kinematics_figure(device, q, sweep, fit))


def run(ctx: DemoContext) -> StageResult:
    from carmnav.kinematics import fit_orbital_sweep, load_device, workspace_ratio

    device = load_device("arcadis-varic")
    rng = np.random.default_rng(ctx.seed)
    # A marker on the C, 655 mm from the orbital axis, tracked during an orbital sweep (the paper's calibration):
    # truth from the model's own orbital frame; tracker noise 0.25 mm RMS per axis.
    q = device.home.copy()
    angles = np.linspace(device.lower[7], device.upper[7], 40)
    marker_in_orbital = np.array([0.0, 0.0, -655.0])
    sweep = []
    for a in angles:
        q[7] = a
        sweep.append(apply(device.frames(q)["orbital"], marker_in_orbital))
    sweep = np.array(sweep)
    q[7] = 0.0
    true_centre = device.frames(q)["orbital"][:3, 3]
    noisy = sweep + rng.normal(scale=0.25, size=sweep.shape)
    fit = fit_orbital_sweep(noisy)
    ws = workspace_ratio(device, n=100 if ctx.quick else 300, rng=ctx.seed)
    results = {
        "device": device.name,
        "unverified_parameters": list(device.unverified),
        "orbital_fit": {"semi_axes_mm": list(fit.semi_axes), "centre_error_mm": float(np.linalg.norm(
            fit.centre - true_centre)), "ellipse_rms_mm": fit.ellipse_rms_mm},
        "workspace": {"targets": ws.n, "fixed_base": ws.reached_5dof, "mobile_base": ws.reached_8dof,
                      "ratio": ws.ratio},
    }
    section = Section(
        "C-arm kinematics",
        text=(f"{device.name}: an 8-DoF mobile manipulator (base x, y, yaw; lift, swivel, horizontal, angular, "
              "orbital). Calibration: a marker tracked over an orbital sweep (0.25 mm noise), fitted with the direct "
              "least-squares ellipse (the paper found semi-axes of 656.4 and 655.4 mm on the real device). Workspace: "
              "beam targets sampled around the table, counted when reached inside the joint limits by the fixed base "
              "(5 joints) and by the mobile base (8 joints). Parameters marked unverified in the profile: "
              f"{', '.join(device.unverified)}."),
        tables=[("kinematics", {
            "orbital fit semi-axes (mm)": [round(x, 2) for x in fit.semi_axes],
            "orbital centre error (mm)": round(results["orbital_fit"]["centre_error_mm"], 3),
            "workspace targets": ws.n,
            "reached, fixed base": ws.reached_5dof,
            "reached, mobile base": ws.reached_8dof,
            "mobile / fixed": round(ws.ratio, 2),
        })],
        figures=[("The C-arm at the home pose in side view (joint frames from FK, parts drawn from the profile), "
                  "and the orbital-sweep ellipse fit", _figure(device, device.home, noisy, fit))],
    )
    return StageResult(section, results)
