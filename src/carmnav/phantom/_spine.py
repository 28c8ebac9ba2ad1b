"""The synthetic lumbar spine phantom: L1-L5 with discs in a soft-tissue block, 11 skin fiducials.

CT frame (RAS+, mm): origin at the centre of the grid (near L3); +x towards the patient's right, +y anterior, +z
superior. The vertebral bodies lie anterior of the posterior elements (spinous processes point to -y); L1 is the
most superior vertebra. The transverse processes differ slightly left and right (see ``_vertebra_sdf``) so that
a mirrored image is detectable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav._atomic import ensure_folder
from carmnav.ct import LabelMap, Mesh, Volume, mask_surface, save_labels, save_volume, write_label_table, write_ply
from carmnav.errors import InputError
from carmnav.io import write_json
from carmnav.phantom import _shapes as sh

__all__ = ["Phantom", "PhantomConfig", "make_phantom", "LABEL_NAMES"]

VERTEBRAE = ("L1", "L2", "L3", "L4", "L5")
DISC_ID = 10
MARKER_ID0 = 20
LABEL_NAMES = {i + 1: f"vertebrae_{v}" for i, v in enumerate(VERTEBRAE)}
LABEL_NAMES[DISC_ID] = "intervertebral_discs"

HU_AIR = -1000.0
HU_TISSUE = 20.0
HU_DISC = 90.0
HU_CANCELLOUS = 250.0
HU_CORTICAL = 1100.0
HU_MARKER = 1500.0


@dataclass(frozen=True)
class PhantomConfig:
    """Phantom geometry. Lengths in mm.

    body_size_mm : (LR, AP, SI) outer size of the soft-tissue block (rounded box, superellipse power 4).
    spacing_mm : voxel spacing (isotropic).
    margin_mm : air around the block (markers protrude into it).
    n_markers, marker_diameter_mm : skin fiducials.
    cortical_mm : cortical shell thickness.
    """

    body_size_mm: tuple[float, float, float] = (190.0, 140.0, 220.0)
    spacing_mm: float = 1.0
    margin_mm: float = 16.0
    n_markers: int = 11
    marker_diameter_mm: float = 14.0
    cortical_mm: float = 2.0

    def validate(self) -> None:
        if not (np.isfinite(self.spacing_mm) and 0.2 <= self.spacing_mm <= 10):
            raise InputError(f"phantom spacing must be between 0.2 and 10 mm, got {self.spacing_mm}")
        if any(not (s >= 120) for s in self.body_size_mm) or any(s > 600 for s in self.body_size_mm):
            raise InputError(f"phantom body size must be 120..600 mm per axis (the spine needs room), got "
                             f"{self.body_size_mm}")
        if not 0 <= self.n_markers <= 40:
            raise InputError(f"number of markers must be 0..40, got {self.n_markers}")
        if not 2 <= self.marker_diameter_mm <= 40:
            raise InputError(f"marker diameter must be 2..40 mm, got {self.marker_diameter_mm}")


@dataclass(frozen=True, eq=False)
class Phantom:
    """volume (HU), labels (L1..L5, discs, markers), markers_ct (N, 3) marker centres in mm (CT frame)."""

    volume: Volume
    labels: LabelMap
    markers_ct: np.ndarray
    marker_ids: tuple[str, ...]
    config: PhantomConfig
    seed: int
    _mesh: dict = field(default_factory=dict, repr=False)

    def skin_mesh(self, step: int = 2) -> Mesh:
        """Outer surface (block and markers) with a procedural skin texture as vertex colours, CT frame."""
        if step not in self._mesh:
            self._mesh[step] = _textured_skin(self, step)
        return self._mesh[step]

    def markers_json(self) -> dict:
        return {
            "frame": "ct",
            "diameter_mm": self.config.marker_diameter_mm,
            "markers": [{"id": m, "position_mm": p} for m, p in zip(self.marker_ids, self.markers_ct.tolist(),
                                                                     strict=True)],
        }

    def save(self, out_dir) -> dict[str, Path]:
        """Write ct.nii.gz, labels.nii.gz, labels.csv, markers.json and skin.ply into ``out_dir``."""
        out = ensure_folder(out_dir, "phantom folder")
        paths = {
            "ct": save_volume(self.volume, out / "ct.nii.gz"),
            "labels": save_labels(self.labels, out / "labels.nii.gz"),
            "labels_csv": write_label_table(self.labels.names, out / "labels.csv"),
            "markers": write_json(out / "markers.json", self.markers_json()),
        }
        write_ply(self.skin_mesh(), out / "skin.ply")
        paths["skin"] = out / "skin.ply"
        return paths


def _grid(cfg: PhantomConfig):
    half = np.array(cfg.body_size_mm) / 2 + cfg.margin_mm
    n = np.ceil(2 * half / cfg.spacing_mm).astype(int) + 1
    origin = -(n - 1) / 2 * cfg.spacing_mm
    ct_from_voxel = np.diag([cfg.spacing_mm] * 3 + [1.0])
    ct_from_voxel[:3, 3] = origin
    axes = [origin[a] + cfg.spacing_mm * np.arange(n[a]) for a in range(3)]
    return n, ct_from_voxel, axes


def _sub(axes, lo, hi):
    """Index slices and coordinate arrays of the sub-grid covering the box [lo, hi] (mm)."""
    sl = []
    coords = []
    for a in range(3):
        i0 = int(np.searchsorted(axes[a], lo[a]))
        i1 = int(np.searchsorted(axes[a], hi[a], side="right"))
        sl.append(slice(i0, i1))
        coords.append(axes[a][i0:i1])
    x, y, z = np.meshgrid(*coords, indexing="ij", sparse=True)
    return tuple(sl), x, y, z


def _vertebra_sdf(x, y, z, c, rx, ry, h):
    """(body SDF, posterior-elements SDF) of a vertebra whose body centre is c = (cx, cy, cz)."""
    lx, ly, lz = x - c[0], y - c[1], z - c[2]
    body = sh.elliptic_cylinder(lx, ly, lz, rx, ry, h / 2)
    canal_y = -ry - 9.0
    arch = sh.half_ring(lx, ly - canal_y, lz - 2.0, 8.5, 14.0, 7.5, 2.0)
    ped = np.minimum(
        sh.capsule(lx, ly, lz, (0.55 * rx, -ry + 4, 3.0), (9.5, canal_y, 3.0), 5.0),
        sh.capsule(lx, ly, lz, (-0.55 * rx, -ry + 4, 3.0), (-9.5, canal_y, 3.0), 5.0),
    )
    spinous = sh.capsule(lx, ly, lz, (0, canal_y - 12, 1.0), (0, canal_y - 38, -9.0), 4.5)
    trans = np.minimum(
        sh.capsule(lx, ly, lz, (11, canal_y + 3, 3.0), (rx + 25, canal_y + 6, 4.0), 4.0),
        sh.capsule(lx, ly, lz, (-11, canal_y + 3, 3.0), (-(rx + 19), canal_y + 6, 4.0), 4.0),
    )
    post = np.minimum(np.minimum(arch, ped), np.minimum(spinous, trans))
    return body, post


def _place_markers(cfg: PhantomConfig, rng: np.random.Generator) -> np.ndarray:
    a, b, hz = cfg.body_size_mm[0] / 2, cfg.body_size_mm[1] / 2, cfg.body_size_mm[2] / 2
    r = cfg.marker_diameter_mm / 2
    min_sep = 35.0
    markers: list[np.ndarray] = []
    tries = 0
    while len(markers) < cfg.n_markers:
        tries += 1
        if tries > 20000:
            raise InputError(f"could not place {cfg.n_markers} markers {min_sep} mm apart on this body; "
                             "use fewer markers or a larger body")
        # Posterior half and the flanks (the side that faces up with the patient prone, seen by the camera).
        theta = rng.uniform(np.pi * 1.05, np.pi * 1.95) if rng.random() < 0.7 else rng.uniform(-0.35, 0.35) + \
            (0.0 if rng.random() < 0.5 else np.pi)
        z = rng.uniform(-hz + 25, hz - 25)
        xy, n = sh.superellipse_point(theta, a, b)
        centre = np.array([*(xy + n * (r - 1.5)), z])
        if all(np.linalg.norm(centre - m) >= min_sep for m in markers):
            markers.append(centre)
    return np.array(markers).reshape(-1, 3)


def make_phantom(seed: int = 0, config: PhantomConfig | None = None) -> Phantom:
    """Build the spine phantom deterministically from ``seed``.

    The seed varies vertebra sizes (+-5 %), the lordosis, the tissue texture and the marker layout.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"phantom seed must be a non-negative integer, got {seed!r}")
    cfg = config or PhantomConfig()
    cfg.validate()
    rng = np.random.default_rng(int(seed))
    n, ct_from_voxel, axes = _grid(cfg)
    hu = np.full(tuple(n), HU_AIR, dtype=np.float32)
    labels = np.zeros(tuple(n), dtype=np.uint8)

    a, b, hz = cfg.body_size_mm[0] / 2, cfg.body_size_mm[1] / 2, cfg.body_size_mm[2] / 2
    sl, x, y, z = _sub(axes, (-a - 1, -b - 1, -hz - 1), (a + 1, b + 1, hz + 1))
    body = sh.superellipse_cylinder(x, y, z, a, b, hz) <= 0
    k = rng.uniform(0.02, 0.05, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)
    texture = 8.0 * (np.sin(k[0] * x + ph[0]) + np.sin(k[1] * y + ph[1]) + np.sin(k[2] * z + ph[2]))
    hu[sl] = np.where(body, HU_TISSUE + texture, HU_AIR)

    level_height = 35.0 * min(1.0, (cfg.body_size_mm[2] - 40) / 180)
    body_h = level_height * 0.75
    lordosis = rng.uniform(4.0, 10.0)
    z_top = 2 * level_height
    centres = []
    for i in range(5):
        cz = z_top - i * level_height
        cy = 10.0 + lordosis * np.cos(np.pi * cz / (5 * level_height)) - lordosis
        scale = (1.0 + 0.04 * i) * rng.uniform(0.95, 1.05)
        rx, ry = 22.0 * scale, 16.0 * scale
        centres.append((np.array([0.0, cy, cz]), rx, ry))
        lo = np.array([-rx - 30, cy - ry - 60, cz - body_h / 2 - 20])
        hi = np.array([rx + 30, cy + ry + 2, cz + body_h / 2 + 10])
        s2, x2, y2, z2 = _sub(axes, lo, hi)
        sdf_body, sdf_post = _vertebra_sdf(x2, y2, z2, (0.0, cy, cz), rx, ry, body_h)
        sdf = np.minimum(sdf_body, sdf_post)
        bone = sdf <= 0
        value = np.where(sdf > -cfg.cortical_mm, HU_CORTICAL, HU_CANCELLOUS)
        block = hu[s2]
        hu[s2] = np.where(bone, value, block)
        lab = labels[s2]
        labels[s2] = np.where(bone, i + 1, lab)
    for i in range(4):
        (c0, rx0, ry0), (c1, rx1, ry1) = centres[i], centres[i + 1]
        mid = (c0 + c1) / 2
        gap = (c0[2] - c1[2]) - body_h
        rx, ry = (rx0 + rx1) / 2 * 0.97, (ry0 + ry1) / 2 * 0.97
        s2, x2, y2, z2 = _sub(axes, mid - [rx + 2, ry + 2, gap / 2 + 2], mid + [rx + 2, ry + 2, gap / 2 + 2])
        disc = sh.elliptic_cylinder(x2 - mid[0], y2 - mid[1], z2 - mid[2], rx, ry, gap / 2 + 0.5) <= 0
        free = labels[s2] == 0
        put = disc & free
        hu[s2] = np.where(put, HU_DISC, hu[s2])
        labels[s2] = np.where(put, DISC_ID, labels[s2])

    markers = _place_markers(cfg, rng)
    r = cfg.marker_diameter_mm / 2
    for m, c in enumerate(markers):
        s2, x2, y2, z2 = _sub(axes, c - r - 1, c + r + 1)
        inside = (x2 - c[0]) ** 2 + (y2 - c[1]) ** 2 + (z2 - c[2]) ** 2 <= r * r
        hu[s2] = np.where(inside, HU_MARKER, hu[s2])
        labels[s2] = np.where(inside, MARKER_ID0 + m + 1, labels[s2])

    ids = tuple(f"M{m + 1}" for m in range(len(markers)))
    names = dict(LABEL_NAMES)
    names.update({MARKER_ID0 + m + 1: f"marker_{mid}" for m, mid in enumerate(ids)})
    return Phantom(
        volume=Volume(hu, ct_from_voxel, name=f"spine-phantom-seed{seed}"),
        labels=LabelMap(labels, ct_from_voxel, names),
        markers_ct=markers,
        marker_ids=ids,
        config=cfg,
        seed=int(seed),
    )


def _textured_skin(ph: Phantom, step: int) -> Mesh:
    """Skin surface with a seeded procedural texture (blotches and freckles) the camera stage can match."""
    outer = ph.volume.hu > -500
    mesh = mask_surface(outer, ph.volume.ct_from_voxel, step=step)
    v = mesh.vertices
    rng = np.random.default_rng(ph.seed + 1000)
    base = np.array([224.0, 172.0, 140.0])
    shade = np.zeros(len(v))
    for _ in range(12):
        k = rng.normal(size=3)
        k *= rng.uniform(0.03, 0.25) / np.linalg.norm(k)
        shade += np.sin(v @ k + rng.uniform(0, 2 * np.pi)) / 12
    spots = rng.uniform(v.min(axis=0), v.max(axis=0), size=(400, 3))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(spots).query(v)
    freckle = np.exp(-((d / 3.0) ** 2))
    colors = base[None, :] * (1 + 0.35 * shade[:, None]) - 90 * freckle[:, None]
    r = ph.config.marker_diameter_mm / 2
    dm, _ = cKDTree(ph.markers_ct).query(v) if len(ph.markers_ct) else (np.full(len(v), np.inf), None)
    colors[dm <= r + 1.0] = [40, 200, 70]
    return Mesh(v, mesh.faces, np.clip(colors, 0, 255).astype(np.uint8), frame="ct")
