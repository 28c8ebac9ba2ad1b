"""Demo stage: the virtual scene of the demo room (the subject on the table, the Arcadis Varic, the surgeon's hand,
the planned ghost), drawn renderer-independently for the report; and :func:`demo_scene`, the scene that
``carmnav view --demo`` serves."""

from __future__ import annotations

import numpy as np

from carmnav.demo._context import DEFAULT_ROI, DemoContext, StageResult
from carmnav.demo._room import default_room, demo_base_pose
from carmnav.report import Section

NAME = "scene"
ROI = DEFAULT_ROI  # the default label; a run aims at ctx.roi


def demo_scene(phantom=None, seed: int = 0, quick: bool = False, tracker_from_ct=None, roi_name: str = DEFAULT_ROI):
    """The demo room as a :class:`carmnav.scene.SceneModel`: the subject (``make_phantom(seed)`` unless given; a
    CT subject too) at its true pose (or ``tracker_from_ct``), its skin and bone, the ROI ``roi_name`` (L3 by
    default), the table, the surgeon's right hand and forearm above the back (the planning stage's), the Arcadis
    Varic at home on the demo base pose."""
    from carmnav.ct import roi
    from carmnav.geometry import apply
    from carmnav.kinematics import load_device
    from carmnav.phantom import make_phantom
    from carmnav.planning import Hand, Table
    from carmnav.scene import scene_from_ct

    ph = phantom if phantom is not None else make_phantom(seed)
    room = default_room(ph)
    t_ct = room.tracker_from_ct if tracker_from_ct is None else np.asarray(tracker_from_ct, dtype=float)
    c_tr = apply(t_ct, roi(ph.labels, roi_name).centre_ct)
    hand = Hand(c_tr + [40, 90, 135], c_tr + [200, 300, 215], radius_mm=40, name="right hand")
    device = load_device("arcadis-varic")
    return scene_from_ct(device, demo_base_pose(), device.home, volume=ph.volume, labels=ph.labels,
                         tracker_from_ct=t_ct, hands=[hand], table=Table(room.table_min_mm, room.table_max_mm),
                         roi_name=roi_name, skin_mesh=ph.skin_mesh(step=3 if quick else 2), mesh_step=3 if quick else 2)


def run(ctx: DemoContext) -> StageResult:
    from carmnav.scene import snapshot_figure

    # the CT where the system believes it is (registration's pose, when that stage ran), as the planner saw it
    model = demo_scene(ctx.state["phantom"], quick=ctx.quick, tracker_from_ct=ctx.state.get("tracker_from_ct"),
                       roi_name=ctx.roi)
    plan = ctx.state.get("plan")
    figures = [("The scene at the home pose: the C-arm (grey), its X-ray cone (yellow; red when a hand is in it), "
                f"the {ctx.subject_word}'s skin and bone, the {ctx.roi_short} ROI (green), the hand and the table",
                snapshot_figure(model, dpi=80 if ctx.quick else 110))]
    results = {"parts": len(model.parts), "home": model.status()}
    if plan is not None and plan.joints_fixed_base is not None:
        model.set_plan(plan)
        if model.ghost_base is not None:
            results["ghost_joints"] = f"joints_{model.ghost_base}_base"
        if model.ghost_q is not None:
            figures.append(("The planned pose as a ghost (blue), from the planning stage", snapshot_figure(
                model, dpi=80 if ctx.quick else 110)))
            t_ghost = model.link_frames(model.ghost_q)["source"]
            results["ghost_source_error_mm"] = float(np.linalg.norm(t_ghost[:3, 3] - plan.tracker_from_source[:3, 3]))
            results["moves"] = model.remaining_moves()
    st = model.status()
    table = {"parts": len(model.parts), "hand clearance to the cone at home (mm)": round(st["hand_clearance_mm"][0], 1),
             "warnings at home": "; ".join(results["home"]["warnings"]) or "none"}
    if "ghost_source_error_mm" in results:
        table["ghost source vs plan (mm)"] = f"{results['ghost_source_error_mm']:.2g}"
        table["moves to the ghost"] = ", ".join(f"{m['joint']} {m['delta']:+.1f} {m['unit']}"
                                                for m in results["moves"]) or "none"
    section = Section(
        "Virtual scene",
        text=("The scene `carmnav view --demo` serves, drawn here with matplotlib from the same renderer-independent "
              "model (carmnav.scene): every C-arm link posed by forward kinematics from the 8 joints, the X-ray cone "
              "from the source to the image intensifier's disc, the CT's skin and bone isosurfaces in the tracker "
              "frame (at the registered pose when registration ran), the ROI, the hand and the table."),
        tables=[("scene", table)],
        figures=figures,
    )
    return StageResult(section, results)
