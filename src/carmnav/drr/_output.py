"""Writing rendered images with their geometry: .npy, .png, .tif or DICOM, plus the JSON X-ray sidecar.

The sidecar is the X-ray format of docs/conventions.md (``image``, ``values``, ``tracker_from_source``,
``sdd_mm``, ``size_px``, ``pixel_spacing_mm``, ``principal_point_px``); PNG files are 8-bit, so their sidecar
also records ``png_window`` = [lo, hi], the values that 0 and 255 stand for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav.errors import FormatError
from carmnav.geometry import Projector

__all__ = ["IMAGE_SUFFIXES", "sidecar_path", "write_dicom", "write_rendered"]

IMAGE_SUFFIXES = (".npy", ".png", ".tif", ".tiff", ".dcm")


def sidecar_path(out: Path) -> Path:
    """``drr.png`` -> ``drr.json``."""
    return Path(out).with_suffix(".json")


def write_dicom(path: Path, image: np.ndarray, projector: Projector, description: str = "carmnav DRR") -> Path:
    """A secondary-capture style DX file: 16-bit pixels with RescaleSlope/Intercept back to the float values."""
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, SecondaryCaptureImageStorage, generate_uid

    from carmnav.ct import atomic_write

    img = np.asarray(image, dtype=np.float64)
    lo, hi = float(img.min()), float(img.max())
    slope = (hi - lo) / 65535.0 if hi > lo else 1.0
    pixels = np.round((img - lo) / slope).clip(0, 65535).astype(np.uint16)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = SecondaryCaptureImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = generate_uid()
    ds.SeriesInstanceUID = generate_uid()
    ds.Modality = "DX"
    ds.SeriesDescription = description
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = 16
    ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 0
    ds.RescaleIntercept = f"{lo:.10g}"
    ds.RescaleSlope = f"{slope:.10g}"
    ds.ImagerPixelSpacing = [f"{s:.10g}" for s in projector.pixel_spacing_mm]  # row, column
    ds.DistanceSourceToDetector = f"{projector.sdd_mm:.10g}"
    ds.PixelData = pixels.tobytes()
    return atomic_write(Path(path), lambda p: pydicom.dcmwrite(p, ds, enforce_file_format=True), suffix=".dcm")


def write_rendered(out: Path, image: np.ndarray, projector: Projector, values: str = "line_integral",
                   **extra) -> tuple[Path, Path]:
    """Write ``image`` (rows, cols) to ``out`` (format by suffix) and its JSON sidecar; returns both paths."""
    from carmnav.io import geometry_dict, write_image, write_json

    out = Path(out)
    sfx = out.suffix.lower()
    if sfx not in IMAGE_SUFFIXES:
        raise FormatError(f"{out}: unknown image format {sfx!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    img = np.asarray(image, dtype=np.float32)
    if sfx == ".dcm":
        write_dicom(out, img, projector)
    elif sfx == ".png":
        window = (float(img.min()), float(img.max()))
        write_image(out, img, window=window)
        extra = {**extra, "png_window": list(window)}
    else:
        write_image(out, img)
    side = write_json(sidecar_path(out), {"image": out.name, "values": values, **geometry_dict(projector), **extra})
    return out, Path(side)
