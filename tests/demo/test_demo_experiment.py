"""The demo's experiment stage in quick mode: the three settings, the figures, JSON-able results."""

import json

import numpy as np

from carmnav.demo import _stage_experiment, _stage_planning
from carmnav.demo._context import DemoContext
from carmnav.phantom import PhantomConfig, make_phantom


def test_experiment_stage_quick(tmp_path):
    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    ctx = DemoContext(tmp_path, quick=True, state={"phantom": ph})
    _stage_planning.run(ctx)
    res = _stage_experiment.run(ctx)
    out = res.results
    json.dumps(out, allow_nan=False)
    assert out["n"] == _stage_experiment.N_QUICK
    assert set(out["summary"]["settings"]) == {"manual", "fixed", "mobile"}
    assert out["failed"] == {}
    assert len(res.section.figures) == 2 and all(f[1][:4] == b"\x89PNG" for f in res.section.figures)
    # every number of the per-setting table is the summary's
    per = dict(res.section.tables[0][1])
    st = out["summary"]["settings"]["mobile"]
    assert per["3 IK, 8 DoF: cc_mean"] == round(st["cc_mean"], 3)
    assert np.isclose(out["sections"]["registration"]["rotation_deg"], 0.0)  # no registration ran: the truth
    assert (tmp_path / "experiment" / "results.jsonl").is_file()
