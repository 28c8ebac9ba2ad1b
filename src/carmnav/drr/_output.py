"""Writing rendered images with their geometry: .npy, .png, .tif or DICOM, plus the JSON X-ray sidecar.

One writer of the X-ray format (docs/conventions.md) exists: :func:`carmnav.io.write_xray`; this module only
names the sidecar after the image (``drr.png`` -> ``drr.json``). PNG files are 8-bit, windowed on the body
(:func:`carmnav.io.png_window`); their sidecar records ``png_window`` = [lo, hi], the values that 0 and 255
stand for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav.errors import FormatError
from carmnav.geometry import Projector
from carmnav.io import IMAGE_SUFFIXES, write_dicom, write_xray

__all__ = ["IMAGE_SUFFIXES", "sidecar_path", "write_dicom", "write_rendered"]


def sidecar_path(out: Path) -> Path:
    """``drr.png`` -> ``drr.json``."""
    return Path(out).with_suffix(".json")


def write_rendered(out: Path, image: np.ndarray, projector: Projector, values: str = "line_integral",
                   body=None, **extra) -> tuple[Path, Path]:
    """Write ``image`` (rows, cols) to ``out`` (format by suffix) and its JSON sidecar; returns both paths.

    body : boolean (rows, cols) mask of the pixels inside the patient, the window of a PNG (None: every pixel)."""
    out = Path(out)
    sfx = out.suffix.lower()
    if sfx not in IMAGE_SUFFIXES:
        raise FormatError(f"{out}: unknown image format {sfx!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    side = write_xray(sidecar_path(out), image, projector, values, image_name=out.name, body=body, **extra)
    return out, Path(side)
