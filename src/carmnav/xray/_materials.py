"""Materials: ICRU/NIST compositions, HU to density, HU to material fractions, and one mass volume per material.

A voxel of HU ``h`` holds density ``rho(h)`` (g/cm^3, DeepDRR's two-line fit) split between materials by
fractions ``f_m(h)`` that sum to 1: hard thresholds (DeepDRR's: air <= -800 HU < soft tissue <= 350 HU < bone) or
a soft transition (logistic steps of a given width in HU at the same thresholds). Voxels of a label mask may be
given a material of their own (a metal implant, a K-wire) at that material's nominal density, since a CT's HU of
metal is saturated. Each material becomes a :class:`carmnav.drr.DRRVolume` whose "mu" is the partial density
``rho(h) f_m(h)`` (g/cm^3), so the DRR kernel's line integral of it (g/cm^3 x mm) divided by 10 is the material's
mass per area along the ray, g/cm^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carmnav.ct import LabelMap, Volume
from carmnav.drr import DRRVolume, render
from carmnav.errors import InputError, LabelError, VolumeFileError
from carmnav.xray._lookup import lookup

__all__ = [
    "DEEPDRR_THRESHOLDS_HU",
    "MATERIALS",
    "Material",
    "MaterialVolumes",
    "decompose",
    "density_from_hu",
    "get_material",
    "material_fractions",
    "mass_line_integrals",
]

#: (air / soft tissue, soft tissue / bone) boundaries in HU, as DeepDRR's ``conv_hu_to_materials_thresholding``.
DEEPDRR_THRESHOLDS_HU = (-800.0, 350.0)
HU_MATERIALS = ("air", "soft_tissue", "bone")


@dataclass(frozen=True)
class Material:
    """A material by element mass fractions (they sum to 1) and its nominal density, g/cm^3."""

    name: str
    composition: tuple[tuple[str, float], ...]
    density_g_per_cm3: float
    source: str = ""


def _m(name, density, source, **fractions) -> Material:
    total = sum(fractions.values())
    comp = tuple((el, w / total) for el, w in fractions.items())
    return Material(name, comp, density, source)


#: Built-in materials. Compositions by mass: ICRU Report 44 (soft tissue, cortical bone), NIST (dry air, water,
#: CsI), ASTM F136 (Ti-6Al-4V), ASTM F138 (316L steel, rounded).
MATERIALS: dict[str, Material] = {m.name: m for m in (
    _m("air", 0.001205, "NIST dry air (near sea level)", C=0.000124, N=0.755268, O=0.231781, Ar=0.012827),
    _m("soft_tissue", 1.06, "ICRU-44 soft tissue", H=0.102, C=0.143, N=0.034, O=0.708, Na=0.002, P=0.003,
       S=0.003, Cl=0.002, K=0.003),
    _m("bone", 1.92, "ICRU-44 cortical bone", H=0.034, C=0.155, N=0.042, O=0.435, Na=0.001, Mg=0.002, P=0.103,
       S=0.003, Ca=0.225),
    _m("water", 1.0, "H2O", H=0.111894, O=0.888106),
    _m("aluminium", 2.699, "Al", Al=1.0),
    _m("titanium", 4.43, "Ti-6Al-4V (ASTM F136)", Ti=0.90, Al=0.06, V=0.04),
    _m("steel", 8.0, "316L stainless steel (ASTM F138, rounded)", Fe=0.655, Cr=0.17, Ni=0.12, Mo=0.025, Mn=0.02,
       Si=0.01),
    _m("csi", 4.51, "CsI scintillator", Cs=0.511549, I=0.488451),
)}


def get_material(name) -> Material:
    """A built-in material by name, or ``name`` itself when it is a :class:`Material`."""
    return lookup(name, MATERIALS, Material, "material")


def density_from_hu(hu) -> np.ndarray:
    """Mass density (g/cm^3) from HU: ``max(min(0.001029 HU + 1.030, 0.0005886 HU + 1.03), 0)`` (DeepDRR's fit
    of Schneider et al.'s table; -1000 HU gives 0.001, about air)."""
    h = np.asarray(hu, dtype=np.float32)
    return np.maximum(np.minimum(np.float32(0.001029) * h + np.float32(1.030),
                                 np.float32(0.0005886) * h + np.float32(1.03)), np.float32(0.0))


def _logistic(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # 1 / (1 + exp(-x)) without overflow


def material_fractions(hu, *, thresholds_hu=DEEPDRR_THRESHOLDS_HU, transition_hu: float = 0.0) -> dict:
    """Fractions of air, soft tissue and bone per voxel (float32 arrays shaped like ``hu``, summing to 1).

    thresholds_hu : (air/soft, soft/bone) boundaries, HU. transition_hu : 0 for hard thresholds (a voxel at a
        boundary belongs to the lower material, as DeepDRR), else the width (HU) of logistic steps
        ``1 / (1 + exp(-(h - t) / width))`` at each boundary.
    """
    lo, hi = (float(x) for x in thresholds_hu)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"material thresholds must be two HU values, air/soft < soft/bone, got {thresholds_hu}")
    w = float(transition_hu)
    if not np.isfinite(w) or w < 0:
        raise InputError(f"transition width must be >= 0 HU, got {transition_hu}")
    h = np.asarray(hu, dtype=np.float32)
    if w == 0:
        above_lo = (h > lo).astype(np.float32)
        bone = (h > hi).astype(np.float32)
    else:
        above_lo = _logistic((h - lo) / w).astype(np.float32)
        bone = _logistic((h - hi) / w).astype(np.float32)
    air = 1.0 - above_lo
    soft = np.maximum(above_lo - bone, 0.0)
    return {"air": air.astype(np.float32), "soft_tissue": soft.astype(np.float32), "bone": bone}


@dataclass(frozen=True, eq=False)
class MaterialVolumes:
    """Partial-density volumes of a CT, one per material, ready for the DRR kernel.

    volumes : material name -> :class:`carmnav.drr.DRRVolume` whose ``mu`` is that material's partial density,
        g/cm^3 (its ``ct_from_voxel`` maps the cropped grid to the CT frame, RAS+ mm).
    description : how the materials were assigned (thresholds, labels), for reports.
    """

    volumes: dict
    description: str = ""
    _materials: dict = field(default_factory=dict, repr=False)
    _channels: dict = field(default_factory=dict, repr=False, compare=False)  # the ChannelVolume, made on use

    def channels(self):
        """The materials as the channels of one :class:`carmnav.drr._channels.ChannelVolume` (cached; it keeps its
        material table or channel layouts per ray axis), or None when their grids differ."""
        if "volume" not in self._channels:
            from carmnav.drr._channels import ChannelVolume

            self._channels["volume"] = ChannelVolume.of(self.volumes)
        return self._channels["volume"]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.volumes)

    def material(self, name: str) -> Material:
        return self._materials[name]


def _label_mask(volume: Volume, what, labels: LabelMap | None) -> np.ndarray:
    """A boolean mask (I, J, K) from an array or from label names / ids of ``labels``."""
    if isinstance(what, np.ndarray) and what.ndim == 3:
        if what.shape != volume.shape:
            raise InputError(f"material mask shape {what.shape} does not match the CT grid {volume.shape}")
        return what != 0
    if labels is None:
        raise LabelError("label-based materials given by name need labels= (a LabelMap on the CT grid)")
    if labels.labels.shape != volume.shape or not np.allclose(labels.ct_from_voxel, volume.ct_from_voxel, atol=1e-3):
        raise LabelError(f"label map grid {labels.labels.shape} does not match the CT grid {volume.shape}")
    names = list(what) if isinstance(what, list | tuple | set) else [what]
    m = labels.mask(names)
    if not m.any():
        raise LabelError(f"labels {what!r} have no voxel in this label map; present: {labels.present()}")
    return m


def _cropped(rho: np.ndarray, ct_from_voxel: np.ndarray, name: str) -> DRRVolume | None:
    """The DRRVolume of a partial-density array, cropped to its nonzero box plus one voxel (None when empty)."""
    nz = [np.nonzero(rho.any(axis=ax))[0] for ax in ((1, 2), (0, 2), (0, 1))]
    if any(len(a) == 0 for a in nz):
        return None
    lo = np.array([max(a[0] - 1, 0) for a in nz])
    hi = np.array([min(a[-1] + 2, n) for a, n in zip(nz, rho.shape, strict=True)])
    sub = np.ascontiguousarray(rho[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], dtype=np.float32)
    sub.setflags(write=False)
    shift = np.eye(4)
    shift[:3, 3] = lo
    return DRRVolume(sub, ct_from_voxel @ shift, 0, f"partial density of {name}, g/cm^3")


def decompose(volume: Volume, *, thresholds_hu=DEEPDRR_THRESHOLDS_HU, transition_hu: float = 0.0,
              materials=HU_MATERIALS, label_materials: dict | None = None, labels: LabelMap | None = None,
              ) -> MaterialVolumes:
    """Split a CT (HU) into partial-density volumes: air / soft tissue / bone by HU, plus label-based materials.

    volume : :class:`carmnav.ct.Volume` in HU.
    thresholds_hu, transition_hu : as :func:`material_fractions`.
    materials : which of "air", "soft_tissue", "bone" to keep (dropping "air" saves one render; the CT's air,
        about 0.001 g/cm^3, attenuates by about 1 % over 50 cm).
    label_materials : {material name: mask} where a mask is a boolean (I, J, K) array or label names / ids of
        ``labels``; those voxels become that material at its nominal density, replacing the HU materials there
        (later entries win where masks overlap).
    """
    if not isinstance(volume, Volume):
        raise InputError(f"decompose() needs a carmnav.ct.Volume, got {type(volume).__name__}")
    keep = tuple(materials)
    for name in keep:
        if name not in HU_MATERIALS:
            raise InputError(f"unknown HU material {name!r}; HU gives {', '.join(HU_MATERIALS)} (metals come from "
                             "label_materials)")
    rho = density_from_hu(volume.hu)
    frac = material_fractions(volume.hu, thresholds_hu=thresholds_hu, transition_hu=transition_hu)
    override = np.zeros(volume.shape, dtype=bool)
    extra = {}
    for name, what in (label_materials or {}).items():
        mat = get_material(name)
        m = _label_mask(volume, what, labels)
        override |= m
        for _, other in extra.values():
            np.logical_and(other, ~m, out=other)
        extra[mat.name] = (mat, m.copy())
    vols, mats = {}, {}
    for name in keep:
        part = rho * frac[name]
        part[override] = 0.0
        v = _cropped(part, volume.ct_from_voxel, name)
        if v is not None:
            vols[name] = v
            mats[name] = MATERIALS[name]
    for name, (mat, m) in extra.items():
        part = np.where(m, np.float32(mat.density_g_per_cm3), np.float32(0.0)).astype(np.float32)
        v = _cropped(part, volume.ct_from_voxel, name)
        if v is not None:
            vols[name] = v
            mats[name] = mat
    if not vols:
        raise VolumeFileError(f"{volume.name}: no voxel holds any of the materials {', '.join(keep)}")
    lo, hi = thresholds_hu
    desc = f"materials {', '.join(vols)}; HU thresholds {lo:g} / {hi:g}" + (
        f", transition {transition_hu:g} HU" if transition_hu else ", hard") + (
        f"; labels: {', '.join(extra)}" if extra else "")
    return MaterialVolumes(vols, desc, mats)


def _large(materials: MaterialVolumes) -> bool:
    """Whether the materials' largest volume is above the size where the DRR layouts switch to block sums."""
    from carmnav.drr import _prepare_kernels

    n = max(int(np.prod(np.array(v.shape) + 4)) for v in materials.volumes.values())
    return n > _prepare_kernels.FULL_PREFIX_MAX_VOXELS


def mass_line_integrals(materials: MaterialVolumes, tracker_from_ct, projector, *, method: str = "fast",
                        level: int = 0) -> dict:
    """Mass per area along every ray, per material: {name: float32 (rows, cols) in g/cm^2}.

    With the "fast" method at level 0 and one pose, all materials are cast in one walk per ray
    (:func:`carmnav.drr._channels.render_channels`, the same integrals up to float rounding, tested): when no voxel
    holds two materials (hard HU thresholds, the default; label materials replace the HU ones) the walk of one
    table of the total density with material codes, about the cost of one DRR; otherwise (a soft transition) the
    multi-channel walk on CTs whose layouts keep block sums (over 2^25 voxels). Else one :func:`carmnav.drr.render`
    call per material on its prepared partial-density volume. Line integral of g/cm^3 over mm, divided by 10.
    tracker_from_ct : (4, 4) rigid pose of the CT; projector posed in the tracker.
    """
    if not isinstance(materials, MaterialVolumes):
        raise InputError(f"materials must be a MaterialVolumes from decompose(), got {type(materials).__name__}")
    if method in ("fast", "runs") and int(level) == 0 and np.asarray(tracker_from_ct).ndim == 2:
        cv = materials.channels()
        if cv is not None and (cv.disjoint() or _large(materials)):
            from carmnav.drr._channels import render_channels

            imgs = render_channels(cv, tracker_from_ct, projector)
            return {name: imgs[name] * np.float32(0.1) for name in materials.volumes}
    out = {}
    for name, vol in materials.volumes.items():
        img = render(vol, tracker_from_ct, projector, method=method, level=level)
        out[name] = img * np.float32(0.1)
    return out
