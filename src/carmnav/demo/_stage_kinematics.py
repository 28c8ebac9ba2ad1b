"""Demo stage: the C-arm model: its frames at home, an orbital-sweep calibration, and the workspace gain of the
mobile base."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DemoContext, StageResult
from carmnav.report import Section, png_bytes

NAME = "kinematics"


def _figure(device, q, sweep, fit) -> bytes:
    from carmnav.report._figures import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    frames = device.frames(q)
    order = ["base", "cart", "column", "lift", "swivel", "horizontal", "angular", "orbital", "source"]
    pts = np.array([frames[n][:3, 3] for n in order])
    ax = axes[0]
    ax.plot(pts[:, 0], pts[:, 2], "o-", c="tab:blue")
    for n, p in zip(order, pts, strict=True):
        ax.annotate(n, (p[0], p[2]), xytext=(4, 4), textcoords="offset points", fontsize=8)
    src = frames["source"]
    det = frames["detector"][:3, 3]
    ax.plot([src[0, 3], det[0]], [src[2, 3], det[2]], "--", c="tab:orange", label="central beam")
    ax.set_aspect("equal")
    ax.set_xlabel("base x (mm)")
    ax.set_ylabel("base z (mm)")
    ax.set_title(f"{device.name}: joint frames at the home pose (side view)")
    ax.legend()
    ax = axes[1]
    u = fit.major_axis
    v = np.cross(fit.normal, u)
    d = sweep - fit.centre
    ax.scatter(d @ u, d @ v, s=12, c="tab:green", label="tracked marker (noisy)")
    t = np.linspace(0, 2 * np.pi, 400)
    a, b = fit.semi_axes
    ax.plot(a * np.cos(t), b * np.sin(t), c="k", lw=1, label="fitted ellipse (Fitzgibbon)")
    ax.plot([0], [0], "k+", ms=12, label="orbital centre")
    ax.set_aspect("equal")
    ax.set_title(f"orbital sweep: semi-axes {a:.1f} / {b:.1f} mm")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return png_bytes(fig)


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
        t = device.frames(q)["orbital"]
        sweep.append(t[:3, :3] @ marker_in_orbital + t[:3, 3])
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
        figures=[("Joint frames at home, and the orbital-sweep ellipse fit", _figure(device, device.home, noisy, fit))],
    )
    return StageResult(section, results)
