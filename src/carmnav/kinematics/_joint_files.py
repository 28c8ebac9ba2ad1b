"""Joint configuration and IK target files (docs/cli.md, docs/conventions.md). The joint names, keys and units
are those of :mod:`carmnav.kinematics._profile` (the one representation of the joint vector); this module only
reads and writes them.

Joint configuration: ``{"version": 1, "device": "arcadis-varic", "joints": {"base_x_mm": 0, ...,
"orbital_deg": 0}}``. IK target (base frame unless "frame" says otherwise; only "base" is accepted here):
``{"version": 1, "frame": "base", "source_position_mm": [x, y, z], "beam_direction": [dx, dy, dz]}`` plus an
optional ``"roll_deg"`` (6-DoF), or ``{"version": 1, "frame": "base", "base_from_source": [[4x4]]}``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.errors import FormatError, InputError
from carmnav.io._json import read_json, write_json
from carmnav.kinematics._profile import JOINT_KEYS, JOINT_NAMES, joints_from_user, joints_to_user

__all__ = ["IKTarget", "joints_from_dict", "joints_to_dict", "read_joints", "write_joints", "read_ik_target",
           "ik_result_to_dict", "parse_joints"]

KEYS = JOINT_KEYS  # the name this module used to define; kept for callers


def joints_to_dict(q) -> dict:
    """{"base_x_mm": .., ..., "orbital_deg": ..} from q (8,) in mm / rad."""
    return dict(zip(JOINT_KEYS, joints_to_user(np.asarray(q, dtype=float).reshape(8)).tolist(), strict=True))


def joints_from_dict(d: dict, where: str = "joints", default=None) -> np.ndarray:
    """q (8,) in mm / rad from the keyed form; missing keys take ``default`` (8,) or are an error."""
    if not isinstance(d, dict):
        raise FormatError(f"{where}: joints must be an object with keys {', '.join(KEYS)}")
    unknown = [k for k in d if k not in KEYS]
    if unknown:
        raise FormatError(f"{where}: unknown joint keys {unknown}; use {', '.join(KEYS)}")
    user = np.empty(8)
    given = np.zeros(8, dtype=bool)
    for i, k in enumerate(KEYS):
        if k not in d:
            if default is None:
                raise FormatError(f"{where}: missing joint {k!r}")
            continue
        try:
            v = float(d[k])
        except (TypeError, ValueError):
            raise FormatError(f"{where}: {k} must be a number, got {d[k]!r}") from None
        if not np.isfinite(v):
            raise FormatError(f"{where}: {k} must be finite, got {d[k]!r}")
        user[i] = v
        given[i] = True
    q = joints_from_user(np.where(given, user, 0.0))
    if not given.all():
        q[~given] = np.asarray(default, dtype=float)[~given]
    return q


def read_joints(path, default=None) -> tuple[np.ndarray, str | None]:
    """(q (8,) mm / rad, device name or None) from a joint configuration file."""
    data = read_json(path, "joint configuration")
    if "joints" not in data:
        raise FormatError(f"{path}: a joint configuration needs a \"joints\" object")
    return joints_from_dict(data["joints"], str(path), default), data.get("device")


def parse_joints(text: str, device, option: str = "--q") -> np.ndarray:
    """q (8,) in mm / rad from what a user typed for a joint configuration: a joint-configuration JSON file, or
    8 comma-separated numbers in joint order (mm and deg). ``device`` gives the default for joints a file leaves
    out and must be the device the file names. ``option`` names the command-line option in error messages. The
    one parser of every command that takes a joint configuration (``fk --q``, ``ik --current``,
    ``plan --current``)."""
    from pathlib import Path

    p = Path(text)
    if p.suffix == ".json" or p.exists():
        q, name = read_joints(p, default=device.home)
        if name is not None and name != device.name:
            raise FormatError(f"{p}: joint configuration is for device {name!r}, not {device.name!r}")
        return q
    try:
        vals = [float(v) for v in text.replace(" ", ",").split(",") if v]
    except ValueError:
        raise InputError(f"{option} must be a joint-configuration JSON file or 8 numbers (mm, deg), "
                         f"got {text!r}") from None
    if len(vals) != 8:
        raise InputError(f"{option} needs 8 numbers ({', '.join(JOINT_KEYS)}), got {len(vals)}")
    return joints_from_user(vals)


def write_joints(path, q, device: str, **extra):
    """Write a joint configuration file (atomically)."""
    return write_json(path, {"device": device, "joints": joints_to_dict(q), **extra})


@dataclass(frozen=True)
class IKTarget:
    """source_position_mm (3,), beam_direction (3,) (as given), roll_rad or None, base_from_source (4x4) or
    None; a 6-DoF target has base_from_source set (built from the beam and roll when roll is given)."""

    source_position_mm: np.ndarray
    beam_direction: np.ndarray
    roll_rad: float | None
    base_from_source: np.ndarray | None

    @property
    def six_dof(self) -> bool:
        return self.base_from_source is not None


def _vec3(data, key, path):
    try:
        v = np.asarray(data[key], dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: {key} must be 3 numbers") from None
    if not np.all(np.isfinite(v)):
        raise FormatError(f"{path}: {key} contains NaN or infinite values")
    return v


def read_ik_target(path) -> IKTarget:
    """Read an IK target file (5-DoF beam, beam + roll_deg, or base_from_source)."""
    from carmnav.geometry import beam_frame, make_transform
    from carmnav.io._transform_file import parse_matrix

    data = read_json(path, "IK target")
    frame = data.get("frame", "base")
    if frame != "base":
        raise FormatError(f"{path}: IK targets must be in the C-arm base frame (\"frame\": \"base\"), got {frame!r}; "
                          "transform the target with base_from_tracker first")
    if "base_from_source" in data:
        t = parse_matrix(data["base_from_source"], f"{path} base_from_source")
        return IKTarget(t[:3, 3].copy(), t[:3, 2].copy(), None, t)
    for k in ("source_position_mm", "beam_direction"):
        if k not in data:
            raise FormatError(f"{path}: an IK target needs \"source_position_mm\" and \"beam_direction\" "
                              "(or \"base_from_source\")")
    p = _vec3(data, "source_position_mm", path)
    b = _vec3(data, "beam_direction", path)
    n = np.linalg.norm(b)
    if n < 1e-9:
        raise FormatError(f"{path}: beam_direction is zero")
    if "roll_deg" in data:
        try:
            roll = float(np.radians(float(data["roll_deg"])))
        except (TypeError, ValueError):
            raise FormatError(f"{path}: roll_deg must be a number") from None
        if not np.isfinite(roll):
            raise FormatError(f"{path}: roll_deg must be finite")
        return IKTarget(p, b, roll, make_transform(beam_frame(b / n, roll), p))
    return IKTarget(p, b, None, None)


def ik_result_to_dict(result, device: str) -> dict:
    """The IK output format: joint keys of the chosen q, "solutions", "reachable", "residual_mm",
    "residual_deg", "moves" (base first), plus "within_limits", "base", "method"."""
    def move(m):
        i = JOINT_NAMES.index(m.joint)
        v = np.zeros((3, 8))
        v[:, i] = m.start, m.end, m.delta
        start, end, delta = joints_to_user(v)[:, i].tolist()
        return {"joint": JOINT_KEYS[i], "from": start, "to": end, "delta": delta}

    return {
        "device": device,
        "joints": joints_to_dict(result.q),
        "within_limits": bool(result.within_limits),
        "reachable": bool(result.reachable),
        "residual_mm": float(result.residual_mm),
        "residual_deg": float(np.degrees(result.residual_rad)),
        "base": result.base,
        "method": result.method,
        "solutions": [{"joints": joints_to_dict(s.q), "within_limits": bool(s.within_limits),
                       "residual_mm": float(s.residual_mm), "residual_deg": float(np.degrees(s.residual_rad))}
                      for s in result.solutions],
        "moves": [move(m) for m in result.moves],
    }
