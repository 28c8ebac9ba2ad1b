"""Shared fixtures: the phantom (coarse, cached per session) and the optional real chest CT."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CHEST_CT = SHARED_DATA / "chest-ct"


@pytest.fixture(scope="session")
def phantom_coarse():
    """The default-seed phantom at 2 mm spacing (fast; same anatomy as the 1 mm default)."""
    from carmnav.phantom import PhantomConfig, make_phantom

    return make_phantom(0, PhantomConfig(spacing_mm=2.0))


@pytest.fixture(scope="session")
def chest_ct_dir():
    if not (CHEST_CT / "ct.nii.gz").exists():
        pytest.skip(f"real chest CT not present at {CHEST_CT} (only in the development checkout's ../shared/data)")
    return CHEST_CT
