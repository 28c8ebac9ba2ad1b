"""Versioned JSON files (``"version": 1``) read and written safely."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from carmnav._atomic import atomic_write
from carmnav.errors import FormatError

__all__ = ["read_json", "write_json", "to_jsonable"]


def to_jsonable(obj):
    """Convert numpy scalars and arrays (recursively) to plain Python for ``json``."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        f = float(obj)
        return f if np.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def read_json(path, kind: str = "file") -> dict:
    """Read a carmnav JSON file, checking that it is an object with ``"version": 1``."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: {kind} not found")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise FormatError(f"{path}: {kind} cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise FormatError(f"{path}: not valid JSON (not UTF-8 text: {e.reason} at byte {e.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise FormatError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict):
        raise FormatError(f"{path}: a {kind} must be a JSON object")
    version = data.get("version")
    if version != 1 or isinstance(version, bool):  # JSON true == 1 in Python
        raise FormatError(f"{path}: unsupported or missing \"version\" ({version!r}); carmnav reads version 1")
    return data


def write_json(path, data: dict) -> Path:
    """Write ``data`` (with ``"version": 1`` first) as indented JSON, atomically."""
    payload = {"version": 1, **{k: v for k, v in data.items() if k != "version"}}
    text = json.dumps(to_jsonable(payload), indent=2) + "\n"
    return atomic_write(path, lambda p: p.write_text(text), suffix=".json")
