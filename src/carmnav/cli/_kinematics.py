"""``carmnav fk`` and ``carmnav ik``: forward and inverse kinematics of a device profile, JSON in and out
(docs/cli.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from carmnav.errors import InputError


def _warn_limits(dev, q) -> None:
    """One stderr warning per joint of q (mm, rad) outside the device's limits, in user units (mm, deg)."""
    from carmnav.kinematics import JOINT_KEYS, LIMIT_TOL, joints_to_user

    outside = ~((q >= dev.lower - LIMIT_TOL) & (q <= dev.upper + LIMIT_TOL))
    user, lo, hi = joints_to_user(q), joints_to_user(dev.lower), joints_to_user(dev.upper)
    for i in np.flatnonzero(outside):
        typer.echo(f"carmnav: warning: {JOINT_KEYS[i]} = {user[i]:g} is outside the limits [{lo[i]:g}, {hi[i]:g}] "
                   f"of {dev.name}; the pose is computed anyway (\"within_limits\": false)", err=True)


def _emit(data: dict, out: Path | None) -> None:
    from carmnav.io import to_jsonable, write_json

    if out is not None:
        write_json(out, data)
    else:
        typer.echo(json.dumps(to_jsonable({"version": 1, **data}), indent=2))


def register(app: typer.Typer) -> None:
    @app.command()
    def fk(
        device: str = typer.Option("arcadis-varic", help="Device profile name or .toml path."),
        q: str = typer.Option(..., help="Joint configuration JSON file, or 8 numbers 'x,y,yaw,lift,swivel,"
                                        "horizontal,angular,orbital' in mm and deg."),
        out: Path = typer.Option(None, help="Write the JSON here (default: stdout)."),
    ) -> None:
        """Forward kinematics: base_from_source and every link frame, as JSON."""
        from carmnav.kinematics import joints_to_dict, load_device, parse_joints

        dev = load_device(device)
        qv = parse_joints(q, dev, "--q")
        if not np.all(np.isfinite(qv)):
            raise InputError("joint configuration contains NaN or infinite values")
        inside = bool(dev.within_limits(qv))
        _emit({"device": dev.name, "joints": joints_to_dict(qv), "within_limits": inside,
               "base_from_source": dev.fk(qv), "frames": dev.frames(qv)}, out)
        if not inside:
            _warn_limits(dev, qv)

    @app.command()
    def ik(
        target: Path = typer.Option(..., help="IK target JSON (beam: source_position_mm + beam_direction "
                                               "[+ roll_deg], or base_from_source)."),
        device: str = typer.Option("arcadis-varic", help="Device profile name or .toml path."),
        base: str = typer.Option("fixed", help="fixed (5 joints, closed form) or mobile (8 joints)."),
        current: str = typer.Option(None, help="Current joint configuration (JSON file or 8 numbers); default home."),
        method: str = typer.Option("default", help="default, or clik (the paper's CLIK; mobile base)."),
        out: Path = typer.Option(None, help="Write the JSON here (default: stdout)."),
    ) -> None:
        """Inverse kinematics: joints for a beam or pose target, all branches, residuals and moves (base first)."""
        from carmnav.kinematics import ik_beam, ik_pose, ik_result_to_dict, load_device, parse_joints, read_ik_target

        dev = load_device(device)
        tgt = read_ik_target(target)
        cur = None if current is None else parse_joints(current, dev, "--current")
        if tgt.six_dof:
            res = ik_pose(dev, tgt.base_from_source, base=base, current=cur, method=method)
        else:
            res = ik_beam(dev, tgt.source_position_mm, tgt.beam_direction, base=base, current=cur, method=method)
        _emit(ik_result_to_dict(res, dev.name), out)
        if not res.reachable:
            typer.echo(f"carmnav: warning: target not reachable inside the limits; closest configuration is "
                       f"{res.residual_mm:.3f} mm / {np.degrees(res.residual_rad):.3f} deg away", err=True)
