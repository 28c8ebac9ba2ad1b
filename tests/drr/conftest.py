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


@pytest.fixture(scope="module")
def ct_dir(tmp_path_factory, phantom):
    """A folder with the phantom as the CLI reads it: ct.nii.gz, labels.nii.gz, labels.csv (one per test module,
    so a module may change its files)."""
    from carmnav.ct import save_labels, save_volume, write_label_table

    d = tmp_path_factory.mktemp("drr_cli")
    save_volume(phantom.volume, d / "ct.nii.gz")
    save_labels(phantom.labels, d / "labels.nii.gz")
    write_label_table(phantom.labels.names, d / "labels.csv")
    return d
