"""A tiny experiment through the batch harness (one worker thread): every setting comes back, and the statistics
are those of the case records."""

import json

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.evaluation import read_results
from carmnav.evaluation._positioning import positioning_cases
from carmnav.sim import CALIBRATION_SEED, run_experiment


def test_tiny_experiment_returns_all_settings(sim_setup, tmp_path):
    res = run_experiment(sim_setup["spec"], sim_setup["plan"], sim_setup["truth"], tmp_path / "exp", n=1, seed=7,
                         room=sim_setup["room"], calibration_shots=4)
    json.dumps(res, allow_nan=False)
    assert res["failed"] == {}
    summ = res["summary"]
    assert set(summ["settings"]) == {"manual", "fixed", "mobile"}
    acc = res["acceptance"]
    assert len(acc["ccs"]) == 4 and acc["threshold"] == pytest.approx(np.median(acc["ccs"]))
    recs = {r.case_id: r.result for r in read_results(tmp_path / "exp")}
    assert recs == res["cases"] and len(recs) == 3
    for name, st in summ["settings"].items():
        runs = [r for r in recs.values() if r["base"] == name]
        assert st["runs"] == 1 and st["imaged"] + st["unreachable"] + st["blocked"] == 1
        imaged = [r for r in runs if r["cc"] is not None]
        if imaged:
            assert st["cc_mean"] == pytest.approx(imaged[0]["cc"])
            assert st["success_fraction"] == float(imaged[0]["cc"] >= acc["threshold"])
    g = summ["goals"]
    guided = [r for r in recs.values() if r["setting"] in (2, 3) and r["cc"] is not None]
    assert g["guided_collisions"] == sum(not r["path"]["collision_free"] for r in guided)
    assert g["guided_one_exposure_fraction"] == pytest.approx(np.mean([r["exposures"] == 1 for r in guided]))
    s3 = recs["s3-r000"]
    assert "fixed_base_reachable_at_start" in s3


def test_cases_keep_clear_of_the_calibration_seeds(sim_setup):
    with pytest.raises(InputError, match="calibration seed"):
        positioning_cases(2, sim_setup["spec"], {}, np.eye(4), 0.5, seed=CALIBRATION_SEED - 1)
    cases = positioning_cases(2, sim_setup["spec"], {}, np.eye(4), 0.5, seed=3)
    assert sorted({p["seed"] for p in cases.values()}) == [3, 4] and len(cases) == 6
