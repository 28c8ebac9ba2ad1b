"""Candidate source poses around the ROI and their evaluation (cost terms and hard constraints)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.geometry import beam_frames
from carmnav.planning._clearance import collision_clearances, cone_shape, hand_clearance

__all__ = ["Candidates", "make_candidates", "tilted_directions", "evaluate_hands", "evaluate_collisions", "costs"]


@dataclass
class Candidates:
    """M candidate poses: distance s (mm), tilt (rad) off the wanted beam, azimuth (rad), roll (rad), and the
    derived beam (M, 3), source position (M, 3) and rotation ``tracker_from_source[:3, :3]`` (M, 3, 3)."""

    distance: np.ndarray
    tilt: np.ndarray
    azimuth: np.ndarray
    roll: np.ndarray
    beam: np.ndarray
    source: np.ndarray
    rotation: np.ndarray

    def __len__(self):
        return len(self.distance)

    def take(self, idx) -> Candidates:
        return Candidates(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _perp_basis(b):
    a = np.array([1.0, 0, 0]) if abs(b[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(b, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(b, e1)


def tilted_directions(b0, tilt, azimuth) -> np.ndarray:
    """Unit beams (M, 3) at angle ``tilt`` from ``b0`` towards azimuth ``azimuth`` (about b0, from a fixed
    perpendicular basis)."""
    e1, e2 = _perp_basis(b0)
    tilt, azimuth = np.asarray(tilt, dtype=float), np.asarray(azimuth, dtype=float)
    d = np.cos(azimuth)[:, None] * e1 + np.sin(azimuth)[:, None] * e2
    return np.cos(tilt)[:, None] * b0 + np.sin(tilt)[:, None] * d


def make_candidates(request, distance, tilt, azimuth, roll, beam=None) -> Candidates:
    """Poses from parameter arrays (broadcast to a common length M). ``beam`` overrides the tilt/azimuth beam."""
    distance, tilt, azimuth, roll = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float))
                                                          for x in (distance, tilt, azimuth, roll)))
    if beam is None:
        beam = tilted_directions(request.beam_direction, tilt, azimuth)
    beam = np.broadcast_to(beam, (len(distance), 3))
    source = request.roi_centre_mm - distance[:, None] * beam
    rot = beam_frames(beam, roll)
    return Candidates(distance.copy(), tilt.copy(), azimuth.copy(), roll.copy(), beam.copy(), source, rot)


_beam_frames = beam_frames  # the planner's former private copy, now geometry's one formula


def evaluate_hands(request, cand: Candidates, cone=None) -> np.ndarray:
    """(M, H) hand clearances, mm, to ``cone`` (an :class:`carmnav.geometry.XRayCone`; default: the
    projector's rectangular cone)."""
    cone = cone if cone is not None else cone_shape(request.projector)
    return hand_clearance(request.hands, cand.source, cand.rotation, cone)


def evaluate_collisions(request, cand: Candidates, exact: bool = False, surface_tree=None) -> dict[str, np.ndarray]:
    """Housing clearances (name -> (M,) mm) of the candidates (:func:`collision_clearances`)."""
    return collision_clearances(request, cand.source, cand.rotation, exact=exact, surface_tree=surface_tree)


def costs(request, cand: Candidates) -> dict[str, np.ndarray]:
    """Soft cost terms (M,) each in [0, 1] before weighting, and their weighted "total".

    alara : (far - s) / (far - near): 0 with the source as far from the patient as allowed.
    tilt : (tilt / max_shift)^2: 0 with the beam on the wanted direction (perpendicular to the ROI).
    roll : (roll change / pi)^2.
    """
    span = request.far_mm - request.near_mm
    alara = (request.far_mm - cand.distance) / span if span > 0 else np.zeros(len(cand))
    tilt = (cand.tilt / request.max_shift_rad) ** 2 if request.max_shift_rad > 0 else np.zeros(len(cand))
    droll = np.angle(np.exp(1j * (cand.roll - request.roll_rad)))
    roll = (droll / np.pi) ** 2
    w = request.weights
    total = w.get("alara", 1.0) * alara + w.get("tilt", 1.0) * tilt + w.get("roll", 0.2) * roll
    return {"alara": alara, "tilt": tilt, "roll": roll, "total": total}
