"""Workspace: the share of beam targets around a patient table that the C-arm reaches inside its joint limits,
with the base fixed (5 DoF) and moving (8 DoF)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carmnav.geometry import apply
from carmnav.kinematics import _kernels as K
from carmnav.kinematics._profile import Device, load_device
from carmnav.kinematics._tolerances import LIMIT_TOL, REACH_TOL_MM, REACH_TOL_RAD

__all__ = ["WorkspaceReport", "home_isocentre", "reachable_fixed", "reachable_mobile", "sample_beam_targets",
           "workspace_ratio"]


@dataclass(frozen=True)
class WorkspaceReport:
    """n targets; reached_5dof / reached_8dof counts; ratio = reached_8dof / reached_5dof (inf if none by 5)."""

    n: int
    reached_5dof: int
    reached_8dof: int
    ratio: float
    table_centre_mm: np.ndarray
    table_half_size_mm: np.ndarray
    cone_half_angle_rad: float


def home_isocentre(device: Device) -> np.ndarray:
    """The beam point at a4 from the source in the home pose (base frame, mm): the table centre by default."""
    return apply(device.fk(device.home), [0.0, 0.0, device.a4_mm])


def sample_beam_targets(device, n, rng=None, table_centre_mm=None, table_half_size_mm=(250.0, 800.0, 100.0),
                        cone_half_angle_rad=np.radians(60.0)):
    """n beam targets (source (n, 3) mm, beam (n, 3)) in the base frame: a point of interest uniform in the
    table box (centre: the home isocentre; half sizes along base x, y, z), a beam direction uniform on the cap of
    half-angle ``cone_half_angle_rad`` about +z (tube under the table), the source a4 before the point."""
    device = load_device(device)
    rng = np.random.default_rng(rng)
    c = home_isocentre(device) if table_centre_mm is None else np.asarray(table_centre_mm, dtype=float)
    h = np.asarray(table_half_size_mm, dtype=float)
    poi = c + rng.uniform(-1, 1, (n, 3)) * h
    cz = rng.uniform(np.cos(cone_half_angle_rad), 1.0, n)
    az = rng.uniform(-np.pi, np.pi, n)
    sz = np.sqrt(1 - cz**2)
    b = np.column_stack([sz * np.cos(az), sz * np.sin(az), cz])
    return poi - device.a4_mm * b, b, c, h


def workspace_ratio(device, n: int = 500, rng=0, **kw) -> WorkspaceReport:
    """Sample n table targets (see :func:`sample_beam_targets`) and count those reached inside the limits by
    the fixed base at the home pose and by the moving base."""
    device = load_device(device)
    src, beam, c, h = sample_beam_targets(device, n, rng, **kw)
    r5 = r8 = 0
    for p, b in zip(src, beam, strict=True):
        r5 += reachable_fixed(device, p, b)
        r8 += reachable_mobile(device, p, b)
    ratio = r8 / r5 if r5 else float("inf")
    return WorkspaceReport(n, int(r5), int(r8), float(ratio), c, h,
                           float(kw.get("cone_half_angle_rad", np.radians(60.0))))


def reachable_fixed(device: Device, p, b, current=None) -> bool:
    """Whether the beam target (base frame) has an exact closed-form solution inside the limits, base fixed at
    ``current`` (default home)."""
    cur = device.home if current is None else np.asarray(current, dtype=float)
    qs, _, _ = K.beam_ik_fixed(np.asarray(p, float), np.asarray(b, float), cur[:3].copy(), device.params,
                               device.lower, device.upper, float(cur[6]), REACH_TOL_MM, REACH_TOL_RAD)
    return bool(len(qs) and np.any(device.within_limits(qs, LIMIT_TOL)))


def reachable_mobile(device: Device, p, b, current=None) -> bool:
    """Whether the 8-DoF search finds an exact solution of the beam target inside the limits."""
    cur = device.home if current is None else np.asarray(current, dtype=float)
    grid = np.linspace(-np.pi, np.pi, 96, endpoint=False)
    _, cost = K.mobile_search(np.asarray(p, float), np.asarray(b, float), np.repeat(grid, 2),
                              np.tile([1.0, -1.0], grid.size), True, device.params, device.lower, device.upper,
                              np.asarray(cur, float), np.array([1.0, 1.0, 1000.0, 1.0]), np.zeros((0, 4)), 12)
    return bool(np.isfinite(cost))
