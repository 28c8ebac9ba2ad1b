"""The paper's positioning experiment (section 5.3) as a case function for :func:`run_cases`.

:func:`positioning_case` runs one seeded positioning in one of the three settings (1 manual, 2 IK guidance with
the base fixed, 3 8-DoF IK guidance) in the simulated room of :mod:`carmnav.sim` (rebuilt once per worker process
from its JSON spec); :func:`positioning_cases` makes the seeded cases. Lengths mm, angles rad in the params.
"""

from __future__ import annotations

import json
import threading

import numpy as np

from carmnav.errors import InputError

__all__ = ["SETTINGS", "positioning_case", "positioning_cases", "plan_for_cases"]

SETTINGS = {1: "manual", 2: "fixed", 3: "mobile"}
"""Setting number -> what moves: 1 the operator by eye, 2 guidance with the cart where it stands, 3 guidance with
the cart too."""

_FLOATING: dict[str, np.ndarray] = {}
_LOCK = threading.Lock()


def plan_for_cases(plan: dict) -> dict:
    """The JSON-able part of a plan (:func:`carmnav.planning.read_plan`) that a case needs: the planned source
    pose, where the base stands and the joint targets."""
    keys = ("tracker_from_source", "tracker_from_base", "joints_fixed_base", "joints_mobile_base")
    out = {}
    for k in keys:
        v = plan.get(k)
        out[k] = np.asarray(v, float).tolist() if k.startswith("tracker_from") and v is not None else v
    return json.loads(json.dumps(out))


def _floating(room, room_key: str, t_reg, t_plan) -> np.ndarray:
    from carmnav.sim import floating_image

    k = json.dumps([room_key, t_reg, t_plan])
    with _LOCK:
        img = _FLOATING.get(k)
        if img is None:
            img = floating_image(room, t_reg, t_plan)
            _FLOATING[k] = img
    return img


def positioning_case(setting: int, seed: int, room: dict, plan: dict, tracker_from_ct_registered, accept_cc: float,
                     base_start=None, fine: dict | None = None) -> dict:
    """One positioning run.

    setting : 1, 2 or 3 (:data:`SETTINGS`); seed : the run's seed (start, operator, tracker noise, X-ray noise);
    room : a :func:`carmnav.sim.room_spec`; plan : :func:`plan_for_cases`; tracker_from_ct_registered : (4, 4)
    the registration's pose (the floating image's); accept_cc : the acceptance threshold;
    base_start : None (drawn from the seed: near the nominal spot for settings 1 and 2, anywhere in the tracking
    volume for 3) or [base_x mm, base_y mm, base_yaw rad];
    fine : settings 2 and 3: the fine-alignment phase's :class:`carmnav.guidance.FineAlignment` keywords, or None.
    Returns the run's JSON-able result (:func:`carmnav.sim.guided_positioning`, :func:`carmnav.sim.
    manual_positioning`) with ``setting``, ``seed``, ``q_start`` and, for setting 3,
    ``fixed_base_reachable_at_start`` (would setting 2 reach the plan from this start).
    """
    from carmnav.sim import (
        anywhere_start,
        fixed_base_reachable,
        guided_positioning,
        manual_positioning,
        near_start,
        room_from_spec,
    )

    setting = int(setting)
    if setting not in SETTINGS:
        raise InputError(f"setting must be 1, 2 or 3, got {setting}")
    r = room_from_spec(room)
    floating = _floating(r, json.dumps(room, sort_keys=True), np.asarray(tracker_from_ct_registered, float).tolist(),
                         plan["tracker_from_source"])
    if base_start is None:
        q0 = anywhere_start(r, seed) if setting == 3 else near_start(r, seed)
    else:
        q0 = r.device.home.copy()
        q0[:3] = np.asarray(base_start, dtype=float)
    if setting == 1:
        res = manual_positioning(r, plan, q0, floating, accept_cc, seed=seed)
    else:
        res = guided_positioning(r, plan, SETTINGS[setting], q0, floating, accept_cc, seed=seed,
                                 tracker_from_ct_registered=np.asarray(tracker_from_ct_registered, float),
                                 fine=fine)
    res.update(setting=setting, seed=int(seed), q_start=q0.tolist())
    if setting == 3:
        res["fixed_base_reachable_at_start"] = fixed_base_reachable(r, plan, q0)
    return res


def positioning_cases(n: int, room: dict, plan: dict, tracker_from_ct_registered, accept_cc: float, *,
                      seed: int = 0, settings=(1, 2, 3), fine: dict | None = None) -> dict[str, dict]:
    """{case_id: params}: ``n`` repetitions of each setting; repetition k of every setting uses seed ``seed + k``
    (one repetition set: the three settings with the same seed). Seeds must stay below the calibration seed.
    fine : the guided settings' fine-alignment keywords (:func:`positioning_case`), or None."""
    from carmnav.sim import CALIBRATION_SEED

    if int(n) < 1:
        raise InputError(f"the number of repetitions must be >= 1, got {n}")
    if seed + n > CALIBRATION_SEED:
        raise InputError(f"run seeds must stay below the calibration seed {CALIBRATION_SEED}; use a smaller seed")
    t_reg = np.asarray(tracker_from_ct_registered, float).tolist()
    extra = {} if fine is None else {"fine": json.loads(json.dumps(fine))}
    return {f"s{s}-r{k:03d}": {"setting": int(s), "seed": int(seed + k), "room": room, "plan": plan,
                               "tracker_from_ct_registered": t_reg, "accept_cc": float(accept_cc),
                               **(extra if s != 1 else {})}
            for k in range(int(n)) for s in settings}
