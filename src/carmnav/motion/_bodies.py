"""Collision bodies: the C-arm's links (the scene's solids, posed by forward kinematics) and the room's obstacles
(table, patient surface, hands), with distance queries by python-fcl (imported here, on first use).

Every obstacle is fixed in the tracker frame (mm). A C-arm link is a closed triangle mesh fixed in a frame of
:meth:`carmnav.kinematics.Device.frames` (``base_from_<link>``, from :func:`carmnav.scene.carm_parts`), so its
pose at joints q is ``tracker_from_base @ device.frames(q)[link]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.errors import InputError

__all__ = ["Obstacle", "Environment", "box_obstacle", "mesh_obstacle", "capsule_obstacle", "table_obstacle",
           "hand_obstacle", "environment_from_scene", "obstacle_distance", "CARM_LINK_PARTS"]

CARM_LINK_PARTS = ("cart", "column", "carriage", "arm", "holder", "c", "tube", "detector")
"""The C-arm parts (``carmnav.scene.carm_parts``) that are checked against the obstacles."""


def _fcl():
    try:
        import fcl
    except ImportError as exc:  # pragma: no cover - the motion extra installs it
        raise InputError("collision checking needs python-fcl: pip install 'carmnav[motion]'") from exc
    return fcl


def _bvh(vertices_mm, faces):
    fcl = _fcl()
    v = np.ascontiguousarray(vertices_mm, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"a collision mesh needs (V, 3) vertices and (F, 3) faces, got {v.shape} and {f.shape}")
    m = fcl.BVHModel()
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    return m


@dataclass(eq=False)
class Obstacle:
    """A fixed solid in the tracker frame.

    name : unique id ("table", "skin", "hand/0", ...); geometry : an fcl geometry in its own frame;
    tracker_from_body : (4, 4) its pose; lo_mm, hi_mm : (3,) its axis-aligned bounds in the tracker frame (a
    cheap lower bound on distances); inside : optional callable ``p_tracker (N, 3) -> bool (N,)`` telling points
    inside a closed surface (a mesh's distance is to its surface, so a body wholly inside it needs this test);
    anchor_mm : (3,) a point of the body (tracker frame), tested against another body's ``inside``.
    """

    name: str
    geometry: object
    tracker_from_body: np.ndarray
    lo_mm: np.ndarray
    hi_mm: np.ndarray
    inside: object = None
    anchor_mm: np.ndarray | None = None
    _obj: object = field(default=None, repr=False)

    def collision_object(self):
        """The fcl CollisionObject at its pose (built once)."""
        if self._obj is None:
            fcl = _fcl()
            t = np.asarray(self.tracker_from_body, float)
            self._obj = fcl.CollisionObject(self.geometry, fcl.Transform(t[:3, :3], t[:3, 3]))
        return self._obj


def box_obstacle(name: str, min_mm, max_mm) -> Obstacle:
    """A solid axis-aligned box from ``min_mm`` (3,) to ``max_mm`` (3,), tracker frame."""
    lo, hi = np.asarray(min_mm, float).reshape(3), np.asarray(max_mm, float).reshape(3)
    if np.any(hi <= lo):
        raise InputError(f"box {name!r}: max {hi.tolist()} must exceed min {lo.tolist()} on every axis")
    t = np.eye(4)
    t[:3, 3] = (lo + hi) / 2
    return Obstacle(name, _fcl().Box(*(hi - lo)), t, lo, hi, anchor_mm=(lo + hi) / 2)


def table_obstacle(table) -> Obstacle:
    """The patient table (:class:`carmnav.planning.Table`, tracker frame) as a solid box."""
    return box_obstacle("table", table.min_mm, table.max_mm)


def capsule_obstacle(name: str, p0_mm, p1_mm, radius_mm: float) -> Obstacle:
    """A solid capsule: segment p0-p1 (tracker frame, mm) swept by a ball of ``radius_mm`` (> 0)."""
    from carmnav.scene._shapes import _frame_along

    p0, p1 = np.asarray(p0_mm, float).reshape(3), np.asarray(p1_mm, float).reshape(3)
    r = float(radius_mm)
    if not r > 0:
        raise InputError(f"capsule {name!r}: radius must be > 0 mm, got {radius_mm}")
    d = p1 - p0
    length = float(np.linalg.norm(d))
    t = np.eye(4)
    t[:3, 3] = (p0 + p1) / 2
    if length > 0:
        t[:3, :3] = _frame_along(d / length)  # local z along the segment
    return Obstacle(name, _fcl().Capsule(r, length), t, np.minimum(p0, p1) - r, np.maximum(p0, p1) + r,
                    anchor_mm=p0)


def hand_obstacle(hand, index: int = 0, min_radius_mm: float = 5.0) -> Obstacle:
    """A hand (:class:`carmnav.planning.Hand`, tracker frame) as a solid capsule (radius at least
    ``min_radius_mm``, as the scene draws it)."""
    return capsule_obstacle(f"hand/{index}", hand.p0_mm, hand.p1_mm, max(float(hand.radius_mm), min_radius_mm))


def mesh_obstacle(name: str, vertices_mm, faces, tracker_from_mesh=None, closed: bool = True) -> Obstacle:
    """A triangle mesh (vertices in its own frame, mm; e.g. the skin in the CT frame with ``tracker_from_mesh =
    tracker_from_ct``). ``closed``: the mesh bounds a solid (outward counter-clockwise faces, as carmnav's
    isosurfaces), so points inside it count as colliding (tested by the outward normal of the nearest vertex)."""
    from carmnav.geometry import apply

    t = np.eye(4) if tracker_from_mesh is None else np.asarray(tracker_from_mesh, float)
    v = np.asarray(vertices_mm, float)
    f = np.asarray(faces)
    p = apply(t, v)
    inside = _inside_test(p, f) if closed else None
    return Obstacle(name, _bvh(v, f), t, p.min(axis=0), p.max(axis=0), inside, anchor_mm=p[0])


def _inside_test(p_tracker: np.ndarray, faces: np.ndarray):
    from scipy.spatial import cKDTree

    fn = np.cross(p_tracker[faces[:, 1]] - p_tracker[faces[:, 0]], p_tracker[faces[:, 2]] - p_tracker[faces[:, 0]])
    vn = np.zeros_like(p_tracker)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    tree = cKDTree(p_tracker)
    lo, hi = p_tracker.min(axis=0), p_tracker.max(axis=0)

    def inside(q):
        q = np.atleast_2d(q)
        _, i = tree.query(q)
        inb = np.all((q >= lo) & (q <= hi), axis=1)
        return inb & (np.einsum("ij,ij->i", q - p_tracker[i], vn[i]) < 0)

    return inside


@dataclass(eq=False)
class Environment:
    """The room a C-arm moves in: where its base frame stands and the obstacles to keep clear of.

    tracker_from_base : (4, 4) the C-arm's base frame 0 in the tracker frame (joint base_x = base_y = yaw = 0).
    obstacles : list of :class:`Obstacle` (tracker frame).
    projector : the imager (detector extent) for the detector housing; default ``device.projector(np.eye(4))``.
    tube_radius_mm, detector_depth_mm : the housings, as :class:`carmnav.scene.SceneModel` draws them.
    parts : which C-arm parts to check (default :data:`CARM_LINK_PARTS`).
    """

    tracker_from_base: np.ndarray
    obstacles: list
    projector: object = None
    tube_radius_mm: float = 120.0
    detector_depth_mm: float = 100.0
    parts: tuple = CARM_LINK_PARTS

    def __post_init__(self):
        self.tracker_from_base = np.asarray(self.tracker_from_base, dtype=float)
        if self.tracker_from_base.shape != (4, 4):
            raise InputError(f"tracker_from_base must be 4 x 4, got {self.tracker_from_base.shape}")
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise InputError(f"obstacle names must be unique, got {names}")
        self._links = {}

    def carm_links(self, device) -> list[tuple[str, str, np.ndarray, object]]:
        """``(part, link frame, vertices_mm (V, 3) in the link frame, fcl BVH)`` of the checked C-arm parts of
        ``device`` (the scene's solids, :func:`carmnav.scene.carm_parts`), built once per device."""
        key = id(device)
        if key not in self._links:
            from carmnav.scene import carm_parts

            proj = self.projector if self.projector is not None else device.projector(np.eye(4))
            parts = carm_parts(device, proj, self.tube_radius_mm, self.detector_depth_mm)
            unknown = set(self.parts) - {p[0] for p in parts}
            if unknown:
                raise InputError(f"unknown C-arm parts {sorted(unknown)}; use some of {[p[0] for p in parts]}")
            self._links[key] = (device, [(n, fr, np.asarray(v, float), _bvh(v, f)) for n, fr, v, f in parts
                                         if n in self.parts])
        return self._links[key][1]


def environment_from_scene(model, skin: bool = True, hands: bool = True, table: bool = True) -> Environment:
    """The :class:`Environment` of a :class:`carmnav.scene.SceneModel`: its base pose, table, skin (or
    appearance-model) mesh and hands, with its housing sizes."""
    obs = []
    if table and model.table is not None:
        obs.append(table_obstacle(model.table))
    if skin:
        frames = model.frames()
        for name in ("skin", "appearance"):
            part = model.parts.get(name)
            if part is not None and part.frame in frames:
                obs.append(mesh_obstacle(name, part.vertices_mm, part.faces, frames[part.frame]))
                break
    if hands:
        obs += [hand_obstacle(h, i) for i, h in enumerate(model.hands)]
    return Environment(model.tracker_from_base, obs, model.projector, model.tube_radius_mm, model.detector_depth_mm)


def obstacle_distance(a: Obstacle, b: Obstacle) -> float:
    """The distance (mm) between two obstacles by python-fcl; 0 when they touch, overlap, or one lies inside the
    other's closed surface."""
    fcl = _fcl()
    d = max(float(fcl.distance(a.collision_object(), b.collision_object(), fcl.DistanceRequest(),
                               fcl.DistanceResult())), 0.0)
    if d > 0:
        for outer, inner in ((a, b), (b, a)):
            if outer.inside is None or inner.anchor_mm is None:
                continue
            if bool(outer.inside(inner.anchor_mm[None])[0]):
                return 0.0
    return d
