"""X-ray files: an image (.npy, .png, .tif, DICOM) with a JSON geometry sidecar (docs/conventions.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carmnav._atomic import atomic_write
from carmnav.errors import FormatError, GeometryError
from carmnav.geometry import Projector
from carmnav.io._json import read_json, write_json
from carmnav.io._transform_file import parse_matrix

__all__ = ["IMAGE_SUFFIXES", "PNG_WINDOW_PERCENTILES", "XRay", "geometry_dict", "png_window", "read_image",
           "read_xray", "write_dicom", "write_image", "write_xray"]

#: Image formats an X-ray file can name (read and written).
IMAGE_SUFFIXES = (".npy", ".png", ".tif", ".tiff", ".dcm")


@dataclass(frozen=True, eq=False)
class XRay:
    """image : (rows, cols) float; values : "line_integral" or "intensity"; projector posed in the tracker."""

    image: np.ndarray
    projector: Projector
    values: str = "line_integral"

    def line_integral(self, i0: float | None = None) -> np.ndarray:
        """The image as line integrals (log-converted if stored as intensity; I0 = the maximum by default)."""
        if self.values == "line_integral":
            return np.asarray(self.image, dtype=np.float32)
        img = np.asarray(self.image, dtype=np.float64)
        i0 = float(img.max()) if i0 is None else i0
        return (-np.log(np.clip(img, 1e-6 * i0, None) / i0)).astype(np.float32)


def read_image(path) -> np.ndarray:
    """A 2D image array (rows, cols) from .npy, .png, .tif/.tiff or DICOM."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: image file not found")
    sfx = path.suffix.lower()
    try:
        if sfx == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif sfx in (".png", ".jpg", ".jpeg"):
            from PIL import Image

            arr = np.asarray(Image.open(path))
        elif sfx in (".tif", ".tiff"):
            import tifffile

            arr = tifffile.imread(path)
        elif sfx in (".dcm", ""):
            import pydicom
            from pydicom.pixels import apply_modality_lut

            ds = pydicom.dcmread(path)
            arr = apply_modality_lut(ds.pixel_array, ds)  # RescaleSlope / RescaleIntercept
        else:
            raise FormatError(f"{path}: unknown image format {sfx!r}; use .npy, .png, .tif or DICOM")
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: image could not be read ({type(e).__name__}: {e})") from None
    arr = np.asarray(arr)
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool) or np.iscomplexobj(arr):
        raise FormatError(f"{path}: pixel type {arr.dtype} is not numeric; an X-ray image holds real numbers")
    if arr.ndim == 3 and arr.shape[2] in (3, 4) and sfx != ".npy":  # colour pictures (PNG, TIFF, DICOM RGB) to grey
        arr = arr[..., :3].mean(axis=2)
    if arr.ndim != 2:
        raise FormatError(f"{path}: an X-ray image must be 2D, got shape {arr.shape}")
    return arr.astype(np.float32)


#: Percentiles of the body's pixels that PNG levels 0 and 255 stand for (:func:`png_window`): wide enough that
#: the body's own range is kept, narrow enough that a few extreme pixels (a metal marker, a hot pixel, air at the
#: detector edge) do not crush the contrast of the rest into a few grey levels.
PNG_WINDOW_PERCENTILES = (0.5, 99.5)


def png_window(image, body=None) -> tuple[float, float]:
    """(lo, hi): the values that PNG levels 0 and 255 stand for, the :data:`PNG_WINDOW_PERCENTILES` of the pixels
    inside ``body`` (a boolean (rows, cols) mask, e.g. the rays that cross the patient; None: every pixel).

    Falls back to the body's min..max when the percentiles coincide, and to the whole image when the body is
    empty."""
    img = np.asarray(image, dtype=np.float64)
    vals = img[np.asarray(body, dtype=bool)] if body is not None else img.ravel()
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        vals = img[np.isfinite(img)]
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(vals, PNG_WINDOW_PERCENTILES))
    if hi <= lo:
        lo, hi = float(vals.min()), float(vals.max())
    return lo, hi


def write_dicom(path, image: np.ndarray, projector: Projector | None = None, description: str = "carmnav DRR") -> Path:
    """A secondary-capture style DX file: 16-bit pixels with RescaleSlope/Intercept back to the float values;
    with a ``projector``, its pixel spacing and source-to-detector distance too."""
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, SecondaryCaptureImageStorage, generate_uid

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
    if projector is not None:
        ds.ImagerPixelSpacing = [f"{s:.10g}" for s in projector.pixel_spacing_mm]  # row, column
        ds.DistanceSourceToDetector = f"{projector.sdd_mm:.10g}"
    ds.PixelData = pixels.tobytes()
    return atomic_write(Path(path), lambda p: pydicom.dcmwrite(p, ds, enforce_file_format=True), suffix=".dcm")


def write_image(path, image: np.ndarray, window: tuple[float, float] | None = None,
                projector: Projector | None = None) -> Path:
    """Write an image: .npy keeps float values; .png is scaled to 8 bits (``window`` = the values of levels 0 and
    255, default min..max; see :func:`png_window`); .tif float32; .dcm 16 bits with the rescale back to the values
    (:func:`write_dicom`, ``projector`` for its geometry tags)."""
    path = Path(path)
    sfx = path.suffix.lower()
    img = np.asarray(image, dtype=np.float32)
    if sfx == ".npy":
        return atomic_write(path, lambda p: np.save(p, img), suffix=".npy")
    if sfx == ".png":
        from PIL import Image

        lo, hi = window if window is not None else (float(img.min()), float(img.max()))
        scaled = np.clip((img - lo) / max(hi - lo, 1e-12), 0, 1)
        u8 = (scaled * 255 + 0.5).astype(np.uint8)
        return atomic_write(path, lambda p: Image.fromarray(u8).save(p, format="PNG"), suffix=".png")
    if sfx in (".tif", ".tiff"):
        import tifffile

        return atomic_write(path, lambda p: tifffile.imwrite(p, img), suffix=sfx)
    if sfx == ".dcm":
        return write_dicom(path, img, projector)
    raise FormatError(f"{path}: cannot write image format {sfx!r}; use {', '.join(IMAGE_SUFFIXES)}")


def read_xray(path) -> XRay:
    """Read an X-ray JSON file and the image it names (relative to the JSON file's folder)."""
    path = Path(path)
    data = read_json(path, "X-ray file")
    missing = [k for k in ("image", "tracker_from_source", "sdd_mm", "size_px", "pixel_spacing_mm") if k not in data]
    if missing:
        raise FormatError(f"{path}: X-ray file lacks {', '.join(missing)} (see docs/conventions.md)")
    if not isinstance(data["image"], str) or not data["image"]:
        raise FormatError(f"{path}: \"image\" must be a file name (relative to the JSON file), got {data['image']!r}")
    image = read_image(path.parent / data["image"])
    try:
        projector = Projector(
            sdd_mm=float(data["sdd_mm"]),
            size_px=tuple(data["size_px"]),
            pixel_spacing_mm=tuple(data["pixel_spacing_mm"]),
            principal_point_px=tuple(data["principal_point_px"]) if data.get("principal_point_px") else None,
            tracker_from_source=parse_matrix(data["tracker_from_source"], f"{path} tracker_from_source"),
        )
    except (GeometryError, TypeError, ValueError, OverflowError) as e:
        raise FormatError(f"{path}: invalid geometry: {e}") from None
    if image.shape != projector.size_px:
        raise FormatError(f"{path}: image is {image.shape[0]}x{image.shape[1]} pixels but the geometry says "
                          f"size_px {list(projector.size_px)}; make them agree")
    if not np.all(np.isfinite(image)):
        raise FormatError(f"{path}: the image has {int(np.sum(~np.isfinite(image)))} NaN or infinite pixels")
    if "png_window" in data and Path(data["image"]).suffix.lower() == ".png":
        image = _levels_to_values(image, data["png_window"], path)
    values = data.get("values", "line_integral")
    if values not in ("line_integral", "intensity"):
        raise FormatError(f"{path}: \"values\" must be 'line_integral' or 'intensity', got {values!r}")
    return XRay(image, projector, values)


def _levels_to_values(levels: np.ndarray, window, path) -> np.ndarray:
    """The values an 8-bit PNG's levels stand for: level 0 is ``window[0]``, level 255 ``window[1]`` (the sidecar's
    ``png_window``, written by :func:`write_xray`); pixels the window clipped stay at its ends."""
    try:
        lo, hi = (float(v) for v in window)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: \"png_window\" must be two numbers [lo, hi], got {window!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise FormatError(f"{path}: \"png_window\" must be two finite numbers with lo < hi, got {window!r}")
    if levels.max(initial=0) > 255:
        raise FormatError(f"{path}: \"png_window\" is for 8-bit PNGs, but the image has levels up to "
                          f"{levels.max()}; remove png_window or write an 8-bit PNG")
    return (lo + levels.astype(np.float64) * ((hi - lo) / 255.0)).astype(np.float32)


def write_xray(json_path, image: np.ndarray, projector: Projector, values: str = "line_integral",
               image_name: str | None = None, body=None, **extra) -> Path:
    """Write the image (default: ``<stem>.npy`` beside the JSON; format by the suffix of ``image_name``) and its
    geometry sidecar, the X-ray file of docs/conventions.md; returns the sidecar's path.

    A PNG is windowed on ``body`` (a boolean (rows, cols) mask of the pixels inside the patient; None: every
    pixel) by :func:`png_window`, and the sidecar records ``png_window`` = [lo, hi] (the values of levels 0 and
    255) and ``png_window_percentiles``. ``extra`` keys are added to the sidecar."""
    json_path = Path(json_path)
    image_name = image_name or (json_path.stem + ".npy")
    img = np.asarray(image, dtype=np.float32)
    window = None
    if Path(image_name).suffix.lower() == ".png":
        window = png_window(img, body)
        extra = {**extra, "png_window": list(window), "png_window_percentiles": list(PNG_WINDOW_PERCENTILES),
                 "png_window_pixels": "all" if body is None else "body"}
    write_image(json_path.parent / image_name, img, window=window, projector=projector)
    return write_json(json_path, {"image": image_name, "values": values, **geometry_dict(projector), **extra})


def geometry_dict(projector: Projector) -> dict:
    """The geometry keys of an X-ray file (docs/conventions.md) for ``projector``."""
    return {
        "tracker_from_source": projector.tracker_from_source,
        "sdd_mm": projector.sdd_mm,
        "size_px": list(projector.size_px),
        "pixel_spacing_mm": list(projector.pixel_spacing_mm),
        "principal_point_px": list(projector.principal_point_px),
    }
