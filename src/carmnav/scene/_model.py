"""The scene as plain data: parts (triangle meshes fixed in named frames) and the poses of those frames.

Frames are named ``tracker`` (the room), ``ct`` (``tracker_from_ct``), ``carm/<link>`` (the live C-arm, by
forward kinematics from q), ``ghost/<link>`` (the planned C-arm, when a plan exists), ``tracked/<link>`` (the
C-arm as a tracker reads it, when connected) and ``hand/<i>``. A part never
changes; posing the scene is computing :meth:`SceneModel.frames`. A front end (viser, a matplotlib snapshot,
3D Slicer) draws each part at ``frames()[part.frame]``. Lengths mm, angles rad, transforms ``tracker_from_<frame>``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import XRayCone, apply, invert, translation
from carmnav.kinematics import JOINT_KEYS, JOINT_NAMES, joints_to_user
from carmnav.scene import _shapes as S
from carmnav.scene._carm import CARM_COLORS, carm_parts

__all__ = ["Part", "PointCloud", "SceneModel", "LINK_FRAMES", "SCENE_VIEWS", "COLORS"]

LINK_FRAMES = ("base", "cart", "column", "lift", "swivel", "horizontal", "angular", "orbital", "source", "detector")
"""The C-arm's frames (``carmnav.kinematics.Device.frames``), each a scene frame ``carm/<name>``."""
SCENE_VIEWS = ("ap", "lateral", "oblique", "bullseye")
"""Views the scene's Plan control offers (``carmnav.planning.request_for_roi``; oblique: 20 deg; bullseye: the beam
along ``SceneModel.bullseye_axis_ct``, default the ROI's own AP principal axis, tilted at most 1 deg)."""
COLORS = {"skin": (235, 190, 160), "bone": (245, 240, 220), "roi": (60, 200, 90), "table": (110, 110, 120),
          "hand": (200, 150, 120), "cone_clear": (255, 210, 60), "cone_hit": (230, 40, 40), "ghost": (80, 200, 255),
          "tracked": (70, 210, 110),
          "appearance": (220, 180, 150), "points": (230, 170, 140)}
"""RGB (0-255) of the scene's parts that are not C-arm links (those are ``carmnav.scene.CARM_COLORS``)."""
_OBLIQUE_DEG = 20.0
_BULLSEYE_MAX_TILT_DEG = 1.0  # a hole seen end-on stays a circle (planning's default allows 10 deg)


@dataclass(frozen=True, eq=False)
class Part:
    """One solid of the scene.

    name : unique id ("carm/arm", "skin", "cone", ...); frame : the scene frame it is fixed in;
    vertices_mm : (V, 3) in that frame, mm; faces : (F, 3) int; color : RGB 0-255; opacity : 0-1;
    kind : "carm", "ghost", "tracked", "cone", "skin", "bone", "roi", "hand", "table" or "appearance".
    """

    name: str
    frame: str
    vertices_mm: np.ndarray
    faces: np.ndarray
    color: tuple[int, int, int]
    opacity: float = 1.0
    kind: str = "carm"


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Points drawn as points (the reconstruction's ``points.ply``): name, frame, points_mm (N, 3) in that frame,
    colors (N, 3) uint8 or None (then ``COLORS["points"]``)."""

    name: str
    frame: str
    points_mm: np.ndarray
    colors: np.ndarray | None = None


@dataclass
class SceneModel:
    """The operating room around a C-arm, renderer-independent. Mutable state: ``q``, ``ghost_q``, ``hands``.

    device : :class:`carmnav.kinematics.Device`; tracker_from_base : (4, 4) where its base frame 0 stands.
    q : (8,) live joints (mm, rad), inside the device limits.
    projector : the imager (its pose is set from q); default ``device.projector(np.eye(4))``.
    cone_shape : "circular" (image intensifier) or "rectangular" (flat panel).
    hands : list of :class:`carmnav.planning.Hand` (tracker frame); table : :class:`carmnav.planning.Table`.
    tracker_from_ct, drr_volume, labels : the CT's pose, a :class:`carmnav.drr.DRRVolume` for the preview and the
        label map (ROI picker, planning), each None when the session has no CT.
    ct_volume : the CT itself (:class:`carmnav.ct.Volume`, HU), the source of the physics X-ray's materials
        (:meth:`materials`); physics : a :class:`carmnav.xray.PhysicsModel` or None (:meth:`physics_model`);
        xray_materials : the HU materials kept (the CT's air, about 1 % over 50 cm, is left out).
    surface_points_mm, surface_normals : (N, 3) tracker frame, the patient surface the planner keeps clear.
    roi_name : the ROI label (planning and the highlighted box). missing : what the session lacked (messages).
    bullseye_axis_ct : (3,) the bull's-eye view's axis in the CT frame (a screw hole, a pedicle), or None: the
        ROI's AP principal axis (:meth:`bullseye_axis`). point_clouds : {name: :class:`PointCloud`} (drawn as points).
    plan_dict : the plan as a plan-file dictionary (``carmnav.planning.plan_to_dict`` or ``read_plan``), the source
        of the guidance target; ghost_base : "fixed" or "mobile", which of its joint targets the ghost shows.
    order_plan, base_first_check, motion_from_q : the collision check of the moves to the plan made from the
        joints ``motion_from_q`` (:meth:`update_motion`): ``carmnav.motion.plan_order``'s :class:`OrderPlan` and
        the :class:`PathCheck` of the plain base-first order; None until it is made (and after the plan changes).
    """

    device: object
    tracker_from_base: np.ndarray
    q: np.ndarray
    projector: object = None
    cone_shape: str = "circular"
    hands: list = field(default_factory=list)
    table: object = None
    tracker_from_ct: np.ndarray | None = None
    drr_volume: object = None
    labels: object = None
    surface_points_mm: np.ndarray | None = None
    surface_normals: np.ndarray | None = None
    roi_name: str | None = None
    missing: list = field(default_factory=list)
    ghost_q: np.ndarray | None = None
    plan: object = None
    tracked_q: np.ndarray | None = None
    tracking_problems: list = field(default_factory=list)
    parts: dict = field(default_factory=dict)
    point_clouds: dict = field(default_factory=dict)
    bullseye_axis_ct: np.ndarray | None = None
    plan_dict: dict | None = None
    ghost_base: str | None = None
    tube_radius_mm: float = 120.0
    detector_depth_mm: float = 100.0
    ct_volume: object = None
    physics: object = None
    xray_materials: tuple = ("soft_tissue", "bone")
    _materials: object = field(default=None, repr=False)
    order_plan: object = None
    base_first_check: object = None
    motion_from_q: np.ndarray | None = None

    def __post_init__(self):
        self.tracker_from_base = np.asarray(self.tracker_from_base, dtype=float)
        if self.projector is None:
            self.projector = self.device.projector(np.eye(4))
        self.q = self._checked_q(self.q)
        self._hand_geometry()
        for name, frame, v, f in carm_parts(self.device, self.projector, self.tube_radius_mm, self.detector_depth_mm):
            self.add_part(Part(f"carm/{name}", f"carm/{frame}", v, f, CARM_COLORS[name], 1.0, "carm"))
            self.add_part(Part(f"ghost/{name}", f"ghost/{frame}", v, f, COLORS["ghost"], 0.35, "ghost"))
            self.add_part(Part(f"tracked/{name}", f"tracked/{frame}", v, f, COLORS["tracked"], 0.5, "tracked"))
        cone = self.cone()
        if cone.kind == "circular":
            v, f = S.cone_fan([0, 0, 0], cone.centre_source, cone.radius_mm)
        else:
            v, f = S.pyramid([0, 0, 0], cone.corners_source)
        self.add_part(Part("cone", "carm/source", v, f, COLORS["cone_clear"], 0.3, "cone"))
        if self.table is not None:
            self.add_part(Part("table", "tracker", *S.box(self.table.min_mm, self.table.max_mm), COLORS["table"],
                               1.0, "table"))
        if self.roi_name is not None and self.labels is not None:
            self.set_roi(self.roi_name)

    # --- content -------------------------------------------------------------------------------------------------
    def add_part(self, part: Part) -> None:
        """Add (or replace) a part."""
        self.parts[part.name] = part

    def add_mesh(self, name: str, mesh, frame: str, kind: str, opacity: float = 1.0) -> None:
        """Add a :class:`carmnav.ct.Mesh` (vertices in ``frame``, e.g. "ct" or "tracker") as a part."""
        self.add_part(Part(name, frame, np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                           COLORS.get(kind, (200, 200, 200)), opacity, kind))

    def add_points(self, name: str, mesh, frame: str = "tracker") -> None:
        """Add the vertices of a :class:`carmnav.ct.Mesh` (a point cloud, its colours if any) as points."""
        colors = None if mesh.colors is None else np.asarray(mesh.colors, np.uint8)
        self.point_clouds[name] = PointCloud(name, frame, np.asarray(mesh.vertices, float), colors)

    def set_roi(self, name: str) -> None:
        """Highlight the labelled structure ``name``: its bounding box in the CT frame (and plan for it)."""
        from carmnav.ct import roi

        if self.labels is None:
            raise InputError("this scene has no label map: an ROI cannot be picked (add labels.nii.gz to the session)")
        r = roi(self.labels, name)
        half = 0.5 * float(np.max(np.linalg.norm(np.asarray(self.labels.ct_from_voxel)[:3, :3], axis=0)))
        self.roi_name = r.name
        self.add_part(Part("roi", "ct", *S.box(r.bbox_min_ct - half, r.bbox_max_ct + half), COLORS["roi"], 0.45,
                           "roi"))

    def roi_names(self) -> list[str]:
        """The label names the ROI picker offers (none without a label map)."""
        if self.labels is None:
            return []
        present = set(int(i) for i in self.labels.present())
        return [n for i, n in sorted(self.labels.names.items()) if i in present]

    def _hand_geometry(self) -> None:
        for i, h in enumerate(self.hands):
            v, f = S.capsule([0, 0, 0], h.p1_mm - h.p0_mm, max(h.radius_mm, 5.0))
            self.add_part(Part(f"hand/{i}", f"hand/{i}", v, f, COLORS["hand"], 1.0, "hand"))

    # --- state -----------------------------------------------------------------------------------------------------
    def _checked_q(self, q) -> np.ndarray:
        q = np.array(q, dtype=float)
        if q.shape != (8,) or not np.all(np.isfinite(q)):
            raise InputError(f"joints must be 8 finite numbers ({', '.join(JOINT_NAMES)}), got {q.tolist()}")
        if not self.device.within_limits(q):
            bad = [k for k, v, lo, hi in zip(JOINT_KEYS, joints_to_user(q), joints_to_user(self.device.lower),
                                             joints_to_user(self.device.upper), strict=True) if not lo <= v <= hi]
            raise InputError(f"joints outside the {self.device.name} limits: {', '.join(bad)}")
        return q

    def set_joints(self, q) -> None:
        """Set the live joints q (8,), mm and rad; refused (InputError) outside the device limits."""
        self.q = self._checked_q(q)

    def set_joint(self, index: int, value: float) -> None:
        """Set one joint (mm or rad), clipped into its limits (a slider at its end)."""
        q = self.q.copy()
        q[index] = np.clip(float(value), self.device.lower[index], self.device.upper[index])
        self.q = q

    def set_tracked(self, q, problems=()) -> None:
        """The C-arm's pose as the tracker reads it (8,) (mm, rad; ``carmnav.tracking.read_carm``), or None when
        the reading is incomplete; ``problems`` (the reading's) become warnings."""
        self.tracked_q = None if q is None else np.array(q, dtype=float).reshape(8)
        self.tracking_problems = list(problems)

    def set_hand(self, index: int, p0_mm) -> None:
        """Move hand ``index`` rigidly so that its first point is at ``p0_mm`` (tracker frame)."""
        from carmnav.planning import Hand

        h = self.hands[index]
        p0 = np.asarray(p0_mm, dtype=float)
        self.hands[index] = Hand(p0, p0 + (h.p1_mm - h.p0_mm), h.radius_mm, h.name)

    # --- poses ---------------------------------------------------------------------------------------------------
    def link_frames(self, q=None) -> dict[str, np.ndarray]:
        """tracker_from_<link> (4, 4) of every C-arm link at q (default: the live joints)."""
        fr = self.device.frames(self.q if q is None else q)
        return {k: self.tracker_from_base @ fr[k] for k in LINK_FRAMES}

    def frames(self) -> dict[str, np.ndarray]:
        """tracker_from_<frame> of every scene frame: tracker, ct (when a CT is loaded), carm/<link>, ghost/<link>
        (when a plan exists), tracked/<link> (when a tracker reading exists) and hand/<i>."""
        out = {"tracker": np.eye(4)}
        if self.tracker_from_ct is not None:
            out["ct"] = np.asarray(self.tracker_from_ct, dtype=float)
        out.update({f"carm/{k}": v for k, v in self.link_frames().items()})
        if self.ghost_q is not None:
            out.update({f"ghost/{k}": v for k, v in self.link_frames(self.ghost_q).items()})
        if self.tracked_q is not None:
            out.update({f"tracked/{k}": v for k, v in self.link_frames(self.tracked_q).items()})
        for i, h in enumerate(self.hands):
            out[f"hand/{i}"] = translation(h.p0_mm)
        return out

    def tracker_from_source(self, q=None) -> np.ndarray:
        """The source pose (4, 4) at q (default: the live joints): ``tracker_from_base @ device.fk(q)``."""
        return self.tracker_from_base @ self.device.fk(self.q if q is None else q)

    def live_projector(self):
        """The imager posed at the live joints."""
        return self.projector.with_pose(self.tracker_from_source())

    def cone(self) -> XRayCone:
        """The X-ray cone (tracker frame) at the live joints."""
        return XRayCone.from_projector(self.live_projector(), self.cone_shape)

    # --- checks ----------------------------------------------------------------------------------------------------
    def hand_clearances_mm(self) -> list[float]:
        """Per hand, the distance (mm) of its capsule to the live cone: the signed distance of its axis points to
        the cone minus its radius (negative: the hand is in the beam)."""
        cone = self.cone()
        return [float(np.min(cone.signed_distance(h.samples(15))) - h.radius_mm) for h in self.hands]

    def hands_in_beam(self) -> list[bool]:
        """True for each hand inside the live cone."""
        return [c < 0 for c in self.hand_clearances_mm()]

    def collision_clearances_mm(self) -> dict[str, float]:
        """Clearances (mm, negative: overlap) of the tube housing (sphere of ``tube_radius_mm``) and the detector
        housing (box ``detector_depth_mm`` behind the detector, sampled 9 x 9 per face for the table) to the patient
        surface points and the table box."""
        t_src = self.tracker_from_source()
        out = {}
        x0, x1, y0, y1 = self.projector.detector_extent_mm
        sdd = self.projector.sdd_mm
        lo, hi = np.array([x0, y0, sdd]), np.array([x1, y1, sdd + self.detector_depth_mm])
        if self.surface_points_mm is not None and len(self.surface_points_mm):
            p = np.asarray(self.surface_points_mm, dtype=float)
            out["tube_to_surface"] = float(np.min(np.linalg.norm(p - t_src[:3, 3], axis=1)) - self.tube_radius_mm)
            ps = apply(invert(t_src), p)
            d = np.maximum(np.maximum(lo - ps, ps - hi), 0.0)
            out["detector_to_surface"] = float(np.min(np.linalg.norm(d, axis=1)))
        if self.table is not None:
            out["tube_to_table"] = float(self.table.distance(t_src[:3, 3])[0] - self.tube_radius_mm)
            out["detector_to_table"] = float(np.min(self.table.distance(apply(t_src, _box_surface(lo, hi)))))
        return out

    def warnings(self) -> list[str]:
        """Plain-language warnings: hands in the beam, housings touching the patient or the table, what is missing."""
        w = [f"{h.name} is in the X-ray beam ({-c:.0f} mm inside)" for h, c in
             zip(self.hands, self.hand_clearances_mm(), strict=True) if c < 0]
        w += [f"collision: {k.replace('_', ' ')} ({-v:.0f} mm overlap)" for k, v in
              self.collision_clearances_mm().items() if v < 0]
        w += [f"collision: {m}" for m in self.motion_warnings()]
        w += [f"tracking: {p}" for p in self.tracking_problems]
        w += [f"missing: {m}" for m in self.missing]
        return w

    # --- images ----------------------------------------------------------------------------------------------------
    def preview(self, factor: int = 4) -> np.ndarray | None:
        """The DRR (line integrals, float32 (rows, cols)) at the live pose, ``projector.downsampled(factor)``;
        outside an image intensifier's disc 0. None without a CT."""
        if self.drr_volume is None or self.tracker_from_ct is None:
            return None
        from carmnav.drr import render

        proj = self.live_projector().downsampled(factor)
        img = render(self.drr_volume, self.tracker_from_ct, proj)
        return np.where(self._field(proj), img, 0.0).astype(np.float32)

    def physics_model(self):
        """The :class:`carmnav.xray.PhysicsModel` of the "X-ray" button: ``physics`` when set, else 80 kVp with
        3 mm Al, 1 mAs, convolution scatter behind the grid, and the image intensifier (``"ii"``) for a circular
        cone or the CsI flat panel (``"csi"``) for a rectangular one."""
        if self.physics is not None:
            return self.physics
        from carmnav.xray import PhysicsModel, tube_spectrum

        return PhysicsModel(spectrum=tube_spectrum(80.0, filter_mm_al=3.0), mas=1.0,
                            detector="ii" if self.cone_shape == "circular" else "csi")

    def materials(self):
        """The CT split into materials for the physics X-ray (:func:`carmnav.xray.decompose` of ``ct_volume``
        with ``xray_materials``), made on the first call and kept. None without the HU volume."""
        if self.ct_volume is None:
            return None
        if self._materials is None:
            from carmnav.xray import decompose

            self._materials = decompose(self.ct_volume, materials=self.xray_materials)
        return self._materials

    def xray(self, factor: int = 2, seed: int = 0):
        """A physical exposure at the live pose (:func:`carmnav.xray.simulate_physics` of :meth:`materials` with
        :meth:`physics_model`: spekpy spectrum, NIST attenuation so beam hardening, scatter and grid, the detector's
        noise and blur) at ``projector.downsampled(factor)``. Returns the :class:`carmnav.xray.PhysicsXRay`
        (``log``: the flat-field-corrected log image, ``intensity`` in DU), its images 0 outside an image
        intensifier's disc. None without a CT (the HU volume and its pose)."""
        mats = self.materials()
        if mats is None or self.tracker_from_ct is None:
            return None
        from dataclasses import replace

        from carmnav.xray import simulate_physics

        proj = self.live_projector().downsampled(factor)
        shot = simulate_physics(mats, self.tracker_from_ct, proj, self.physics_model(), rng=seed, method="fast")
        inside = self._field(proj)
        return replace(shot, intensity=np.where(inside, shot.intensity, 0).astype(np.float32),
                       log=np.where(inside, shot.log, 0).astype(np.float32))

    def _field(self, proj) -> np.ndarray:
        if self.cone_shape != "circular":
            return np.ones(proj.size_px, dtype=bool)
        cone = XRayCone.from_projector(proj, "circular")
        xy = proj.pixel_to_detector_source(proj.pixel_grid().reshape(-1, 2))[:, :2]
        return (np.hypot(xy[:, 0], xy[:, 1]) <= cone.radius_mm).reshape(proj.size_px)

    # --- planning and guidance -----------------------------------------------------------------------------------
    def plan_request(self, view: str = "ap", near_mm: float = 300.0, far_mm: float = 450.0):
        """The :class:`carmnav.planning.PlanRequest` for ``view`` (one of SCENE_VIEWS) of the scene's ROI, with its
        hands, surface and table, from the live joints with the base where it stands."""
        from carmnav.planning import request_for_roi

        if self.labels is None or self.tracker_from_ct is None or self.roi_name is None:
            raise InputError("planning needs a CT with labels and an ROI (pick one); this scene has none")
        if view not in SCENE_VIEWS:
            raise InputError(f"unknown view {view!r}; use one of {', '.join(SCENE_VIEWS)}")
        extra = {"angle_deg": _OBLIQUE_DEG} if view == "oblique" else {}
        if view == "bullseye":  # the beam along the axis, tilted at most _BULLSEYE_MAX_TILT_DEG (not the usual 10)
            extra = {"axis_ct": self.bullseye_axis(), "max_shift_rad": np.radians(_BULLSEYE_MAX_TILT_DEG)}
        return request_for_roi(self.labels, self.roi_name, self.tracker_from_ct, self.device.projector(np.eye(4)),
                               view=view, hands=list(self.hands), surface_points_mm=self.surface_points_mm,
                               surface_normals=self.surface_normals, table=self.table, near_mm=near_mm,
                               far_mm=far_mm, device=self.device, tracker_from_base=self.tracker_from_base,
                               current_q=self.q, **extra)

    def bullseye_axis(self) -> np.ndarray:
        """The bull's-eye axis (3,) in the CT frame, unit: ``bullseye_axis_ct``, else the ROI's principal axis
        nearest the CT's anterior direction (``carmnav.planning.anatomical_axes``), pointing posterior (the beam
        of the AP view: source on the anterior side)."""
        if self.bullseye_axis_ct is not None:
            a = np.asarray(self.bullseye_axis_ct, dtype=float).reshape(3)
            n = float(np.linalg.norm(a))
            if not np.isfinite(n) or n < 1e-9:
                raise InputError(f"the bull's-eye axis must be a non-zero 3-vector, got {a.tolist()}")
            return a / n
        from carmnav.ct import roi
        from carmnav.planning import anatomical_axes

        if self.labels is None or self.roi_name is None:
            raise InputError("a bull's-eye view needs an ROI (pick one) or an axis")
        return -anatomical_axes(roi(self.labels, self.roi_name).axes_ct)["anterior"]

    def run_plan(self, view: str = "ap", method: str = "optimal"):
        """Plan ``view`` (:func:`carmnav.planning.plan_view`) and show it as the ghost C-arm: the fixed-base joints
        when they reach the pose, else the mobile-base ones. Returns the Plan; raises PlanningError when no pose
        satisfies the constraints (the ghost is then cleared)."""
        from carmnav.planning import plan_view

        self.clear_plan()
        plan = plan_view(self.plan_request(view), method=method, cone=self.cone_shape)
        self.set_plan(plan, {"roi": self.roi_name, "view": view})
        return plan

    def set_plan(self, plan, inputs: dict | None = None) -> None:
        """Show ``plan`` (a :class:`carmnav.planning.Plan`) as the ghost: its fixed-base joints when they reach the
        pose, else the mobile-base ones (no ghost when neither does); it becomes the guidance target."""
        from carmnav.planning import plan_to_dict

        self.clear_plan()
        for base in ("fixed", "mobile"):
            j = getattr(plan, f"joints_{base}_base")
            if j is not None and j["reachable"]:
                self.ghost_q, self.ghost_base = np.asarray(j["q"], dtype=float), base
                break
        self.plan = plan
        self.plan_dict = plan_to_dict(plan, inputs=inputs)

    def clear_plan(self) -> None:
        """Remove the ghost (and the guidance target)."""
        self.ghost_q, self.plan, self.plan_dict, self.ghost_base = None, None, None, None
        self.set_motion(None, None, None)

    def guidance_state(self, frame=None, now_s: float | None = None, tolerances=None):
        """The :class:`carmnav.guidance.GuidanceState` from the live joints to the plan, as ``carmnav guide``
        computes it (:class:`carmnav.guidance.Guide`, target :func:`carmnav.guidance.target_from_plan` of
        ``plan_dict`` with the ghost's base, default :class:`carmnav.guidance.Tolerances`, arm targets retargeted
        from the measured base, the joint order :meth:`guide_order`: base first, then the arm in the collision-free
        order once :meth:`update_motion` found one). ``frame`` : a tracker frame (``carmnav.tracking.TrackerFrame``)
        read at ``now_s`` (s, the frame's clock); None: a noise-free frame of the live joints ``q`` (the sliders) from
        :class:`carmnav.tracking.SimulatedTracker`. None without a plan with reachable joint targets."""
        if self.plan_dict is None or self.ghost_base is None:
            return None
        from carmnav.guidance import Guide, target_from_plan

        target = target_from_plan(self.plan_dict, self.ghost_base, self.device)
        guide = Guide(target, self.device, tolerances, order=self.guide_order())
        if frame is None:
            from carmnav.tracking import SimulatedTracker

            trk = SimulatedTracker(self.device, target.tracker_from_base, self.q, noise_mm=0.0, latency_s=0.0,
                                   occluded_orbital_deg=())
            frame, now_s = trk.frame(0), 0.0
        return guide.update(frame, frame.timestamp_s if now_s is None else now_s)

    def guidance_target_q(self) -> np.ndarray | None:
        """The joints (8,) (mm, rad) guidance drives to: the plan's for the ghost's base
        (:func:`carmnav.guidance.target_from_plan`); None without a plan with reachable joint targets."""
        if self.plan_dict is None or self.ghost_base is None:
            return None
        from carmnav.guidance import target_from_plan

        return target_from_plan(self.plan_dict, self.ghost_base, self.device).q.copy()

    def plan_motion(self, q=None, target_q=None, environment=None, margin_mm: float = 20.0, step_mm: float = 10.0):
        """The collision check of the moves from ``q`` (default the live joints) to ``target_q`` (default
        :meth:`guidance_target_q`), one joint at a time: ``(carmnav.motion.plan_order(device, q, target_q,
        environment), the PathCheck of carmnav.motion.BASE_FIRST_ORDER)`` in ``environment`` (default
        ``carmnav.motion.environment_from_scene(self)``: the table, the skin or appearance mesh, the hands), with
        ``margin_mm`` and ``step_mm`` as :func:`carmnav.motion.check_path`. Nothing is stored
        (:meth:`set_motion`). None without a guidance target."""
        from carmnav.motion import BASE_FIRST_ORDER, check_path, environment_from_scene, plan_order

        q = self.q.copy() if q is None else np.asarray(q, dtype=float)
        target_q = self.guidance_target_q() if target_q is None else np.asarray(target_q, dtype=float)
        if target_q is None:
            return None
        env = environment_from_scene(self) if environment is None else environment
        op = plan_order(self.device, q, target_q, env, margin_mm=margin_mm, step=step_mm)
        if op.order == tuple(BASE_FIRST_ORDER) and op.check is not None:
            base = op.check
        else:
            base = check_path(self.device, q, target_q, BASE_FIRST_ORDER, env, margin_mm=margin_mm, step=step_mm)
        return op, base

    def set_motion(self, q, order_plan, base_first_check) -> None:
        """Keep a :meth:`plan_motion` result made from the joints ``q`` (None: forget it)."""
        self.motion_from_q = None if q is None else np.array(q, dtype=float)
        self.order_plan, self.base_first_check = order_plan, base_first_check

    def update_motion(self, q=None, **kwargs) -> None:
        """:meth:`plan_motion` from ``q`` (default the live joints), kept for the guidance order and warnings."""
        q = self.q.copy() if q is None else np.asarray(q, dtype=float)
        res = self.plan_motion(q, **kwargs)
        self.set_motion(*((None, None, None) if res is None else (q, *res)))

    def guide_order(self) -> tuple:
        """The joint order guidance follows: the collision-free one of :meth:`update_motion` when one was found,
        else ``carmnav.guidance.BASE_FIRST_ORDER`` (the base, then the arm in chain order)."""
        if self.order_plan is not None and self.order_plan.order is not None:
            return tuple(self.order_plan.order)
        from carmnav.guidance import BASE_FIRST_ORDER

        return tuple(BASE_FIRST_ORDER)

    def motion_warnings(self) -> list[str]:
        """The path warnings of the last :meth:`update_motion`: no clear order (its reason), or the base-first
        order colliding (``PathCheck.message()``) while another order is clear."""
        op, base = self.order_plan, self.base_first_check
        if op is None:
            return []
        if op.order is None:
            return [f"no collision-free joint order to the plan: {op.reason}"]
        if base is not None and not base.clear:
            return [f"base-first path: {base.message()}; follow the panel's order"]
        return []

    def remaining_moves(self, frame=None, now_s: float | None = None) -> list[dict]:
        """The guidance moves (:meth:`guidance_state`) still to make, in the guidance order (:meth:`guide_order`):
        ``{"joint": key, "delta": remaining, "unit": "mm" or "deg", "tolerance": ...}`` for each joint outside its
        tolerance. Empty without a plan or when guidance is stopped (no usable tracking)."""
        st = self.guidance_state(frame, now_s)
        if st is None:
            return []
        return [{"joint": m.joint, "delta": m.remaining, "unit": m.unit, "tolerance": m.tolerance}
                for m in st.moves if not m.within]

    def status(self) -> dict:
        """A JSON-ready summary: joints (user units), source pose, hand clearances, collisions, plan, moves,
        warnings."""
        out = {"joints": dict(zip(JOINT_KEYS, joints_to_user(self.q).tolist(), strict=True)),
               "tracker_from_source": self.tracker_from_source().tolist(),
               "hand_clearance_mm": self.hand_clearances_mm(), "hands_in_beam": self.hands_in_beam(),
               "collision_clearance_mm": self.collision_clearances_mm(), "roi": self.roi_name,
               "ghost": self.ghost_q is not None, "tracked": self.tracked_q is not None,
               "moves": self.remaining_moves(), "warnings": self.warnings(),
               "guidance": None if self.ghost_base is None else self.guidance_state().message,
               "missing": list(self.missing)}
        if self.plan is not None:
            out["plan"] = {"mode": self.plan.mode, "distance_mm": float(self.plan.distance_mm),
                           "tilt_deg": float(np.degrees(self.plan.tilt_rad)),
                           "tracker_from_source": np.asarray(self.plan.tracker_from_source).tolist()}
        return out


def _box_surface(lo, hi, n: int = 9) -> np.ndarray:
    """(6 n^2, 3) points on the faces of the box lo-hi."""
    t = np.linspace(0.0, 1.0, n)
    a, b = np.meshgrid(t, t, indexing="ij")
    a, b = a.ravel(), b.ravel()
    pts = []
    for axis in range(3):
        o1, o2 = [i for i in range(3) if i != axis]
        for side in (lo[axis], hi[axis]):
            p = np.empty((len(a), 3))
            p[:, axis] = side
            p[:, o1] = lo[o1] + a * (hi[o1] - lo[o1])
            p[:, o2] = lo[o2] + b * (hi[o2] - lo[o2])
            pts.append(p)
    return np.vstack(pts)
