"""The fast kernel against the oracle on the real chest CT (skipped when ../shared/data is absent)."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at, ncc

from carmnav.drr import prepare, render


@pytest.fixture(scope="module")
def chest_prepared(chest):
    return prepare(chest)


@pytest.mark.parametrize("direction", [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.8, 0.33]])
def test_fast_matches_oracle_on_chest_ct(chest, chest_prepared, direction):
    proj = look_at(chest.centre_ct(), direction, 600.0, size=(96, 96), spacing=4.0)
    exact = render(chest_prepared, np.eye(4), proj, method="exact")
    fast = render(chest_prepared, np.eye(4), proj, method="fast")
    joseph = render(chest_prepared, np.eye(4), proj, method="joseph")
    assert exact.max() > 3.0
    assert ncc(fast, exact) >= 0.9999
    assert np.abs(fast - exact).max() <= 1e-5 * exact.max()
    assert ncc(joseph, exact) >= 0.999
    assert np.abs(joseph - exact).max() <= 0.06 * exact.max()
