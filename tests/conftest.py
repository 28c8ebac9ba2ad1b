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


# A native crash (a segfault in a compiled library) kills an xdist worker with only "node down: Not properly
# terminated". Each worker writes its faulthandler traceback to a file; the controller prints any that are not empty,
# so a CI log says which call crashed.
_CRASH_DIR = Path(__file__).resolve().parents[1] / ".pytest-crash"


@pytest.hookimpl(trylast=True)  # after pytest's own faulthandler plugin, which points it at stderr
def pytest_configure(config):
    import os

    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:
        return
    import faulthandler

    _CRASH_DIR.mkdir(exist_ok=True)
    config._carmnav_crash_log = open(_CRASH_DIR / f"{worker}.log", "w")  # noqa: SIM115 (lives as long as the worker)
    faulthandler.enable(file=config._carmnav_crash_log, all_threads=True)


def pytest_sessionfinish(session):
    import os

    if os.environ.get("PYTEST_XDIST_WORKER") is not None or not _CRASH_DIR.is_dir():
        return
    for log in sorted(_CRASH_DIR.glob("*.log")):
        text = log.read_text(errors="replace").strip()
        if text:
            print(f"\n--- native crash in xdist worker {log.stem} (faulthandler) ---\n{text}")
