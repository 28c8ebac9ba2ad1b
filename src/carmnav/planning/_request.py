"""What the planner is asked: the ROI and beam, the distance range, hands, obstacles, the imager and device."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.errors import InputError

__all__ = ["Hand", "Table", "PlanRequest", "PlanningError"]


class PlanningError(InputError):
    """The request cannot be planned: the message names the constraint that failed and by how much."""


def _vec3(v, name: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise PlanningError(f"{name} must be 3 numbers (mm, tracker frame), got {v!r}") from None
    if not np.all(np.isfinite(a)):
        raise PlanningError(f"{name} contains NaN or infinite values: {a.tolist()}")
    return a


@dataclass(frozen=True)
class Hand:
    """A hand (and optionally forearm) as a capsule in the tracker frame: segment p0-p1 with ``radius_mm``.

    A point hand has p1 = p0 (the default) and radius 0.
    """

    p0_mm: np.ndarray
    p1_mm: np.ndarray | None = None
    radius_mm: float = 0.0
    name: str = "hand"

    def __post_init__(self):
        object.__setattr__(self, "p0_mm", _vec3(self.p0_mm, f"{self.name} position"))
        p1 = self.p0_mm if self.p1_mm is None else _vec3(self.p1_mm, f"{self.name} end")
        object.__setattr__(self, "p1_mm", p1)
        if not (np.isfinite(self.radius_mm) and self.radius_mm >= 0):
            raise PlanningError(f"{self.name} radius must be >= 0 mm, got {self.radius_mm}")

    def samples(self, n: int = 7) -> np.ndarray:
        """(n, 3) points along the capsule's axis (one point for a point hand)."""
        if np.allclose(self.p0_mm, self.p1_mm):
            return self.p0_mm[None]
        t = np.linspace(0.0, 1.0, n)[:, None]
        return (1 - t) * self.p0_mm + t * self.p1_mm


@dataclass(frozen=True)
class Table:
    """The patient table as an axis-aligned box in the tracker frame (mm)."""

    min_mm: np.ndarray
    max_mm: np.ndarray

    def __post_init__(self):
        lo, hi = _vec3(self.min_mm, "table min"), _vec3(self.max_mm, "table max")
        if np.any(hi <= lo):
            raise PlanningError(f"table box max {hi.tolist()} must exceed min {lo.tolist()} on every axis")
        object.__setattr__(self, "min_mm", lo)
        object.__setattr__(self, "max_mm", hi)

    def distance(self, p) -> np.ndarray:
        """Distance (N,), mm, from points (N, 3) to the box (0 inside)."""
        p = np.atleast_2d(p)
        d = np.maximum(np.maximum(self.min_mm - p, p - self.max_mm), 0.0)
        return np.linalg.norm(d, axis=-1)


@dataclass(frozen=True)
class PlanRequest:
    """A planning request, everything in the tracker frame (mm, rad).

    roi_centre_mm : (3,) the point the central beam must pass through.
    beam_direction : (3,) the wanted central-beam direction (source towards detector); normalised here.
    projector : carmnav.geometry.Projector, the imager (its pose is ignored: the planner sets it).
    near_mm, far_mm : allowed source-to-ROI-centre distances.
    hands : hands to keep out of the beam by ``margin_mm``.
    surface_points_mm, surface_normals : (N, 3) patient surface samples (appearance model) and outward normals,
        or None; used for hand-inside-patient checks and detector/source collisions.
    table : the table box, or None.
    max_shift_rad : the largest beam tilt away from ``beam_direction`` (the paper: 10 deg).
    roll_rad : image roll to use (the default method may change it when ``optimise_roll``).
    detector_clearance_mm, source_clearance_mm : minimum distance of the detector housing and the tube housing
        (a sphere of ``tube_radius_mm`` about the focal spot) to the surface and table.
    weights : cost weights: "alara" (source distance below far), "tilt" (beam off the wanted direction),
        "roll" (roll change).
    device, current_q, tracker_from_base : the C-arm (a carmnav.kinematics Device), its joints now (default: home)
        and where its base frame 0 is in the tracker, for reachability and joint targets; optional.
    reach : which kinematics must reach the pose: "mobile" (8 joints, default), "fixed" (base stays) or "none".
    environment : a :class:`carmnav.motion.Environment` (the C-arm's obstacles: table, patient surface, hands),
        or None. When given (with a device), a pose counts as reachable only when a base-first joint order moves
        the C-arm from ``current_q`` to its joint targets keeping ``path_margin_mm`` along the whole path
        (:func:`carmnav.motion.plan_order`, sampled every ``path_step_mm`` of C-arm motion); the plan records
        that order (``Plan.motion``).
    """

    roi_centre_mm: np.ndarray
    beam_direction: np.ndarray
    projector: object
    near_mm: float = 500.0
    far_mm: float = 800.0
    hands: tuple[Hand, ...] = ()
    margin_mm: float = 20.0
    surface_points_mm: np.ndarray | None = None
    surface_normals: np.ndarray | None = None
    table: Table | None = None
    max_shift_rad: float = np.deg2rad(10.0)
    roll_rad: float = 0.0
    optimise_roll: bool = True
    detector_clearance_mm: float = 20.0
    detector_depth_mm: float = 100.0
    source_clearance_mm: float = 20.0
    tube_radius_mm: float = 120.0
    weights: dict = field(default_factory=lambda: {"alara": 1.0, "tilt": 1.0, "roll": 0.2})
    device: object = None
    current_q: np.ndarray | None = None
    tracker_from_base: np.ndarray | None = None
    reach: str = "mobile"
    environment: object = None
    path_margin_mm: float = 20.0
    path_step_mm: float = 10.0

    def __post_init__(self):
        object.__setattr__(self, "roi_centre_mm", _vec3(self.roi_centre_mm, "ROI centre"))
        b = _vec3(self.beam_direction, "beam direction")
        n = np.linalg.norm(b)
        if n < 1e-9:
            raise PlanningError("beam direction is zero; give the direction the beam should travel")
        object.__setattr__(self, "beam_direction", b / n)
        for name in ("near_mm", "far_mm", "margin_mm", "max_shift_rad", "roll_rad"):
            if not np.isfinite(getattr(self, name)):
                raise PlanningError(f"{name} must be finite, got {getattr(self, name)}")
        if self.near_mm <= 0:
            raise PlanningError(f"near distance must be > 0 mm, got {self.near_mm}")
        if self.near_mm > self.far_mm:
            raise PlanningError(f"near distance {self.near_mm} mm exceeds far distance {self.far_mm} mm by "
                                f"{self.near_mm - self.far_mm:.1f} mm; give near <= far")
        sdd = float(self.projector.sdd_mm)
        if self.far_mm >= sdd:
            raise PlanningError(f"far distance {self.far_mm} mm puts the ROI at or beyond the detector "
                                f"(source-to-detector {sdd} mm); give far < {sdd} mm")
        if not 0 <= self.max_shift_rad < np.pi / 2:
            raise PlanningError(f"max shift must be in [0, 90) deg, got {np.degrees(self.max_shift_rad):.1f} deg")
        if self.margin_mm < 0:
            raise PlanningError(f"hand margin must be >= 0 mm, got {self.margin_mm}")
        object.__setattr__(self, "hands", tuple(self.hands))
        if self.reach not in ("mobile", "fixed", "none"):
            raise PlanningError(f"reach must be 'mobile', 'fixed' or 'none', got {self.reach!r}")
        self._check_environment()
        if self.surface_points_mm is not None:
            pts = np.asarray(self.surface_points_mm, dtype=float).reshape(-1, 3)
            object.__setattr__(self, "surface_points_mm", pts)
            if self.surface_normals is not None:
                nrm = np.asarray(self.surface_normals, dtype=float).reshape(-1, 3)
                if nrm.shape != pts.shape:
                    raise PlanningError("surface normals must match the surface points one to one")
                object.__setattr__(self, "surface_normals", nrm)

    def _check_environment(self) -> None:
        if self.environment is None:
            return
        if self.device is None or self.reach == "none" or self.tracker_from_base is None:
            raise PlanningError("a motion environment was given without a device, its tracker_from_base and a "
                                "reach ('fixed' or 'mobile'): the path to a pose needs the C-arm's joints")
        if not np.allclose(np.asarray(self.environment.tracker_from_base, float),
                           np.asarray(self.tracker_from_base, float), atol=1e-6):
            raise PlanningError("the motion environment stands the C-arm's base elsewhere than the request's "
                                "tracker_from_base; build both from the same base pose")
        for name in ("path_margin_mm", "path_step_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name == "path_step_mm" and v <= 0):
                raise PlanningError(f"{name} must be a positive number of mm, got {v}")
