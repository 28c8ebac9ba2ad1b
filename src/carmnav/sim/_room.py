"""The simulated operating room: the phantom on the table at its true pose (unknown to the pipeline), the C-arm
from a device profile, where its base frame 0 stands, and the physical X-ray model.

Lengths mm, angles rad, everything in the tracker frame (+z up). A room is built once per process from a JSON-able
spec (:func:`room_spec`), so that a case function on a dask worker can rebuild it (:func:`room_from_spec`, cached).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass

import numpy as np

from carmnav.errors import InputError

__all__ = ["SimRoom", "make_room", "room_spec", "room_from_spec", "remember_room"]

DETECTOR_FACTOR = 8
"""Default detector downsampling of the device's imager for the experiment's X-rays (Arcadis Varic: 1024 px of
0.225 mm -> 128 px of 1.8 mm). The CC falls faster with pose error on finer pixels: it is reported with it."""


@dataclass(eq=False)
class SimRoom:
    """One simulated room.

    phantom : :class:`carmnav.phantom.Phantom` (CT in HU, labels, skin); materials : its
    :class:`carmnav.xray.MaterialVolumes` (decomposed once); tracker_from_ct : (4, 4) the TRUE pose of the CT in
    the tracker frame; table : :class:`carmnav.planning.Table`; device : :class:`carmnav.kinematics.Device`;
    tracker_from_base : (4, 4) the base frame 0 the plan's joints are measured in (the nominal cart position);
    detector_factor : the imager's downsampling for X-rays and DRRs; physics : :class:`carmnav.xray.PhysicsModel`.
    """

    phantom: object
    materials: object
    tracker_from_ct: np.ndarray
    table: object
    device: object
    tracker_from_base: np.ndarray
    detector_factor: int
    physics: object
    _env: object = None

    def projector(self, tracker_from_source: np.ndarray):
        """The (downsampled) imager at ``tracker_from_source`` (4, 4)."""
        return self.device.projector(np.asarray(tracker_from_source, dtype=float)).downsampled(self.detector_factor)

    def tracker_from_source(self, q_true, tracker_from_base=None) -> np.ndarray:
        """(4, 4) the TRUE source pose: forward kinematics of the true joints q (8,) (mm, rad), base frame 0 at
        ``tracker_from_base`` (default the room's)."""
        t_base = self.tracker_from_base if tracker_from_base is None else np.asarray(tracker_from_base, float)
        return t_base @ self.device.fk(np.asarray(q_true, dtype=float))

    def environment(self):
        """The :class:`carmnav.motion.Environment` of the room: the table and the phantom's skin at its TRUE pose
        (built once)."""
        if self._env is None:
            from carmnav.motion import Environment, mesh_obstacle, table_obstacle

            skin = self.phantom.skin_mesh(4)
            obs = [table_obstacle(self.table), mesh_obstacle("skin", skin.vertices, skin.faces, self.tracker_from_ct)]
            self._env = Environment(self.tracker_from_base, obs, self.device.projector(np.eye(4)))
        return self._env


def _matrix(m, what: str) -> np.ndarray:
    a = np.asarray(m, dtype=float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be a finite 4 x 4 matrix, got shape {a.shape}")
    return a


def room_spec(tracker_from_ct, table_min_mm, table_max_mm, tracker_from_base, *, phantom_seed: int = 0,
              phantom_spacing_mm: float = 2.0, device: str = "arcadis-varic", pose_offset=None,
              detector_factor: int = DETECTOR_FACTOR, kvp: float = 80.0, mas: float = 1.0) -> dict:
    """A JSON-able description of a room (what :func:`room_from_spec` builds).

    tracker_from_ct : (4, 4) the nominal pose of the phantom (e.g. the demo's ``default_room``);
    pose_offset : None or (6,) [rotation vector rad, translation mm] applied about the CT centre in the tracker
    frame, so the TRUE pose is the nominal one moved by it (a patient lying where nobody measured);
    table_min_mm, table_max_mm : (3,) the table box; tracker_from_base : (4, 4) the nominal base frame 0;
    phantom_seed, phantom_spacing_mm : :func:`carmnav.phantom.make_phantom`; device : a profile name;
    detector_factor : imager downsampling; kvp, mas : the tube setting of :class:`carmnav.xray.PhysicsModel`.
    """
    if int(detector_factor) < 1:
        raise InputError(f"detector_factor must be >= 1, got {detector_factor}")
    off = None if pose_offset is None else [float(v) for v in np.asarray(pose_offset, float).ravel()]
    if off is not None and len(off) != 6:
        raise InputError(f"pose_offset must hold 6 numbers (rotvec rad, translation mm), got {len(off)}")
    return {"tracker_from_ct": _matrix(tracker_from_ct, "tracker_from_ct").tolist(),
            "pose_offset": off,
            "table_min_mm": [float(v) for v in table_min_mm], "table_max_mm": [float(v) for v in table_max_mm],
            "tracker_from_base": _matrix(tracker_from_base, "tracker_from_base").tolist(),
            "phantom_seed": int(phantom_seed), "phantom_spacing_mm": float(phantom_spacing_mm), "device": device,
            "detector_factor": int(detector_factor), "kvp": float(kvp), "mas": float(mas)}


_ROOMS: dict[str, SimRoom] = {}
_LOCK = threading.Lock()


def _key(spec: dict) -> str:
    return json.dumps(spec, sort_keys=True)


def make_room(spec: dict, phantom=None) -> SimRoom:
    """Build the room of ``spec`` (:func:`room_spec`); ``phantom`` reuses an already built phantom (it must be
    the one of the spec's seed and spacing)."""
    from carmnav.kinematics import load_device
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.planning import Table
    from carmnav.xray import PhysicsModel, decompose, tube_spectrum

    if phantom is None:
        phantom = make_phantom(spec["phantom_seed"], PhantomConfig(spacing_mm=spec["phantom_spacing_mm"]))
    t_ct = np.asarray(spec["tracker_from_ct"], dtype=float)
    if spec.get("pose_offset") is not None:
        from carmnav.geometry import apply
        from carmnav.registration import perturb

        centre = apply(t_ct, phantom.volume.ct_from_voxel[:3, :3] @ ((np.array(phantom.volume.shape) - 1) / 2)
                       + phantom.volume.ct_from_voxel[:3, 3])
        t_ct = perturb(t_ct, spec["pose_offset"], centre)
    physics = PhysicsModel(spectrum=tube_spectrum(spec["kvp"], filter_mm_al=3.0), mas=spec["mas"])
    return SimRoom(phantom, decompose(phantom.volume), t_ct, Table(spec["table_min_mm"], spec["table_max_mm"]),
                   load_device(spec["device"]), np.asarray(spec["tracker_from_base"], dtype=float),
                   int(spec["detector_factor"]), physics)


def remember_room(spec: dict, room: SimRoom) -> None:
    """Keep ``room`` as this process's room for ``spec`` (so cases run in threads of this process reuse it)."""
    with _LOCK:
        _ROOMS[_key(spec)] = room


def room_from_spec(spec: dict) -> SimRoom:
    """The room of ``spec``, built once per process (thread-safe) and then reused."""
    k = _key(spec)
    with _LOCK:
        room = _ROOMS.get(k)
        if room is None:
            room = make_room(spec)
            _ROOMS[k] = room
    return room
