"""Helpers for the CT tests: ITK images and DICOM series written from an array and a RAS affine."""

import numpy as np
import SimpleITK as sitk

LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def itk_image(arr, ct_from_voxel):
    lps = LPS_FROM_RAS @ ct_from_voxel
    spacing = np.linalg.norm(lps[:3, :3], axis=0)
    img = sitk.GetImageFromArray(np.ascontiguousarray(arr.transpose(2, 1, 0)))
    img.SetSpacing(spacing.tolist())
    img.SetDirection((lps[:3, :3] / spacing).ravel().tolist())
    img.SetOrigin(lps[:3, 3].tolist())
    return img


def write_dicom_series(folder, arr, a, slice_thickness_mm=2.0):
    """One CT DICOM file per k slice with ImagePositionPatient / ImageOrientationPatient in LPS."""
    folder.mkdir()
    img = itk_image(arr, a)
    direction = np.array(img.GetDirection()).reshape(3, 3)
    iop = "\\".join(f"{x:.10f}" for x in np.r_[direction[:, 0], direction[:, 1]])
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    series = "1.2.826.0.1.3680043.2.1125.1.42"
    for k in range(arr.shape[2]):
        sl = img[:, :, k]
        for tag, value in [("0008|0060", "CT"), ("0020|000d", "1.2.826.0.1.3680043.2.1125.1.41"),
                           ("0020|000e", series), ("0020|0013", str(k + 1)), ("0020|0037", iop),
                           ("0020|0032", "\\".join(f"{x:.10f}" for x in img.TransformIndexToPhysicalPoint((0, 0, k)))),
                           ("0018|0050", str(slice_thickness_mm)), ("0008|0018", f"{series}.{k + 1}"),
                           ("0028|1052", "0"), ("0028|1053", "1")]:
            sl.SetMetaData(tag, value)
        writer.SetFileName(str(folder / f"slice_{k:03d}.dcm"))
        writer.Execute(sl)
