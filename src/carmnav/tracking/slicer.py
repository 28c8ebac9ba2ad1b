"""Files 3D Slicer opens as they are: transforms as ITK files (.tfm, .h5), models as VTK / PLY and images as
NRRD, all in LPS with the coordinate system stated, and :func:`export_slicer`, the folder of one session.

Conventions (Slicer's, docs/tracking.md):

- Slicer's world is RAS; carmnav's tracker frame is taken as that world, so a point (x, y, z) of the tracker frame
  is written as (-x, -y, z) (LPS), and Slicer reads it back to (x, y, z).
- A transform file holds ITK's *resampling* transform, the inverse of Slicer's "to parent" one, in LPS: for a
  node ``CtToTracker`` (to parent = ``tracker_from_ct``) the file holds ``F inv(tracker_from_ct) F`` with
  ``F = diag(-1, -1, 1)``; Slicer inverts it back on load.
- Model files carry ``SPACE=LPS`` in their header (VTK: the title line; PLY: a comment), which Slicer reads.
- Images: NRRD via SimpleITK, whose physical space is LPS; a detector image is a 1-slice volume whose voxel
  (u, v, 0) lies at the pixel's point on the detector (tracker frame), so it shows up in place in 3D.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav._atomic import atomic_write, ensure_folder
from carmnav.errors import InputError

__all__ = ["LPS_FROM_RAS", "write_slicer_transform", "read_slicer_transform", "write_vtk_model", "write_lps_ply",
           "write_detector_image", "cone_mesh", "box_mesh", "export_slicer"]

LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
"""The change of basis between Slicer's RAS world (the tracker frame here) and the files' LPS."""


def _rigid(m, what) -> np.ndarray:
    from carmnav.geometry import check_rigid

    return check_rigid(np.asarray(m, dtype=float), what)


def write_slicer_transform(path, parent_from_child) -> Path:
    """An ITK transform file (.tfm, .txt or .h5, by SimpleITK) that Slicer loads as a linear transform node whose
    "to parent" matrix is ``parent_from_child`` (4x4, rigid, mm; e.g. ``tracker_from_ct`` for ``CtToTracker``)."""
    import SimpleITK as sitk

    path = Path(path)
    if path.suffix.lower() not in (".tfm", ".txt", ".h5"):
        raise InputError(f"{path}: an ITK transform file ends in .tfm, .txt or .h5")
    m = LPS_FROM_RAS @ np.linalg.inv(_rigid(parent_from_child, path.name)) @ LPS_FROM_RAS
    tx = sitk.AffineTransform(3)
    tx.SetMatrix(m[:3, :3].ravel().tolist())
    tx.SetTranslation(m[:3, 3].tolist())
    atomic_write(path, lambda p: sitk.WriteTransform(tx, str(p)), suffix=path.suffix)
    return path


def read_slicer_transform(path) -> np.ndarray:
    """Inverse of :func:`write_slicer_transform`: the "to parent" 4x4 (RAS) of an affine ITK transform file."""
    import SimpleITK as sitk

    try:
        tx = sitk.ReadTransform(str(path))
    except RuntimeError as e:
        raise InputError(f"{path}: not an ITK transform file ({str(e).splitlines()[0][:120]})") from None
    if tx.GetDimension() != 3 or len(tx.GetParameters()) != 12:
        raise InputError(f"{path}: not a 3D affine transform")
    a = sitk.AffineTransform(3)
    a.SetParameters(tx.GetParameters())
    a.SetFixedParameters(tx.GetFixedParameters())
    m = np.eye(4)
    m[:3, :3] = np.array(a.GetMatrix()).reshape(3, 3)
    c = np.array(a.GetCenter())
    m[:3, 3] = np.array(a.GetTranslation()) + c - m[:3, :3] @ c
    return LPS_FROM_RAS @ np.linalg.inv(m) @ LPS_FROM_RAS


def _lps(vertices) -> np.ndarray:
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    return v * np.array([-1.0, -1.0, 1.0])


def write_vtk_model(path, mesh, name: str = "carmnav") -> Path:
    """A legacy ASCII VTK PolyData of ``mesh`` (:class:`carmnav.ct.Mesh`, vertices in the tracker frame, mm),
    written in LPS with ``SPACE=LPS`` in the title line."""
    path = Path(path)
    v = _lps(mesh.vertices)
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    lines = ["# vtk DataFile Version 3.0", f"{name} (carmnav, tracker frame, mm) SPACE=LPS", "ASCII",
             "DATASET POLYDATA", f"POINTS {len(v)} double"]
    lines += [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines.append(f"POLYGONS {len(f)} {4 * len(f)}")
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    atomic_write(path, lambda p: p.write_text("\n".join(lines) + "\n"), suffix=".vtk")
    return path


def write_lps_ply(path, mesh) -> Path:
    """An ASCII PLY of ``mesh`` (tracker frame, mm) in LPS, with the comment ``SPACE=LPS`` Slicer reads."""
    path = Path(path)
    v = _lps(mesh.vertices)
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    lines = ["ply", "format ascii 1.0", "comment SPACE=LPS", "comment carmnav, tracker frame as RAS, mm",
             f"element vertex {len(v)}", "property float x", "property float y", "property float z",
             f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    atomic_write(path, lambda p: p.write_text("\n".join(lines) + "\n"), suffix=".ply")
    return path


def write_detector_image(path, image, projector) -> Path:
    """NRRD of a detector image (rows, cols) at ``projector``'s pose: a 1-slice volume, voxel (i, j, 0) = pixel
    (u, v) = (column, row) at its point on the detector, spacing (column, row, 1) mm, directions the source
    frame's x, y, z, all in LPS (SimpleITK's physical space)."""
    import SimpleITK as sitk

    path = Path(path)
    img = np.asarray(image, dtype=np.float32)
    if img.shape != tuple(projector.size_px):
        raise InputError(f"{path.name}: image shape {img.shape} is not the detector's {tuple(projector.size_px)}")
    t = np.asarray(projector.tracker_from_source, dtype=float)
    s = sitk.GetImageFromArray(img[None])  # array (k, j, i) = (1, rows, cols)
    rs, cs = projector.pixel_spacing_mm
    s.SetSpacing((float(cs), float(rs), 1.0))
    s.SetOrigin(tuple(_lps(projector.pixel_to_detector([[0.0, 0.0]]))[0]))
    s.SetDirection(tuple((LPS_FROM_RAS[:3, :3] @ t[:3, :3]).ravel()))
    atomic_write(path, lambda p: sitk.WriteImage(s, str(p)), suffix=path.suffix or ".nrrd")
    return path


def cone_mesh(projector, shape: str = "rectangular", segments: int = 48):
    """The X-ray cone as a closed triangle mesh (:class:`carmnav.ct.Mesh`, tracker frame, mm): apex at the focal
    spot, base on the detector plane, bounded by the detector's outer pixel edges (``rectangular``) or the disc
    of the image intensifier (``circular``, radius: half the smaller detector side, centred on the principal
    point)."""
    from carmnav.ct import Mesh
    from carmnav.geometry import apply

    if shape == "rectangular":
        base = projector.detector_corners()
    elif shape == "circular":
        x0, x1, y0, y1 = projector.detector_extent_mm
        r = 0.5 * min(x1 - x0, y1 - y0)
        a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
        base = apply(projector.tracker_from_source,
                     np.column_stack([r * np.cos(a), r * np.sin(a), np.full(segments, projector.sdd_mm)]))
    else:
        raise InputError(f"cone shape must be rectangular or circular, got {shape!r}")
    n = len(base)
    apex = projector.source_position
    centre = base.mean(axis=0)
    v = np.vstack([apex, base, centre])
    sides = [[0, 1 + (i + 1) % n, 1 + i] for i in range(n)]
    cap = [[n + 1, 1 + i, 1 + (i + 1) % n] for i in range(n)]
    return Mesh(v, np.array(sides + cap), None, "tracker")


def box_mesh(tracker_from_box, lo, hi):
    """A box [lo, hi] (3-vectors, mm, in the box's frame) at ``tracker_from_box`` as a triangle mesh."""
    from carmnav.ct import Mesh
    from carmnav.geometry import apply

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    v = apply(tracker_from_box, lo + c * (hi - lo))
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    faces = [f for a, b, cc, d in quads for f in ((a, b, cc), (a, cc, d))]
    return Mesh(v, np.array(faces), None, "tracker")


def export_slicer(out_dir, plan: dict, volume=None, tracker_from_ct=None, skin=None, preview_factor: int = 2,
                  device=None) -> list[Path]:
    """Write one session for 3D Slicer into ``out_dir`` (created; existing files of the same names are replaced,
    inputs are never written): the plan's ``SourcePlanToTracker.tfm`` and ``BaseToTracker.tfm``, the X-ray
    cone (``cone.vtk``, ``cone.ply``) and the source and detector housings (``housings.vtk``) at the plan; with
    ``volume`` (a :class:`carmnav.ct.Volume`) and ``tracker_from_ct``: ``CtToTracker.tfm``, ``ct.nrrd`` (in the
    CT frame: put it under CtToTracker) and ``preview.nrrd`` (the DRR at the plan, on the detector, downsampled by
    ``preview_factor``); with ``skin`` (:class:`carmnav.ct.Mesh` in the CT frame): ``skin.vtk`` in the tracker
    frame. Returns the paths written."""
    from carmnav.ct import Mesh
    from carmnav.geometry import Projector

    out = ensure_folder(out_dir, "Slicer export folder")
    t_src = _rigid(plan["tracker_from_source"], "plan tracker_from_source")
    det = plan.get("detector") or {}
    if device is not None:
        proj = device.projector(t_src)
    elif det:
        proj = Projector(det["sdd_mm"], tuple(det["size_px"]), tuple(det["pixel_spacing_mm"]),
                         tuple(det.get("principal_point_px") or ()) or None, t_src)
    else:
        raise InputError("the plan has no detector geometry (\"detector\"); plan it again with this carmnav")
    shape = plan.get("cone", "rectangular")
    written = [write_slicer_transform(out / "SourcePlanToTracker.tfm", t_src)]
    if plan.get("tracker_from_base") is not None:
        written.append(write_slicer_transform(out / "BaseToTracker.tfm", plan["tracker_from_base"]))
    cone = cone_mesh(proj, shape if shape in ("rectangular", "circular") else "rectangular")
    written += [write_vtk_model(out / "cone.vtk", cone, "X-ray cone"), write_lps_ply(out / "cone.ply", cone)]
    half_u, half_v = 0.5 * proj.cols * proj.pixel_spacing_mm[1], 0.5 * proj.rows * proj.pixel_spacing_mm[0]
    src = box_mesh(t_src, [-110.0, -95.0, -190.0], [110.0, 95.0, 25.0])
    dbox = box_mesh(t_src, [-half_u, -half_v, proj.sdd_mm], [half_u, half_v, proj.sdd_mm + 110.0])
    both = Mesh(np.vstack([src.vertices, dbox.vertices]), np.vstack([src.faces, dbox.faces + len(src.vertices)]),
                None, "tracker")
    written.append(write_vtk_model(out / "housings.vtk", both, "source and detector housings (drawn sizes)"))
    if volume is not None and tracker_from_ct is not None:
        from carmnav.drr import render

        t_ct = _rigid(tracker_from_ct, "tracker_from_ct")
        written.append(write_slicer_transform(out / "CtToTracker.tfm", t_ct))
        from carmnav.ct import save_volume

        written.append(save_volume(volume, out / "ct.nrrd", compress=True))
        small = proj.downsampled(preview_factor) if preview_factor > 1 else proj
        written.append(write_detector_image(out / "preview.nrrd", render(volume, t_ct, small), small))
        if skin is not None:
            written.append(write_vtk_model(out / "skin.vtk", skin.transformed(t_ct, "tracker"), "skin"))
    return [Path(p) for p in written]
