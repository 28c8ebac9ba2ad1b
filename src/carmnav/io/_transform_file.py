"""Transform files: ``{"version": 1, "from": "ct", "to": "tracker", "matrix": [[4x4]]}``."""

from __future__ import annotations

import numpy as np

from carmnav.errors import FormatError, GeometryError
from carmnav.geometry import check_rigid
from carmnav.io._json import read_json, write_json

__all__ = ["read_transform", "write_transform", "parse_matrix"]


def parse_matrix(value, name: str) -> np.ndarray:
    """A rigid 4x4 from a nested list, with a :class:`FormatError` naming ``name`` when it is not one."""
    try:
        return check_rigid(np.asarray(value, dtype=float), name)
    except (TypeError, ValueError, OverflowError, GeometryError) as e:
        raise FormatError(f"{name}: {e}") from None


def read_transform(path, expect_from: str | None = None, expect_to: str | None = None) -> np.ndarray:
    """Read ``to_from_from`` from a transform file; checks the frame names when expected ones are given."""
    data = read_json(path, "transform file")
    if "matrix" not in data:
        raise FormatError(f"{path}: a transform file needs a \"matrix\" (4x4)")
    for key, want in (("from", expect_from), ("to", expect_to)):
        got = data.get(key)
        if want is not None and got is not None and got != want:
            raise FormatError(f"{path}: transform goes {data.get('from')} -> {data.get('to')}; "
                              f"expected {expect_from} -> {expect_to}")
    return parse_matrix(data["matrix"], f"{path} matrix")


def write_transform(path, a_from_b: np.ndarray, from_frame: str, to_frame: str, **extra):
    """Write a transform file mapping ``from_frame`` points to ``to_frame``."""
    return write_json(path, {"from": from_frame, "to": to_frame, "matrix": np.asarray(a_from_b), **extra})
