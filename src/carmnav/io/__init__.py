"""The JSON file formats of docs/conventions.md: transforms, X-rays with geometry, and the versioned JSON base.

Stages add their own formats here (joint configurations, IK targets, plans). Every file is written atomically
(:func:`atomic_write`). This package knows no CT stage: it imports only ``carmnav.geometry`` and
``carmnav.errors``.
"""

from carmnav._atomic import atomic_write, ensure_folder
from carmnav.io._json import read_json, to_jsonable, write_json
from carmnav.io._transform_file import parse_matrix, read_transform, write_transform
from carmnav.io._xray_file import (
    IMAGE_SUFFIXES,
    PNG_WINDOW_PERCENTILES,
    XRay,
    geometry_dict,
    png_window,
    read_image,
    read_xray,
    write_dicom,
    write_image,
    write_xray,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "PNG_WINDOW_PERCENTILES",
    "XRay",
    "atomic_write",
    "ensure_folder",
    "geometry_dict",
    "parse_matrix",
    "png_window",
    "read_image",
    "read_json",
    "read_transform",
    "read_xray",
    "to_jsonable",
    "write_dicom",
    "write_image",
    "write_json",
    "write_transform",
    "write_xray",
]
