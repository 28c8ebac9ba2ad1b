"""CT volumes and label maps: reading (NIfTI, DICOM, NRRD, MetaImage), HU to attenuation, ROIs, isosurfaces.

Arrays are indexed by voxel (i, j, k); ``ct_from_voxel`` maps voxel centres to the CT frame (RAS+, mm).
"""

from carmnav.ct._attenuation import MU_WATER_PER_MM, hu_to_mu, mu_to_hu
from carmnav.ct._io import (
    RAS_FROM_LPS,
    atomic_write,
    load_labels,
    load_volume,
    read_label_table,
    save_labels,
    save_volume,
    write_label_table,
)
from carmnav.ct._mesh import Mesh, isosurface, mask_surface, read_ply, write_ply
from carmnav.ct._roi import ROI, roi
from carmnav.ct._volume import LabelMap, Volume, validate_affine

__all__ = [
    "MU_WATER_PER_MM",
    "RAS_FROM_LPS",
    "ROI",
    "LabelMap",
    "Mesh",
    "Volume",
    "atomic_write",
    "hu_to_mu",
    "isosurface",
    "load_labels",
    "load_volume",
    "mask_surface",
    "mu_to_hu",
    "read_label_table",
    "read_ply",
    "roi",
    "save_labels",
    "save_volume",
    "validate_affine",
    "write_label_table",
    "write_ply",
]
