"""The JSON file formats of docs/conventions.md: transforms, X-rays with geometry, and the versioned JSON base.

Stages add their own formats here (joint configurations, IK targets, plans)."""

from carmnav.io._json import read_json, to_jsonable, write_json
from carmnav.io._transform_file import parse_matrix, read_transform, write_transform
from carmnav.io._xray_file import XRay, geometry_dict, read_image, read_xray, write_image, write_xray

__all__ = [
    "XRay",
    "geometry_dict",
    "parse_matrix",
    "read_image",
    "read_json",
    "read_transform",
    "read_xray",
    "to_jsonable",
    "write_image",
    "write_json",
    "write_transform",
    "write_xray",
]
