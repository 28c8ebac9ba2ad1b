"""Device profiles: the frozen model of one mobile C-arm, loaded from a TOML data file and validated.

A profile file (``devices/<name>.toml``) holds, with units in the key names (mm, deg at this user edge):
``[links]`` a1_mm .. a4_mm and column_offset_mm; ``[joint_zeros]`` (optional); ``[limits]`` [lower, upper] per
joint; ``[home]`` (missing joints: 0 or the limit nearest 0); ``[imager]`` sdd_mm, size_px, pixel_spacing_mm;
``[sources]`` where each number comes from. docs/kinematics.md draws the chain.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from carmnav.errors import InputError
from carmnav.kinematics import _kernels as K
from carmnav.kinematics._chain import ets_frames
from carmnav.kinematics._tolerances import LIMIT_TOL, REACH_TOL_MM, REACH_TOL_RAD

__all__ = ["Device", "DeviceError", "load_device", "list_devices", "random_configuration", "JOINT_NAMES",
           "JOINT_KEYS", "JOINT_UNITS", "IS_ANGLE", "joints_from_user", "joints_to_user"]

# The one representation of the joint vector (every other module imports these):
JOINT_NAMES = ("base_x", "base_y", "base_yaw", "lift", "swivel", "horizontal", "angular", "orbital")
"""Joint names in the order of q."""
IS_ANGLE = np.array([False, False, True, False, True, False, True, True])
"""True for the revolute joints (rad in code, deg at the user's edge), False for the prismatic ones (mm)."""
IS_ANGLE.setflags(write=False)
JOINT_UNITS = tuple("deg" if a else "mm" for a in IS_ANGLE)
"""The user-edge unit of each joint: "mm" or "deg"."""
JOINT_KEYS = tuple(f"{n}_{u}" for n, u in zip(JOINT_NAMES, JOINT_UNITS, strict=True))
"""The user-edge key of each joint (files, CLI): base_x_mm, ..., orbital_deg."""
_LINKS = ("a1_mm", "a2_mm", "a3_mm", "a4_mm")


class DeviceError(InputError):
    """A device profile is missing, malformed or physically impossible."""


def joints_from_user(values_user) -> np.ndarray:
    """Joint values (..., 8) in user units (mm, deg; JOINT_KEYS) to code units (mm, rad); a new array."""
    v = np.array(values_user, dtype=float)
    v[..., IS_ANGLE] = np.radians(v[..., IS_ANGLE])
    return v


def joints_to_user(q) -> np.ndarray:
    """Joint values (..., 8) in code units (mm, rad) to user units (mm, deg; JOINT_KEYS); a new array."""
    v = np.array(q, dtype=float)
    v[..., IS_ANGLE] = np.degrees(v[..., IS_ANGLE])
    return v


_to_internal = joints_from_user


@dataclass(frozen=True, eq=False)
class Device:
    """One mobile C-arm: the never-mutated model. Arrays are read-only.

    Lengths mm, angles rad. ``lower``/``upper``/``home``/``zeros`` : (8,) in joint order JOINT_NAMES.
    ``params`` : (16,) vector the kernels read: a1, a2, a3, a4, column offset (3), sdd, zeros (8).
    """

    name: str
    a1_mm: float
    a2_mm: float
    a3_mm: float
    a4_mm: float
    column_offset_mm: tuple[float, float, float]
    lower: np.ndarray
    upper: np.ndarray
    home: np.ndarray
    zeros: np.ndarray
    sdd_mm: float
    size_px: tuple[int, int]
    pixel_spacing_mm: tuple[float, float]
    description: str = ""
    sources: dict = field(default_factory=dict)
    path: str = ""
    params: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        prm = np.concatenate([[self.a1_mm, self.a2_mm, self.a3_mm, self.a4_mm], self.column_offset_mm,
                              [self.sdd_mm], self.zeros]).astype(float)
        object.__setattr__(self, "params", prm)
        for name in ("lower", "upper", "home", "zeros", "params"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # --- model -----------------------------------------------------------------------------------------------
    @property
    def isocentric(self) -> bool:
        return self.a2_mm == 0.0 and self.a3_mm == 0.0

    @property
    def unverified(self) -> list[str]:
        """Profile entries its file marks as not verified against the real device."""
        return list(self.sources.get("unverified", []))

    def with_params(self, **changes) -> Device:
        """A new Device with some fields replaced (e.g. identified link lengths); the original is unchanged."""
        kw = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "params"}
        kw.update(changes)
        return Device(**kw)

    def within_limits(self, q, tol: float = LIMIT_TOL) -> np.ndarray:
        """True where q (..., 8) lies inside [lower - tol, upper + tol] (default slack LIMIT_TOL)."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    # --- kinematics ------------------------------------------------------------------------------------------
    def fk(self, q) -> np.ndarray:
        """base_from_source: (4, 4) for q (8,), (N, 4, 4) for q (N, 8). Joint readings in mm / rad.
        Raises InputError unless every row is 8 finite numbers (checked inside the compiled call)."""
        try:
            q = np.asarray(q, dtype=np.float64)
            if q.ndim == 1:
                return K.fk_single(q, self.params)
            if q.ndim == 2:
                return K.fk_batch(np.ascontiguousarray(q), self.params)
        except (TypeError, ValueError):
            pass
        raise _q_error(q)

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian at the source, base frame: (6, 8) or (N, 6, 8); rows (v [mm], omega [rad]) per
        unit joint motion (mm or rad). Raises InputError unless every row is 8 finite numbers."""
        try:
            q = np.asarray(q, dtype=np.float64)
            if q.ndim == 1:
                return K.jac_single(q, self.params)
            if q.ndim == 2:
                return K.jac_batch(np.ascontiguousarray(q), self.params)
        except (TypeError, ValueError):
            pass
        raise _q_error(q)

    def frames(self, q) -> dict[str, np.ndarray]:
        """base_from_<frame> (4, 4) for every link frame of one configuration: base, cart, column, lift, swivel,
        horizontal, angular, orbital, source, detector (the detector centre, axes as the source)."""
        q = _check_q(q)
        return {k: v[0] for k, v in ets_frames(q[None], self.params).items()}

    def projector(self, tracker_from_source=None, q=None, tracker_from_base=None):
        """The imager as a :class:`carmnav.geometry.Projector`: either at ``tracker_from_source`` or at
        ``tracker_from_base @ fk(q)``."""
        from carmnav.geometry import Projector

        if tracker_from_source is None:
            if q is None:
                raise InputError("projector needs tracker_from_source, or q (and optionally tracker_from_base)")
            tb = np.eye(4) if tracker_from_base is None else np.asarray(tracker_from_base, dtype=float)
            tracker_from_source = tb @ self.fk(_check_q(q))
        return Projector(self.sdd_mm, self.size_px, self.pixel_spacing_mm, None, np.asarray(tracker_from_source))

    def workspace(self) -> Workspace:
        """A per-thread scratch object for repeated calls (one per thread)."""
        return Workspace(self)


class Workspace:
    """Per-thread buffers: ``fk(q)`` / ``jacobian(q)`` write into one reused array each (valid until the next
    call). q : (8,) float64 array (mm, rad); its length and finiteness are checked inside the compiled call."""

    def __init__(self, device: Device):
        self.device = device
        self.pose = np.empty((4, 4))
        self.jac = np.empty((6, 8))
        self.q = np.empty(8)

    def fk(self, q) -> np.ndarray:
        """base_from_source (4, 4) of q (8,), into this workspace's buffer."""
        try:
            K.fk_into_checked(q, self.device.params, self.pose)
        except ValueError:
            raise _q_error(q) from None
        return self.pose

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian (6, 8) of q (8,), into this workspace's buffer."""
        try:
            K.jac_into_checked(q, self.device.params, self.jac)
        except ValueError:
            raise _q_error(q) from None
        return self.jac

    def ik_beam_fixed(self, p_base, b_base, current) -> np.ndarray | None:
        """Fast path of ``ik_beam(..., base="fixed")``: the best closed-form q (8,) inside the limits for the beam
        target (source p_base (3,) mm, unit beam b_base (3,), base frame) with the base joints of ``current``
        (8,), or None when no branch is inside the limits. The q is this workspace's buffer (valid until the
        next call). No input checks and no result object: float64 arrays in, as the kernels take them (use
        :func:`ik_beam` for checked input, residuals and moves)."""
        d = self.device
        ok = K.beam_ik_fixed_best(p_base, b_base, current, d.params, d.lower, d.upper, self.q, REACH_TOL_MM,
                                  REACH_TOL_RAD, LIMIT_TOL)
        return self.q if ok else None


def _check_q(q) -> np.ndarray:
    """q as an (8,) float array, or InputError (not 8 numbers, or NaN / infinite)."""
    try:
        q = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"a joint configuration must be 8 numbers ({', '.join(JOINT_NAMES)})") from None
    if q.shape != (8,):
        raise InputError(f"a joint configuration must have 8 values ({', '.join(JOINT_NAMES)}), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"joint configuration contains NaN or infinite values: {q.tolist()}")
    return q


def _q_error(q) -> InputError:
    """The InputError for q that is neither (8,) nor (N, 8) finite numbers (the slow path of the checks)."""
    try:
        a = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        return InputError(f"a joint configuration must be 8 numbers ({', '.join(JOINT_NAMES)})")
    if a.ndim not in (1, 2) or a.shape[-1] != 8:
        return InputError(f"a joint configuration must have 8 values ({', '.join(JOINT_NAMES)}) per row, got shape "
                          f"{a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.all(np.isfinite(a.reshape(-1, 8)), axis=1))
        where = "" if a.ndim == 1 else f" (rows {bad[:5].tolist()})"
        return InputError(f"joint configuration contains NaN or infinite values{where}")
    return InputError(f"a joint configuration must be 8 finite numbers, got {a.dtype} array of shape {a.shape}")


def random_configuration(device: Device, rng=None, n: int | None = None) -> np.ndarray:
    """Uniform random joint readings inside the limits: (8,) or (n, 8). ``rng``: a numpy Generator or a seed."""
    rng = np.random.default_rng(rng)
    size = (8,) if n is None else (n, 8)
    return rng.uniform(device.lower, device.upper, size=size)


def list_devices() -> list[str]:
    """Names of the bundled profiles."""
    folder = resources.files("carmnav.kinematics") / "devices"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _number(table: dict, key: str, where: str, *, positive=False, nonneg=False) -> float:
    if key not in table:
        raise DeviceError(f"{where}: missing {key!r}; add it (see docs/kinematics.md)")
    try:
        v = float(table[key])
    except (TypeError, ValueError):
        raise DeviceError(f"{where}: {key} must be a number, got {table[key]!r}") from None
    if not np.isfinite(v):
        raise DeviceError(f"{where}: {key} must be finite, got {v}")
    if positive and v <= 0:
        raise DeviceError(f"{where}: {key} must be > 0, got {v}")
    if nonneg and v < 0:
        raise DeviceError(f"{where}: {key} must be >= 0 (a length), got {v}")
    return v


def _vector(table: dict, key: str, where: str, n: int) -> list[float]:
    if key not in table:
        raise DeviceError(f"{where}: missing {key!r}; add it (see docs/kinematics.md)")
    v = table[key]
    if not isinstance(v, list) or len(v) != n:
        raise DeviceError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        raise DeviceError(f"{where}: {key} must be a list of {n} numbers, got {v!r}") from None
    if not all(np.isfinite(out)):
        raise DeviceError(f"{where}: {key} must be finite, got {v!r}")
    return out


def device_from_dict(data: dict, where: str = "profile") -> Device:
    """Validate a parsed profile (the TOML's tables) and build the :class:`Device`."""
    if not isinstance(data, dict):
        raise DeviceError(f"{where}: a profile must be a table")
    links = data.get("links")
    if not isinstance(links, dict):
        raise DeviceError(f"{where}: missing [links] table with a1_mm, a2_mm, a3_mm, a4_mm, column_offset_mm")
    a = [_number(links, k, f"{where} [links]", nonneg=True) for k in _LINKS]
    if a[0] <= 0 or a[3] <= 0:
        raise DeviceError(f"{where} [links]: a1_mm and a4_mm must be > 0 (got {a[0]}, {a[3]})")
    col = _vector(links, "column_offset_mm", f"{where} [links]", 3)
    if np.hypot(col[0], col[1]) < 1.0:
        raise DeviceError(
            f"{where} [links]: column_offset_mm {col} puts the swivel axis on the base rotation axis; their Jacobian "
            "columns would coincide. Give the swivel a horizontal offset of at least 1 mm from the base origin"
        )
    lim = data.get("limits")
    if not isinstance(lim, dict):
        raise DeviceError(f"{where}: missing [limits] table ({', '.join(JOINT_KEYS)})")
    lower, upper = [], []
    for k in JOINT_KEYS:
        lo, hi = _vector(lim, k, f"{where} [limits]", 2)
        if not lo <= hi:
            raise DeviceError(f"{where} [limits]: {k} lower {lo} is above upper {hi}")
        lower.append(lo)
        upper.append(hi)
    lower, upper = _to_internal(lower), _to_internal(upper)
    zt = data.get("joint_zeros", {}) or {}
    for k in zt:
        if k not in JOINT_KEYS:
            raise DeviceError(f"{where} [joint_zeros]: unknown joint {k!r}; use {', '.join(JOINT_KEYS)}")
    zeros = _to_internal([_number(zt, k, f"{where} [joint_zeros]") if k in zt else 0.0 for k in JOINT_KEYS])
    ht = data.get("home", {}) or {}
    for k in ht:
        if k not in JOINT_KEYS:
            raise DeviceError(f"{where} [home]: unknown joint {k!r}; use {', '.join(JOINT_KEYS)}")
    home = _to_internal([_number(ht, k, f"{where} [home]") if k in ht else 0.0 for k in JOINT_KEYS])
    missing = [k for k in JOINT_KEYS if k not in ht]
    for i, k in enumerate(JOINT_KEYS):
        if k in missing:
            home[i] = np.clip(0.0, lower[i], upper[i])
    if not np.all((home >= lower - 1e-12) & (home <= upper + 1e-12)):
        raise DeviceError(f"{where} [home]: home pose is outside the joint limits")
    img = data.get("imager")
    if not isinstance(img, dict):
        raise DeviceError(f"{where}: missing [imager] table with sdd_mm, size_px, pixel_spacing_mm")
    sdd = _number(img, "sdd_mm", f"{where} [imager]", positive=True)
    size = _vector(img, "size_px", f"{where} [imager]", 2)
    if any(s < 1 or s != int(s) for s in size):
        raise DeviceError(f"{where} [imager]: size_px must be two positive integers, got {size}")
    spacing = _vector(img, "pixel_spacing_mm", f"{where} [imager]", 2)
    if any(s <= 0 for s in spacing):
        raise DeviceError(f"{where} [imager]: pixel_spacing_mm must be > 0, got {spacing}")
    return Device(
        name=str(data.get("name", where)), a1_mm=a[0], a2_mm=a[1], a3_mm=a[2], a4_mm=a[3],
        column_offset_mm=tuple(col), lower=lower, upper=upper, home=home, zeros=zeros, sdd_mm=sdd,
        size_px=(int(size[0]), int(size[1])), pixel_spacing_mm=tuple(spacing),
        description=str(data.get("description", "")), sources=dict(data.get("sources", {})), path=where,
    )


_CACHE: dict[str, Device] = {}


def load_device(name_or_path) -> Device:
    """A bundled profile by name (``"arcadis-varic"``, ``"generic-isocentric"``) or a TOML file path."""
    if isinstance(name_or_path, Device):
        return name_or_path
    key = str(name_or_path)
    if key in _CACHE:
        return _CACHE[key]
    p = Path(key)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise DeviceError(f"{p}: device profile not found")
        text = p.read_text()
        where = str(p)
    else:
        f = resources.files("carmnav.kinematics") / "devices" / f"{key}.toml"
        if not f.is_file():
            raise DeviceError(f"unknown device {key!r}; bundled: {', '.join(list_devices())}, or give a .toml path")
        text = f.read_text()
        where = key
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DeviceError(f"{where}: not valid TOML ({e})") from None
    dev = device_from_dict(data, where)
    _CACHE[key] = dev
    return dev
