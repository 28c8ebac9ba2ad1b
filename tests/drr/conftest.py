"""Fixtures of the DRR tests: the spine phantom (2 mm voxels) and the chest CT (skipped when absent)."""

from __future__ import annotations

import pytest
from drr_helpers import CHEST


@pytest.fixture(scope="session")
def phantom():
    from carmnav.phantom import PhantomConfig, make_phantom

    return make_phantom(0, PhantomConfig(spacing_mm=2.0))


@pytest.fixture(scope="session")
def chest():
    if not CHEST.exists():
        pytest.skip(f"chest CT not found at {CHEST} (../shared/data/chest-ct)")
    from carmnav.ct import load_volume

    return load_volume(CHEST)
