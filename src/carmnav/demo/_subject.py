"""The demo's subject from a user's CT: :class:`CtSubject` offers what the stages read from the synthetic phantom
(``volume``, ``labels``, ``skin_mesh()``, ``markers_ct``, ``marker_ids``, ``config``, ``save()``), built from a CT
file and its label map by :func:`load_ct_subject`.

What is done to the CT (all in the CT frame, RAS+ mm):

- the body is the largest connected component of the voxels above :data:`SKIN_LEVEL_HU`; everything outside it
  (the scanner couch, the field-of-view padding, clothes) is set to air (-1000 HU);
- :data:`N_MARKERS` spherical skin fiducials (the paper stuck 11 on the patient before the CT) are placed on the
  posterior skin and the flanks (the side that faces up with the patient prone in the demo room) by a seeded
  rule, and written into the CT as 1500 HU spheres, as the phantom has them;
- with ``quick`` the CT is block-averaged (odd integer factors) to about 2 mm voxels, the labels sampled at the
  block centres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav.ct import LabelMap, Mesh, Volume
from carmnav.errors import InputError

__all__ = ["CtSubject", "SubjectConfig", "load_checked", "load_ct_subject", "check_roi", "N_MARKERS", "SKIN_LEVEL_HU"]

SKIN_LEVEL_HU = -500.0  # body vs air (the level the phantom's skin and the reconstruction's CT skin use)
AIR_HU = -1000.0
MARKER_HU = 1500.0
N_MARKERS = 11
MARKER_DIAMETER_MM = 14.0
MARKER_MIN_SEPARATION_MM = 35.0
_END_MARGIN_MM = 25.0  # markers this far from the scan's first and last slices (the cut ends are no skin)
_QUICK_SPACING_MM = 2.0
_FULL_SPACING_MM = 1.0


@dataclass(frozen=True)
class SubjectConfig:
    """What the room and the stages read from a subject's config (lengths mm).

    body_size_mm : (LR, AP, SI) extent of the body (skin) in the CT frame; spacing_mm : the smallest voxel
    spacing; marker_diameter_mm, n_markers : the skin fiducials."""

    body_size_mm: tuple[float, float, float]
    spacing_mm: float
    marker_diameter_mm: float = MARKER_DIAMETER_MM
    n_markers: int = N_MARKERS


@dataclass(frozen=True, eq=False)
class CtSubject:
    """A user's CT prepared for the demo (see the module docstring).

    volume : the CT (HU, couch removed, markers added); labels : its label map (same grid); markers_ct : (N, 3)
    marker centres, mm, CT frame; marker_ids : ("M1", ...); config : :class:`SubjectConfig`; seed : the marker
    layout's and the skin texture's seed; source : the CT file; table_point_ct : (3,) the CT point the room puts
    on the table top under the table's centre (the body's LR centre, its most anterior skin, the SI middle of
    the ROI), mm; roi : the ROI the subject was checked for."""

    volume: Volume
    labels: LabelMap
    markers_ct: np.ndarray
    marker_ids: tuple[str, ...]
    config: SubjectConfig
    seed: int
    source: Path
    table_point_ct: np.ndarray
    roi: str
    _mesh: dict = field(default_factory=dict, repr=False)

    def skin_mesh(self, step: int = 2) -> Mesh:
        """The body's outer surface (markers included) with a seeded procedural skin texture as vertex colours
        (blotches, freckles; the markers green), CT frame."""
        if step not in self._mesh:
            self._mesh[step] = _textured_skin(self.volume, self.markers_ct, self.config.marker_diameter_mm,
                                              self.seed, step)
        return self._mesh[step]

    def markers_json(self) -> dict:
        return {"frame": "ct", "diameter_mm": self.config.marker_diameter_mm,
                "markers": [{"id": m, "position_mm": p} for m, p in zip(self.marker_ids, self.markers_ct.tolist(),
                                                                         strict=True)]}

    def save(self, out_dir) -> dict[str, Path]:
        """Write ct.nii.gz (as the demo used it), labels.nii.gz, labels.csv, markers.json and skin.ply."""
        from carmnav.ct import save_labels, save_volume, write_label_table, write_ply
        from carmnav.io import ensure_folder, write_json

        out = ensure_folder(out_dir, "subject folder")
        paths = {"ct": save_volume(self.volume, out / "ct.nii.gz"),
                 "labels": save_labels(self.labels, out / "labels.nii.gz"),
                 "labels_csv": write_label_table(self.labels.names, out / "labels.csv"),
                 "markers": write_json(out / "markers.json", self.markers_json())}
        write_ply(self.skin_mesh(), out / "skin.ply")
        paths["skin"] = out / "skin.ply"
        return paths


def vertebrae(labels: LabelMap) -> list[str]:
    """The vertebra labels with voxels in ``labels``, in label-id order."""
    return [n for n in labels.present().values() if n.startswith("vertebrae_")]


def check_roi(labels: LabelMap, roi: str) -> None:
    """Raise :class:`InputError` naming the vertebrae present when ``roi`` has no voxels in ``labels``."""
    names = set(labels.present().values())
    if roi not in names:
        vs = vertebrae(labels)
        raise InputError(f"ROI {roi!r} is not in the label map; pass --roi with one of the vertebrae present: "
                         f"{', '.join(vs) if vs else '(none)'}")


def _check_file(path, what: str, flag: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} {p} does not exist; pass an existing file with {flag}")
    return p


def _default_labels(ct: Path) -> Path:
    """labels.nii.gz beside the CT (the layout of ../shared/data/chest-ct and of ``carmnav phantom``)."""
    return ct.parent / "labels.nii.gz"


def _downsample(volume: Volume, labels: LabelMap, target_mm: float) -> tuple[Volume, LabelMap]:
    """Block-average the CT by odd integer factors per axis towards ``target_mm`` voxels; labels sampled at the
    block centres (so both stay on one grid)."""
    sp = volume.spacing
    f = np.maximum(1, 2 * np.round((target_mm / sp - 1) / 2).astype(int) + 1)
    if np.all(f == 1):
        return volume, labels
    n = np.array(volume.shape) // f
    hu = volume.hu[:n[0] * f[0], :n[1] * f[1], :n[2] * f[2]]
    hu = hu.reshape(n[0], f[0], n[1], f[1], n[2], f[2]).mean(axis=(1, 3, 5), dtype=np.float64)
    lab = labels.labels[f[0] // 2::f[0], f[1] // 2::f[1], f[2] // 2::f[2]][:n[0], :n[1], :n[2]]
    scale = np.eye(4)
    scale[:3, :3] = np.diag(f)
    scale[:3, 3] = f // 2  # block centre (odd f): old index f * i + (f - 1) / 2
    a = volume.ct_from_voxel @ scale
    return Volume(hu.astype(np.float32), a, name=volume.name), LabelMap(lab, a, labels.names)


def _body_mask(hu: np.ndarray) -> np.ndarray:
    """The body: the largest connected component of the voxels above :data:`SKIN_LEVEL_HU`, holes (lungs,
    airways) filled slice by slice."""
    from scipy import ndimage

    lab, n = ndimage.label(hu > SKIN_LEVEL_HU)
    if n == 0:
        raise InputError(f"the CT has no voxel above {SKIN_LEVEL_HU:g} HU (no body); is it in Hounsfield units?")
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    body = lab == int(np.argmax(sizes))
    # the lungs and the airways are air inside the body: fill each axial slice's holes (in 3D the airways reach
    # the scan's cut end, so they are no hole there)
    for k in range(body.shape[2]):
        body[:, :, k] = ndimage.binary_fill_holes(body[:, :, k])
    return body


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    v, f = mesh.vertices, mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # outward (carmnav.ct winding), area-weighted
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def place_markers(skin: Mesh, n_markers: int, diameter_mm: float, seed: int) -> np.ndarray:
    """(n, 3) marker centres on ``skin`` (CT frame): seeded vertices of the posterior skin and the flanks
    (outward normal with a posterior or lateral part, not on the scan's cut ends), each centre ``r - 1.5`` mm out
    along the normal (the sphere sits on the skin), at least :data:`MARKER_MIN_SEPARATION_MM` apart."""
    v, nrm = skin.vertices, _vertex_normals(skin)
    z0, z1 = v[:, 2].min() + _END_MARGIN_MM, v[:, 2].max() - _END_MARGIN_MM
    ok = (nrm[:, 1] < 0.2) & (np.abs(nrm[:, 2]) < 0.5) & (v[:, 2] > z0) & (v[:, 2] < z1)
    cand = np.flatnonzero(ok)
    if len(cand) == 0:
        raise InputError("the CT's skin has no posterior surface away from the scan's ends to put markers on")
    rng = np.random.default_rng(seed)
    r = diameter_mm / 2
    markers: list[np.ndarray] = []
    for i in rng.permutation(cand):
        c = v[i] + nrm[i] * (r - 1.5)
        if all(np.linalg.norm(c - m) >= MARKER_MIN_SEPARATION_MM for m in markers):
            markers.append(c)
            if len(markers) == n_markers:
                break
    if len(markers) < n_markers:
        raise InputError(f"could place only {len(markers)} of {n_markers} markers "
                         f"{MARKER_MIN_SEPARATION_MM:g} mm apart on this CT's skin")
    return np.array(markers)


def _paint_markers(hu: np.ndarray, ct_from_voxel: np.ndarray, markers: np.ndarray, r: float) -> None:
    """Write each marker as a sphere of :data:`MARKER_HU` into ``hu`` (in place)."""
    from carmnav.geometry import apply

    voxel_from_ct = np.linalg.inv(ct_from_voxel)
    sp = np.linalg.norm(ct_from_voxel[:3, :3], axis=0)
    half = np.ceil((r + 1.0) / sp).astype(int)
    for c in markers:
        ijk = np.round(apply(voxel_from_ct, c)).astype(int)
        lo, hi = np.maximum(ijk - half, 0), np.minimum(ijk + half + 1, hu.shape)
        if np.any(hi <= lo):
            continue
        g = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi, strict=True)], indexing="ij"), -1)
        d = np.linalg.norm(apply(ct_from_voxel, g.reshape(-1, 3).astype(float)) - c, axis=1).reshape(g.shape[:3])
        block = hu[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        block[d <= r] = MARKER_HU


def _textured_skin(volume: Volume, markers: np.ndarray, diameter_mm: float, seed: int, step: int) -> Mesh:
    """The body's outer surface (:func:`_body_mask` of the volume, markers included) with a seeded skin texture
    the camera stage can match
    (the phantom's recipe: 12 seeded plane waves of shading and 400 freckles; the markers green)."""
    from scipy.spatial import cKDTree

    from carmnav.ct import mask_surface

    body = _body_mask(volume.hu)
    mesh = mask_surface(body, volume.ct_from_voxel, step=step)
    v = mesh.vertices
    rng = np.random.default_rng(seed + 1000)
    shade = np.zeros(len(v))
    for _ in range(12):
        k = rng.normal(size=3)
        k *= rng.uniform(0.03, 0.25) / np.linalg.norm(k)
        shade += np.sin(v @ k + rng.uniform(0, 2 * np.pi)) / 12
    d, _ = cKDTree(rng.uniform(v.min(axis=0), v.max(axis=0), size=(400, 3))).query(v)
    colors = np.array([224.0, 172.0, 140.0])[None, :] * (1 + 0.35 * shade[:, None]) - 90 * np.exp(-(d / 3.0) ** 2)[
        :, None]
    if len(markers):
        dm, _ = cKDTree(markers).query(v)
        colors[dm <= diameter_mm / 2 + 1.0] = [40, 200, 70]
    return Mesh(v, mesh.faces, np.clip(colors, 0, 255).astype(np.uint8), frame="ct")


def load_checked(ct, labels=None, roi: str = "vertebrae_L3") -> tuple[Path, Volume, LabelMap]:
    """(CT path, CT volume, label map) of the CT file ``ct`` and its label map ``labels`` (default:
    labels.nii.gz beside the CT, names from labels.csv beside that), checked. Raises :class:`InputError` (one
    line, naming the fix) for a missing file, labels on another grid, or an ``roi`` that is not in the labels
    (listing the vertebrae present)."""
    from carmnav.ct import load_labels, load_volume

    ct_path = _check_file(ct, "CT file", "--ct")
    lab_path = _check_file(labels if labels is not None else _default_labels(ct_path), "label map",
                           "--labels (default: labels.nii.gz beside the CT)")
    volume = load_volume(ct_path)
    lab = load_labels(lab_path)
    if lab.labels.shape != volume.shape or not np.allclose(lab.ct_from_voxel, volume.ct_from_voxel, atol=1e-3):
        raise InputError(f"label map {lab_path} ({'x'.join(map(str, lab.labels.shape))}) is not on the CT's grid "
                         f"({'x'.join(map(str, volume.shape))}, same affine needed); pass the labels of this CT "
                         "with --labels")
    check_roi(lab, roi)
    return ct_path, volume, lab


def load_ct_subject(ct, labels=None, roi: str = "vertebrae_L3", *, seed: int = 0, quick: bool = False,
                    n_markers: int = N_MARKERS) -> CtSubject:
    """The demo subject from the CT file ``ct`` and its label map ``labels`` (checked by :func:`load_checked`);
    ``quick`` block-averages it towards 2 mm voxels (else towards 1 mm: a 0.7 mm CT stays as it is); ``seed``
    sets the marker layout and the skin texture."""
    from carmnav.ct import mask_surface
    from carmnav.ct import roi as roi_of

    ct_path, volume, lab = load_checked(ct, labels, roi)
    volume, lab = _downsample(volume, lab, _QUICK_SPACING_MM if quick else _FULL_SPACING_MM)
    body = _body_mask(volume.hu)
    hu = np.where(body, volume.hu, np.float32(AIR_HU)).astype(np.float32)
    skin = mask_surface(body, volume.ct_from_voxel, step=2)
    markers = place_markers(skin, n_markers, MARKER_DIAMETER_MM, seed)
    _paint_markers(hu, volume.ct_from_voxel, markers, MARKER_DIAMETER_MM / 2)
    vol = Volume(hu, volume.ct_from_voxel, name=f"{ct_path.name} (demo subject)")
    v = skin.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = roi_of(lab, roi).centre_ct
    table_point = np.array([(lo[0] + hi[0]) / 2, hi[1], centre[2]])
    cfg = SubjectConfig(body_size_mm=tuple(float(s) for s in hi - lo), spacing_mm=float(vol.spacing.min()))
    return CtSubject(vol, lab, markers, tuple(f"M{i + 1}" for i in range(len(markers))), cfg, int(seed), ct_path,
                     table_point, roi)

