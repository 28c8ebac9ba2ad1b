"""Real registration cases through the harness (2 worker processes) equal the same cases run serially here, and
are right: the ground truth of the simulation is recovered."""

from __future__ import annotations

import pytest

pytest.importorskip("distributed")

from carmnav.evaluation import phantom_registration_case, phantom_registration_cases, run_cases  # noqa: E402

SCENE = {"phantom_spacing_mm": 2.0, "size_px": 96, "pixel_spacing_mm": 3.0}



# A dask LocalCluster of worker processes: run apart from the parallel suite (see README's test command).
pytestmark = pytest.mark.cluster

def test_registration_cases_on_the_cluster_equal_a_serial_run(tmp_path):
    cases = phantom_registration_cases(2, seed=0, max_translation_mm=10.0, max_rotation_deg=5.0, **SCENE)
    batch = run_cases(phantom_registration_case, cases, tmp_path / "r", workers=2, progress=False)
    assert not batch.failed, [r.error for r in batch.failed]
    serial = {c: phantom_registration_case(**p) for c, p in cases.items()}
    for c, s in serial.items():
        d = batch.results()[c]
        assert d["initial_mtre_mm"] == pytest.approx(s["initial_mtre_mm"], abs=1e-9)
        assert d["final_mtre_mm"] == pytest.approx(s["final_mtre_mm"], abs=1e-3)
        assert d["converged"] == s["converged"]
        # The simulation's truth: from up to 10 mm / 5 deg off, the pose comes back to well under a millimetre.
        assert d["final_mtre_mm"] < 0.5 < d["initial_mtre_mm"]
