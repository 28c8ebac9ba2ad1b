"""What the docs say registration renders is what it renders (issue 9): ``method="fast"``, the exact path in
column runs, equal to the simulator's Siddon line integrals up to float32 rounding; no "Joseph" claim."""

import inspect
from pathlib import Path

import numpy as np

from carmnav.drr import render
from carmnav.registration import _register, prepared_volume

ROOT = Path(__file__).resolve().parents[2]


def test_registration_renders_fast_and_fast_equals_exact(scene):
    assert 'method="fast"' in inspect.getsource(_register._Stage.drrs)
    vol = prepared_volume(scene.phantom.volume)
    p = scene.projectors[0]
    fast = render(vol, scene.truth, p, method="fast").astype(float)
    exact = render(vol, scene.truth, p, method="exact").astype(float)
    assert np.abs(fast - exact).max() <= 1e-4 * np.abs(exact).max()


def test_docs_do_not_claim_a_joseph_renderer_or_no_inverse_crime():
    for rel in ("docs/registration.md", "benchmarks/README_registration.md", "benchmarks/registration.py"):
        text = (ROOT / rel).read_text()
        assert "Joseph" not in text and "no inverse crime" not in text, rel
        assert 'method="fast"' in text, rel
