"""Building a :class:`SceneModel`: from a CT (volume, labels, pose) and a device, or from a session folder.

A session folder (``carmnav view --session DIR``) holds any of these files; the scene shows what exists and lists
what is missing (``SceneModel.missing``):

| file | what | frame |
| --- | --- | --- |
| ``ct.nii.gz`` | the CT (any format ``carmnav.ct.load_volume`` reads: also ``ct.nrrd``, ``ct.mha``) | ct |
| ``labels.nii.gz`` + ``labels.csv`` | the label map (ROI picker, planning) | ct |
| ``skin.ply`` | the CT's skin surface (else the -300 HU isosurface of the CT) | ct |
| ``model/mesh.ply`` (or ``mesh.ply``) | the appearance model (``carmnav reconstruct``'s model folder) | tracker |
| ``model/points.ply`` | the reconstruction's point cloud, drawn as points | tracker |
| ``tracker_from_ct.json`` | the CT's pose (transform file, e.g. from ``carmnav register``; else the model folder's) | |
| ``tracker_from_base.json`` | where the C-arm base stands (else the plan's, else the tracker origin) | |
| ``joints.json`` | the live joints (joint configuration file; its ``device`` names the profile) | |
| ``plan.json`` | a plan (``carmnav plan``): the ghost C-arm, its hands and table | tracker |
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav.errors import InputError
from carmnav.scene._model import SceneModel

__all__ = ["scene_from_ct", "load_session", "SKIN_HU", "BONE_HU"]

SKIN_HU = -300.0
"""Isosurface level (HU) of the skin when no skin mesh is given."""
BONE_HU = 250.0
"""Isosurface level (HU) of the bone."""


def scene_from_ct(device, tracker_from_base, q=None, *, volume=None, labels=None, tracker_from_ct=None, hands=(),
                  table=None, roi_name=None, skin_mesh=None, appearance_mesh=None, cone_shape="circular",
                  mesh_step: int = 2, missing=()) -> SceneModel:
    """A scene of ``device`` standing at ``tracker_from_base`` (4, 4) with joints ``q`` (8,) (mm, rad; default
    the device's home), around a CT.

    volume : :class:`carmnav.ct.Volume` (HU) or None; labels : :class:`carmnav.ct.LabelMap` or None;
    tracker_from_ct : (4, 4) the CT's pose; hands : :class:`carmnav.planning.Hand` (tracker frame);
    table : :class:`carmnav.planning.Table`; roi_name : the highlighted label;
    skin_mesh : :class:`carmnav.ct.Mesh` in the CT frame (default: the CT's SKIN_HU isosurface);
    appearance_mesh : a Mesh in the tracker frame (the reconstruction), drawn instead of the skin when given;
    mesh_step : marching-cubes step (voxels) of the isosurfaces.
    """
    from carmnav.planning import surface_from_mesh

    q = device.home if q is None else q
    kw = dict(device=device, tracker_from_base=tracker_from_base, q=q, hands=list(hands), table=table,
              cone_shape=cone_shape, missing=list(missing))
    surface = None
    if volume is not None and tracker_from_ct is not None:
        from carmnav.ct import isosurface
        from carmnav.drr import prepare

        t_ct = np.asarray(tracker_from_ct, dtype=float)
        skin = skin_mesh if skin_mesh is not None else isosurface(volume, SKIN_HU, step=mesh_step)
        model = SceneModel(**kw, tracker_from_ct=t_ct, drr_volume=prepare(volume), labels=labels,
                           ct_volume=volume)
        if appearance_mesh is None:
            model.add_mesh("skin", skin, "ct", "skin", opacity=0.35)
        try:
            model.add_mesh("bone", isosurface(volume, BONE_HU, step=mesh_step), "ct", "bone")
        except InputError:
            model.missing.append(f"bone: the CT has no voxel above {BONE_HU:g} HU")
        surface = surface_from_mesh(skin, t_ct)
    else:
        model = SceneModel(**kw)
    if appearance_mesh is not None:
        model.add_mesh("appearance", appearance_mesh, "tracker", "appearance", opacity=0.6)
        surface = surface_from_mesh(appearance_mesh, None)
    if surface is not None:
        model.surface_points_mm, model.surface_normals = surface
    if roi_name is not None and model.labels is not None:  # labels are used with the CT's pose only
        model.set_roi(roi_name)
    return model


def _first(folder: Path, names) -> Path | None:
    for n in names:
        if (folder / n).is_file():
            return folder / n
    return None


def load_session(folder, device=None, roi_name: str | None = None) -> SceneModel:
    """The scene of a session folder (module docstring): everything that exists, the rest named in ``missing``.
    ``device`` : a :class:`carmnav.kinematics.Device` (default: the joints file's, else arcadis-varic).
    Raises InputError when the folder does not exist or a file in it is unreadable."""
    from carmnav.ct import load_labels, load_volume, read_label_table, read_ply
    from carmnav.io import read_transform
    from carmnav.kinematics import joints_from_dict, load_device, read_joints
    from carmnav.planning import Hand, Table, read_plan

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"session folder {folder} does not exist; give a folder (see docs/scene.md)")
    missing = []
    q, dev_name = (None, None)
    jf = folder / "joints.json"
    if jf.is_file():
        q, dev_name = read_joints(jf)
    else:
        missing.append("joints.json (the live joints): the C-arm stands at its home pose")
    plan = read_plan(folder / "plan.json") if (folder / "plan.json").is_file() else None
    if plan is None:
        missing.append("plan.json (no plan yet): press Plan")
    if device is None:
        name = dev_name or (plan or {}).get("inputs", {}).get("device") or "arcadis-varic"
        device = load_device(name)
    if (folder / "tracker_from_base.json").is_file():
        t_base = read_transform(folder / "tracker_from_base.json", "base", "tracker")
    elif plan is not None and plan.get("tracker_from_base") is not None:
        t_base = plan["tracker_from_base"]
    else:
        t_base = np.eye(4)
        missing.append("tracker_from_base.json (where the C-arm stands): base at the tracker origin")
    ct_path = _first(folder, ("ct.nii.gz", "ct.nii", "ct.nrrd", "ct.mha"))
    volume = load_volume(ct_path) if ct_path else None
    if volume is None:
        missing.append("ct.nii.gz (the CT): no skin, bone or DRR preview")
    labels = None
    lab = _first(folder, ("labels.nii.gz", "labels.nii"))
    if lab is not None:
        names = read_label_table(folder / "labels.csv") if (folder / "labels.csv").is_file() else None
        labels = load_labels(lab, names)
    else:
        missing.append("labels.nii.gz (the label map): no ROI picker and no planning")
    t_ct = None
    t_ct_file = _first(folder, ("tracker_from_ct.json", "model/tracker_from_ct.json"))
    if t_ct_file is not None:
        t_ct = read_transform(t_ct_file, "ct", "tracker")
    elif volume is not None:
        missing.append("tracker_from_ct.json (the CT's pose, from carmnav register): the CT is not shown")
    skin = read_ply(folder / "skin.ply") if (folder / "skin.ply").is_file() else None
    appearance = None
    mesh_file = _first(folder, ("model/mesh.ply", "mesh.ply"))
    points = read_ply(folder / "model" / "points.ply") if (folder / "model" / "points.ply").is_file() else None
    if mesh_file is not None:
        appearance = read_ply(mesh_file)
        if len(appearance.faces) == 0:  # a mesh without faces: its vertices as points
            missing.append(f"{mesh_file.relative_to(folder)} has no faces: its vertices are drawn as points")
            points = appearance if points is None else points
            appearance = None
    else:
        missing.append("model/mesh.ply (no appearance model yet, carmnav reconstruct): the CT's skin is shown "
                       "instead")
    hands, table = [], None
    if plan is not None:
        inp = plan["inputs"]
        hands = [Hand(h["p0_mm"], h["p1_mm"], h.get("radius_mm", 0.0), h.get("name", "hand"))
                 for h in inp.get("hands", [])]
        if inp.get("table"):
            table = Table(inp["table"]["min_mm"], inp["table"]["max_mm"])
    if roi_name is None and labels is not None:
        present = [n for i, n in sorted(labels.names.items()) if i in set(int(k) for k in labels.present())]
        roi_name = present[0] if present else None
    model = scene_from_ct(device, t_base, q, volume=volume, labels=labels, tracker_from_ct=t_ct, hands=hands,
                          table=table, roi_name=roi_name, skin_mesh=skin, appearance_mesh=appearance,
                          cone_shape=(plan or {}).get("cone", "circular"), missing=missing)
    if points is not None:
        model.add_points("points", points, "tracker")
    if plan is not None:
        for key in ("joints_fixed_base", "joints_mobile_base"):
            j = plan.get(key)
            if j and j.get("reachable") and "joints" in j:
                model.ghost_q = joints_from_dict(j["joints"], f"{folder / 'plan.json'}: {key}")
                model.plan_dict, model.ghost_base = plan, key.split("_")[1]
                break
    return model
