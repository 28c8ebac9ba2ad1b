"""When is an X-ray acceptable? A CC threshold derived from the pose tolerance, on calibration exposures.

The tolerance is guidance's own (:class:`carmnav.guidance.Tolerances`: the focal spot within
:data:`ACCEPT_SOURCE_MM` = 5 mm and the central beam within :data:`ACCEPT_BEAM_DEG` = 0.5 deg of the plan). The
threshold is the median CC (:data:`ACCEPT_QUANTILE`) against the planned image of X-rays taken at poses ON that
tolerance's boundary: the focal spot moved 5 mm in a random direction and the beam turned 0.5 deg about a random
axis through it, each with its own noise. Those poses and noise seeds come from :data:`CALIBRATION_SEED`, which no
judged run uses (the runs' seeds are below it), so the threshold is not tuned on the runs it judges.
"""

from __future__ import annotations

import numpy as np

__all__ = ["acceptance_threshold", "boundary_poses", "ACCEPT_SOURCE_MM", "ACCEPT_BEAM_DEG", "ACCEPT_QUANTILE",
           "CALIBRATION_SEED", "CALIBRATION_SHOTS"]

ACCEPT_SOURCE_MM = 5.0
"""Focal-spot tolerance (mm): guidance's ``Tolerances.source_mm``."""
ACCEPT_BEAM_DEG = 0.5
"""Central-beam tolerance (deg): guidance's ``Tolerances.beam_deg``."""
ACCEPT_QUANTILE = 0.5
"""The threshold is this quantile of the boundary exposures' CC."""
CALIBRATION_SEED = 1_000_000
"""Seed of the calibration poses and noise; judged runs use seeds below it."""
CALIBRATION_SHOTS = 12
"""Calibration exposures."""


def boundary_poses(tracker_from_source_plan, n: int, seed: int = CALIBRATION_SEED,
                   source_mm: float = ACCEPT_SOURCE_MM, beam_deg: float = ACCEPT_BEAM_DEG) -> np.ndarray:
    """(n, 4, 4) source poses on the tolerance boundary: the planned focal spot moved ``source_mm`` in a random
    direction, the frame turned ``beam_deg`` about a random axis perpendicular to the beam, through the spot."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    plan = np.asarray(tracker_from_source_plan, dtype=float)
    beam = plan[:3, 2]
    out = np.tile(plan, (n, 1, 1))
    for k in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        a = np.cross(beam, rng.normal(size=3))
        a /= np.linalg.norm(a)
        out[k, :3, :3] = Rotation.from_rotvec(a * np.radians(beam_deg)).as_matrix() @ plan[:3, :3]
        out[k, :3, 3] = plan[:3, 3] + source_mm * d
    return out


def acceptance_threshold(room, tracker_from_source_plan, floating, *, n: int = CALIBRATION_SHOTS,
                         seed: int = CALIBRATION_SEED, quantile: float = ACCEPT_QUANTILE) -> dict:
    """The acceptance threshold on CC for ``room`` and its planned image ``floating``.

    Returns {"threshold": float, "ccs": [n], "quantile", "source_mm", "beam_deg", "seed", "shots"}."""
    from carmnav.sim._imaging import image_cc, xray_at_source

    poses = boundary_poses(tracker_from_source_plan, n, seed)
    ccs = [image_cc(xray_at_source(room, t, seed=seed + 1 + k), floating) for k, t in enumerate(poses)]
    return {"threshold": float(np.quantile(ccs, quantile)), "ccs": [float(c) for c in ccs], "quantile": quantile,
            "source_mm": ACCEPT_SOURCE_MM, "beam_deg": ACCEPT_BEAM_DEG, "seed": int(seed), "shots": int(n)}
