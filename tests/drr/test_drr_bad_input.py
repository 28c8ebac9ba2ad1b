"""Bad input: clear errors, no crash, no hang."""

from __future__ import annotations

import numpy as np
import pytest
from drr_helpers import look_at

from carmnav.ct import Volume
from carmnav.drr import prepare, render
from carmnav.errors import GeometryError, InputError, VolumeFileError
from carmnav.geometry import Projector


@pytest.fixture(scope="module")
def small():
    return Volume(np.zeros((8, 8, 8), np.float32), np.eye(4))


def test_empty_volumes(small):
    with pytest.raises(VolumeFileError, match="empty"):
        Volume(np.zeros((0, 4, 4), np.float32), np.eye(4))
    air = Volume(np.full((8, 8, 8), -1000.0, np.float32), np.eye(4))
    with pytest.raises(VolumeFileError, match="nothing to render"):
        prepare(air)
    proj = look_at([0, 0, 0], [0, 0, 1.0], 100.0, size=(4, 4))
    assert np.all(render(prepare(air, crop=False), np.eye(4), proj) == 0)


def test_bad_geometry(small):
    with pytest.raises(GeometryError):
        Projector(-1000.0, (4, 4), (1.0, 1.0))  # detector behind the source
    with pytest.raises(GeometryError):
        Projector(1000.0, (4, 4), (0.0, 1.0))  # zero spacing
    with pytest.raises(GeometryError):
        Projector(1000.0, (4, 4), (-0.5, 1.0))
    with pytest.raises(GeometryError, match="limit"):
        Projector(1000.0, (100000, 100000), (0.1, 0.1))
    with pytest.raises(VolumeFileError, match="singular"):
        Volume(np.zeros((4, 4, 4), np.float32), np.diag([1.0, 0.0, 1.0, 1.0]))
    proj = look_at([0, 0, 0], [0, 0, 1.0], 100.0, size=(4, 4))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(GeometryError):
        render(small, bad, proj)
    with pytest.raises(GeometryError):
        render(small, np.ones((3, 3)), proj)
    with pytest.raises(GeometryError):
        render(small, np.diag([2.0, 1, 1, 1]), proj)  # not rigid


def test_batch_too_large_is_refused_before_allocating(small):
    proj = Projector(1000.0, (8192, 8192), (0.1, 0.1))
    with pytest.raises(GeometryError, match="limit"):
        render(small, np.stack([np.eye(4)] * 2), proj)


def test_bad_options(small):
    proj = look_at([0, 0, 0], [0, 0, 1.0], 100.0, size=(4, 4))
    with pytest.raises(InputError, match="method"):
        render(small, np.eye(4), proj, method="magic")
    with pytest.raises(InputError, match="level"):
        render(small, np.eye(4), proj, level=-1)
    with pytest.raises(InputError, match="hu_range"):
        prepare(small, hu_range=(100.0, -100.0))
    with pytest.raises(InputError, match="mu_water"):
        prepare(small, mu_water_per_mm=float("nan"))
    with pytest.raises(InputError, match="Volume"):
        render(np.zeros((4, 4, 4)), np.eye(4), proj)
    with pytest.raises(InputError, match="Projector"):
        render(small, np.eye(4), "projector")
