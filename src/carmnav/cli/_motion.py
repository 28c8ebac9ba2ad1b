"""``carmnav check-path``: is moving the C-arm one joint at a time, in a given order, clear of the table, the
patient and the hands; or which base-first order is (docs/motion.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from carmnav.errors import InputError


def _order(text: str | None):
    from carmnav.kinematics import JOINT_NAMES
    from carmnav.motion import BASE_FIRST_ORDER

    if text is None:
        return BASE_FIRST_ORDER
    out = []
    for tok in (t.strip() for t in text.split(",") if t.strip()):
        if tok.isdigit():
            out.append(int(tok))
        elif tok in JOINT_NAMES:
            out.append(JOINT_NAMES.index(tok))
        else:
            raise InputError(f"--order: unknown joint {tok!r}; use indices 0-7 or {', '.join(JOINT_NAMES)}")
    return tuple(out)


def _demo_environment(device):
    """The demo room (carmnav.demo._room): its table, the C-arm base where the demo stands it."""
    from types import SimpleNamespace

    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.motion import Environment, table_obstacle
    from carmnav.phantom._spine import PhantomConfig
    from carmnav.planning import Table

    room = default_room(SimpleNamespace(config=PhantomConfig()))
    return Environment(demo_base_pose(), [table_obstacle(Table(room.table_min_mm, room.table_max_mm))])


def _finite(x: float):
    """x, or None when there was nothing to measure (no obstacles: inf)."""
    return float(x) if np.isfinite(x) else None


def _check_dict(check) -> dict:
    from carmnav.kinematics import JOINT_NAMES, joints_to_dict

    c = check.contact
    out = {"clear": check.clear, "order": [JOINT_NAMES[j] for j in check.order], "margin_mm": check.margin_mm,
           "step_mm": check.step_mm, "samples": check.n_samples,
           "min_distance_mm": _finite(check.min_distance_mm), "guaranteed_mm": _finite(check.guaranteed_mm),
           "message": check.message(), "collision": None}
    if c is not None:
        out["collision"] = {"joint": JOINT_NAMES[check.joint], "fraction": check.fraction,
                            "joints": joints_to_dict(check.q), "part": c.part, "obstacle": c.obstacle,
                            "distance_mm": c.distance_mm}
    return out


def register(app: typer.Typer) -> None:
    @app.command("check-path")
    def check_path_cmd(
        start: str = typer.Option(..., help="Start joints: JSON file or 8 numbers (mm, deg) in joint order."),
        goal: str = typer.Option(..., help="Goal joints: JSON file or 8 numbers (mm, deg)."),
        device: str = typer.Option("arcadis-varic", help="Device profile name or .toml path."),
        session: Path = typer.Option(None, help="A session folder (carmnav view --session): its base pose, table, "
                                                "skin and hands; default the demo room's table."),
        order: str = typer.Option(None, help="Joint order, comma-separated names or indices (default base first, "
                                             "then the arm in chain order)."),
        find_order: bool = typer.Option(False, "--find-order", help="Search the base-first orders for a clear one."),
        margin_mm: float = typer.Option(20.0, help="Clearance every sampled pose must keep (mm)."),
        step_mm: float = typer.Option(10.0, help="Largest motion of any C-arm point between samples (mm)."),
        out: Path = typer.Option(None, help="Write the JSON here (default: stdout)."),
    ) -> None:
        """Check a one-joint-at-a-time move for collisions (exit 1 when it collides or no order is clear)."""
        from carmnav.io import to_jsonable, write_json
        from carmnav.kinematics import JOINT_NAMES, load_device, parse_joints
        from carmnav.motion import check_path, environment_from_scene, plan_order

        dev = load_device(device)
        q0, q1 = parse_joints(start, dev, "--start"), parse_joints(goal, dev, "--goal")
        if session is not None:
            from carmnav.scene import load_session

            env = environment_from_scene(load_session(session, device=dev))
        else:
            env = _demo_environment(dev)
        if find_order:
            if order is not None:
                raise InputError("give either --order or --find-order, not both")
            p = plan_order(dev, q0, q1, env, margin_mm=margin_mm, step=step_mm)
            data = {"device": dev.name, "found": p.order is not None, "reason": p.reason, "orders_tried": p.tried,
                    "order": None if p.order is None else [JOINT_NAMES[j] for j in p.order],
                    "check": None if p.check is None else _check_dict(p.check)}
            ok = p.order is not None
        else:
            c = check_path(dev, q0, q1, _order(order), env, margin_mm=margin_mm, step=step_mm)
            data, ok = {"device": dev.name, **_check_dict(c)}, c.clear
        data = {"version": 1, **data}
        if out is not None:
            if out.resolve() in {Path(start).resolve(), Path(goal).resolve()}:
                raise InputError(f"--out {out} would overwrite an input")
            write_json(out, data)
        else:
            typer.echo(json.dumps(to_jsonable(data), indent=2))
        if not ok:
            typer.echo(f"carmnav: {data.get('reason') or data.get('message')}", err=True)
            raise typer.Exit(1)
