"""The final fine-alignment phase of guidance: tolerances from what a pose error costs in the image, and a tracker
reading averaged over a still period.

Why: one tracker frame reads the source pose to about 0.1 deg (0.25 mm marker noise over the housing's markers,
160 mm off the beam), and the coarse tolerances (0.25 deg per arm angle) let through errors that cost the image
most of its correlation with the planned one (docs/experiment.md, the CC sensitivity). So once the coarse
alignment is done, guidance asks the operator to hold still, averages the marker positions of ``frames``
consecutive frames (the noise of a mean of n independent readings falls as 1 / sqrt(n)) and judges the pose and
shows the remaining moves against the finer tolerances of :class:`FineAlignment`.

The average never holds a stale frame: it takes only frames captured after the operator's last move ended (the
operator confirms it, :meth:`carmnav.guidance.Guide.moved`; a marker that moves further than ``still_gate_mm``
from the window's mean also restarts it) and not older than the window's span, and its timestamp and index are
those of its NEWEST frame, so the age check of :class:`carmnav.guidance.Guide` applies to it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.tracking import TrackerFrame

__all__ = ["FineAlignment", "average_frames", "pose_components", "fine_joint_tolerances", "reading_tilt_sd_deg",
           "frames_needed"]


@dataclass(frozen=True)
class FineAlignment:
    """The fine-alignment phase's settings. Pose errors are taken in the TARGET's source axes (x along the detector
    columns, y along its rows, z the beam), because what a pose error costs in the image depends on its direction.

    shift_mm : (3,) focal-spot tolerances along x, y (across the beam) and z (along it: magnification only), mm.
    tilt_deg : (2,) beam-tilt tolerances about x and about y (through the focal spot), deg.
    roll_deg : image-roll tolerance about the beam (deg), or None for a beam-only (5-DoF) target.
    frames : tracker frames averaged for one reading (the still period is ``frames / rate``).
    marker_noise_mm : the tracker's marker noise (1 sd per axis, mm), for the motion gate.
    still_gate_mm : a marker this far from the window's mean restarts the average (default 6 sd of one marker's
        3D deviation from a mean).
    max_span_s : frames captured more than this before the newest are dropped from the average (s).
    max_s : after this long in the fine phase (s) guidance ends it as done with ``fine_met`` False and says by how
        much the tolerances were missed (the operator cannot resolve finer moves than their fine resolution).
    """

    shift_mm: tuple = (0.5, 0.5, 2.0)
    tilt_deg: tuple = (0.03, 0.03)
    roll_deg: float | None = None
    frames: int = 30
    marker_noise_mm: float = 0.25
    still_gate_mm: float | None = None
    max_span_s: float = 5.0
    max_s: float = 120.0

    def __post_init__(self):
        object.__setattr__(self, "shift_mm", tuple(float(v) for v in self.shift_mm))
        object.__setattr__(self, "tilt_deg", tuple(float(v) for v in self.tilt_deg))
        if len(self.shift_mm) != 3 or len(self.tilt_deg) != 2:
            raise ValueError("FineAlignment: shift_mm needs 3 tolerances (x, y, z), tilt_deg 2 (about x, y)")
        vals = [*self.shift_mm, *self.tilt_deg, self.marker_noise_mm, self.max_span_s, self.max_s]
        if self.roll_deg is not None:
            vals.append(self.roll_deg)
        if not all(np.isfinite(v) and v > 0 for v in vals):
            raise ValueError(f"FineAlignment: tolerances, noise and times must be finite and > 0, got {self}")
        if int(self.frames) < 1:
            raise ValueError(f"FineAlignment.frames must be >= 1, got {self.frames}")

    @property
    def gate_mm(self) -> float:
        return 6.0 * np.sqrt(3.0) * self.marker_noise_mm if self.still_gate_mm is None else float(self.still_gate_mm)

    def tolerance6(self) -> np.ndarray:
        """(6,) the tolerances of a pose error [dx, dy, dz mm, wx, wy, wz rad] (roll: infinite when None)."""
        roll = np.inf if self.roll_deg is None else np.radians(self.roll_deg)
        return np.array([*self.shift_mm, *np.radians(self.tilt_deg), roll])

    def met(self, delta6) -> bool:
        """Whether a pose error (6,) (:func:`pose_components`) is inside every tolerance."""
        return bool(np.all(np.abs(np.asarray(delta6, dtype=float)) <= self.tolerance6()))


def average_frames(frames: list[TrackerFrame]) -> TrackerFrame:
    """One frame whose markers are the mean of each marker over the frames that saw it (tracker frame, mm), and
    whose timestamp and index are the newest frame's. Frames that report body poses themselves (no markers) have
    their poses averaged: the mean position and the rotation nearest the mean rotation matrix (SVD)."""
    from carmnav.tracking import BodyPose

    newest = max(frames, key=lambda f: f.timestamp_s)
    sums: dict = {}
    for f in frames:
        for k, p in f.markers.items():
            s = sums.setdefault(k, [np.zeros(3), 0])
            s[0] += np.asarray(p, dtype=float)
            s[1] += 1
    markers = {k: s / c for k, (s, c) in sums.items()}
    bodies = {}
    for name in newest.bodies:
        poses = [f.bodies[name].tracker_from_body for f in frames
                 if name in f.bodies and f.bodies[name].tracker_from_body is not None]
        if not poses:
            bodies[name] = newest.bodies[name]
            continue
        t = np.eye(4)
        t[:3, 3] = np.mean([p[:3, 3] for p in poses], axis=0)
        u, _, vt = np.linalg.svd(np.mean([p[:3, :3] for p in poses], axis=0))
        t[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        b = newest.bodies[name]
        bodies[name] = BodyPose(b.name, newest.timestamp_s, t, b.rms_mm, b.n_markers, b.reason)
    return TrackerFrame(newest.timestamp_s, newest.index, markers, bodies)


def pose_components(tracker_from_source, tracker_from_source_target) -> np.ndarray:
    """(6,) a source pose (4, 4) against the target (4, 4) in the target's source axes: the focal spot's offset
    [dx, dy, dz] (mm) and the rotation vector [wx, wy (beam tilt), wz (roll about the beam)] (rad)."""
    from scipy.spatial.transform import Rotation

    a, b = np.asarray(tracker_from_source, float), np.asarray(tracker_from_source_target, float)
    d = b[:3, :3].T @ (a[:3, 3] - b[:3, 3])
    w = Rotation.from_matrix(b[:3, :3].T @ a[:3, :3]).as_rotvec()  # relative rotation, in the target's axes
    return np.concatenate([d, w])


def fine_joint_tolerances(device, q_target, fine: FineAlignment, base_tolerance) -> np.ndarray:
    """(8,) per-joint tolerances of the fine phase (mm, rad): the base keeps ``base_tolerance`` (3,) (the arm is
    retargeted from the measured base, so the base's error does not reach the pose); each arm joint's tolerance is
    the motion that alone takes one component of the pose error (:meth:`FineAlignment.tolerance6`) to its
    tolerance, whichever comes first: the geometric Jacobian at ``q_target``, expressed in the source axes."""
    jac = np.asarray(device.jacobian(np.asarray(q_target, float)), float)  # (6, 8) base frame: v mm, omega rad
    r = device.fk(np.asarray(q_target, float))[:3, :3]
    j_src = np.vstack([r.T @ jac[:3], r.T @ jac[3:]])
    tol6 = fine.tolerance6()
    out = np.empty(8)
    out[:3] = base_tolerance
    for j in range(3, 8):
        out[j] = float(np.min(tol6 / np.maximum(np.abs(j_src[:, j]), 1e-12)))
    return out


def reading_tilt_sd_deg(noise_mm: float, bodies=None) -> float:
    """The RMS beam-tilt error (deg) of ONE frame's source reading under isotropic marker noise ``noise_mm`` (1 sd
    per axis, mm): the first-order covariance of a rigid (Kabsch) fit, C = noise^2 (sum_i |r_i|^2 I - r_i r_i^T)^-1
    (r_i the markers about their centroid, body frame), summed over the two axes perpendicular to the beam. The
    mean of n independent frames has this divided by sqrt(n). bodies : default :func:`carmnav.tracking.
    default_carm_bodies`."""
    from carmnav.tracking import default_carm_bodies

    b = default_carm_bodies() if bodies is None else bodies
    r = b.source.p_body - b.source.p_body.mean(axis=0)
    m = sum(float(v @ v) * np.eye(3) - np.outer(v, v) for v in r)
    c = noise_mm ** 2 * np.linalg.inv(m)
    beam = b.housing_from_source[:3, 2]
    u, _, _ = np.linalg.svd(np.eye(3) - np.outer(beam, beam))
    perp = u[:, :2]
    return float(np.degrees(np.sqrt(np.trace(perp.T @ c @ perp))))


def frames_needed(tilt_deg: float, noise_mm: float, bodies=None, *, fraction: float = 0.5,
                  max_frames: int = 150) -> int:
    """Frames to average so that the averaged reading's RMS tilt about one axis (:func:`reading_tilt_sd_deg`
    / sqrt(2 n)) is at most ``fraction`` of the per-axis tilt tolerance ``tilt_deg`` (at least 1, at most
    ``max_frames``)."""
    s = reading_tilt_sd_deg(noise_mm, bodies) / np.sqrt(2.0)
    return int(np.clip(np.ceil((s / (fraction * tilt_deg)) ** 2), 1, max_frames))
