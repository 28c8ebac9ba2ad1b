"""X-ray files: an image (.npy, .png, .tif, DICOM) with a JSON geometry sidecar (docs/conventions.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carmnav.errors import FormatError, GeometryError
from carmnav.geometry import Projector
from carmnav.io._json import read_json, write_json
from carmnav.io._transform_file import parse_matrix

__all__ = ["XRay", "geometry_dict", "read_xray", "write_xray", "read_image", "write_image"]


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


def write_image(path, image: np.ndarray, window: tuple[float, float] | None = None) -> Path:
    """Write an image: .npy keeps float values; .png is scaled to 8 bits (``window`` or min..max); .tif float32."""
    from carmnav.ct import atomic_write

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
    raise FormatError(f"{path}: cannot write image format {sfx!r}; use .npy, .png or .tif")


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
    values = data.get("values", "line_integral")
    if values not in ("line_integral", "intensity"):
        raise FormatError(f"{path}: \"values\" must be 'line_integral' or 'intensity', got {values!r}")
    return XRay(image, projector, values)


def write_xray(json_path, image: np.ndarray, projector: Projector, values: str = "line_integral",
               image_name: str | None = None, **extra) -> Path:
    """Write the image (default: ``<stem>.npy`` beside the JSON) and its geometry sidecar."""
    json_path = Path(json_path)
    image_name = image_name or (json_path.stem + ".npy")
    write_image(json_path.parent / image_name, image)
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
