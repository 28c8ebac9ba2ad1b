"""A small simulated room (2 mm phantom, 64 px detector) with the demo planning stage's plan."""

import pytest


@pytest.fixture(scope="session")
def sim_setup(tmp_path_factory):
    from carmnav.demo import _stage_planning
    from carmnav.demo._context import DemoContext
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.planning import read_plan
    from carmnav.sim import make_room, room_spec

    out = tmp_path_factory.mktemp("simroom")
    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    ctx = DemoContext(out, quick=True, state={"phantom": ph})
    _stage_planning.run(ctx)
    plan = read_plan(out / "planning" / "plan.json")
    r0 = default_room(ph)
    spec = room_spec(r0.tracker_from_ct, r0.table_min_mm, r0.table_max_mm, demo_base_pose(), phantom_spacing_mm=2.0,
                     detector_factor=16)
    return {"phantom": ph, "plan": plan, "spec": spec, "room": make_room(spec, ph), "truth": r0.tracker_from_ct,
            "roi": ctx.roi}
