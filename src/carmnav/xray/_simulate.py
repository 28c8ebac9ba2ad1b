"""A physical X-ray exposure: materials, a polychromatic spectrum, scatter, a grid and an energy-integrating
detector.

Per pixel (u, v), with ray angle theta to the central beam and A_m the mass per area of material m (g/cm^2):

    N(E)    = n(E) mAs (pixel area / sdd^2) cos^3(theta) heel(u, v) exp(-sum_m (mu/rho)_m(E) A_m)   photons
    P       = sum_E N(E) g eta(E) E                                           primary signal, DU (see _detector)
    S       = scatter_signal(P, t_water)                                      scatter signal, DU (see _scatter)
    I_mean  = T_p P + T_s S                                                   behind the grid
    I       = saturate(glare(blur(k Poisson(I_mean / k))) + electronic noise)

with n(E) the spectrum's fluence at 1000 mm (per mm^2 per mAs), the cos^3 the inverse square and the obliquity on
a flat detector, ``k`` the variance-to-mean ratio of the primary (quantum noise, :mod:`carmnav.xray._detector`).
The flat field ``I_flat`` is the noise-free reading without an object (the same chain with A = 0); the log image
``-log(I / I_flat)`` is what a flat-field corrected, log-converted C-arm image holds (a polychromatic, scattered
cousin of the DRR's line integral).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from carmnav.ct import Volume
from carmnav.errors import InputError
from carmnav.geometry import Projector
from carmnav.xray._detector import Detector, get_detector
from carmnav.xray._kernels import reading_and_log, spectral_sum
from carmnav.xray._materials import MaterialVolumes, decompose, mass_line_integrals
from carmnav.xray._scatter import ScatterModel, scatter_signal
from carmnav.xray._spectrum import Spectrum, heel_factor, mass_attenuation, tube_spectrum

__all__ = ["PhysicsModel", "PhysicsXRay", "physics_from_mass", "polychromatic_primary", "simulate_physics",
           "simulate_xray_physics", "water_equivalent_cm"]


@dataclass(frozen=True)
class PhysicsModel:
    """Everything of an exposure but the anatomy and the geometry.

    spectrum : :class:`Spectrum` (default: 80 kVp, 3 mm Al, 12 deg anode). mas : tube current-time product, mAs.
    detector : :class:`Detector` or "csi" / "ii". scatter : :class:`ScatterModel`, or None for no scatter (the
    grid is then out too). heel : apply the heel effect along ``heel_axis`` ("u": image columns, cathode towards
    +u; "v": rows). noise : quantum and electronic noise.
    """

    spectrum: Spectrum = field(default_factory=lambda: tube_spectrum(80.0))
    mas: float = 1.0
    detector: Detector = field(default_factory=lambda: get_detector("csi"))
    scatter: ScatterModel | None = field(default_factory=ScatterModel)
    heel: bool = False
    heel_axis: str = "u"
    noise: bool = True

    def __post_init__(self):
        object.__setattr__(self, "detector", get_detector(self.detector))
        if not isinstance(self.spectrum, Spectrum):
            raise InputError(f"spectrum must be a carmnav.xray.Spectrum, got {type(self.spectrum).__name__}")
        m = float(self.mas)
        if not (np.isfinite(m) and m > 0):
            raise InputError(f"mAs must be positive, got {self.mas}")
        if self.heel_axis not in ("u", "v"):
            raise InputError(f"heel_axis must be 'u' or 'v', got {self.heel_axis!r}")

    def describe(self) -> dict:
        d = {"spectrum": self.spectrum.describe(), "mas": self.mas, "detector": self.detector.name,
             "heel": self.heel, "noise": self.noise}
        d["scatter"] = None if self.scatter is None else {
            "spr_a_per_cm": self.scatter.spr_a_per_cm, "spr_b_per_cm": self.scatter.spr_b_per_cm,
            "kernel_sigma_mm": self.scatter.kernel_sigma_mm, "grid": self.scatter.grid}
        return d


@dataclass(frozen=True, eq=False)
class PhysicsXRay:
    """A simulated physical exposure; all images (rows, cols) float32.

    intensity : the detector reading, DU. log : ``-log(I / I_flat)`` (dimensionless). primary, scatter : the
    noise-free primary and scatter signals behind the grid, DU. flat : the noise-free reading without an object,
    DU. mass_g_per_cm2 : {material: mass per area along each ray, g/cm^2}. water_cm : water-equivalent thickness,
    cm. model : the :class:`PhysicsModel`.
    """

    intensity: np.ndarray
    log: np.ndarray
    primary: np.ndarray
    scatter: np.ndarray
    flat: np.ndarray
    mass_g_per_cm2: dict
    water_cm: np.ndarray
    model: PhysicsModel

    @property
    def spr(self) -> np.ndarray:
        """Scatter-to-primary ratio behind the grid, per pixel."""
        return self.scatter / np.maximum(self.primary, 1e-30)


def _geometry_factor(projector: Projector, model: PhysicsModel) -> np.ndarray:
    """Photons-per-pixel factor (rows, cols): pixel area / sdd^2 (in units of the 1000 mm reference) x cos^3 of
    the ray angle, times the heel effect when on."""
    rows, cols = projector.size_px
    cu, cv = projector.principal_point_px
    sr, sc = projector.pixel_spacing_mm
    x = (np.arange(cols) - cu) * sc
    y = (np.arange(rows) - cv) * sr
    r2 = x[None, :] ** 2 + y[:, None] ** 2 + projector.sdd_mm**2
    cos3 = (projector.sdd_mm**2 / r2) ** 1.5
    # n(E) is per mm^2 at 1000 mm: at sdd on the axis the fluence scales by (1000 / sdd)^2
    g = sr * sc * (1000.0 / projector.sdd_mm) ** 2 * cos3
    if model.heel:
        off = x if model.heel_axis == "u" else y
        h = heel_factor(model.spectrum, off, projector.sdd_mm)
        g = g * (h[None, :] if model.heel_axis == "u" else h[:, None])
    if model.detector.field_diameter_mm is not None:
        g = np.where(x[None, :] ** 2 + y[:, None] ** 2 <= (model.detector.field_diameter_mm / 2) ** 2, g, 0.0)
    return g


@lru_cache(maxsize=64)
def _spectral_tables(spectrum: Spectrum, detector: Detector, materials: tuple) -> tuple:
    """(mu (M, E) cm^2/g, w (E, 2)) for a spectrum, a detector and materials (cached: xraydb is asked once)."""
    e = spectrum.energies_kev
    mus = np.array([mass_attenuation(m, e) for m in materials]).reshape(len(materials), len(e))
    resp1, resp2 = detector.response(e)
    w = np.stack([spectrum.fluence * resp1, spectrum.fluence * resp2], axis=1)
    for a in (mus, w):
        a.setflags(write=False)
    return mus, w


def polychromatic_primary(mass_g_per_cm2: dict, spectrum: Spectrum, detector: Detector, photons_scale,
                          materials=None) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free primary signal and its variance-to-mean ratio, (rows, cols) each, DU and DU.

    mass_g_per_cm2 : {material name: (rows, cols) g/cm^2}. photons_scale : (rows, cols) or scalar factor turning the
    spectrum's fluence (per mm^2 per mAs at 1000 mm) into photons per pixel. materials : {name: Material} for
    names that are not built in (e.g. from :class:`MaterialVolumes`).
    """
    from carmnav.xray._materials import get_material

    names = list(mass_g_per_cm2)
    shape = np.shape(next(iter(mass_g_per_cm2.values()))) if names else np.shape(photons_scale)
    mats = tuple(get_material((materials or {}).get(n, n)) for n in names)
    mus, w = _spectral_tables(spectrum, detector, mats)
    n_pix = int(np.prod(shape))
    if names:
        a = np.empty((n_pix, len(names)), dtype=np.float32)
        for i, n in enumerate(names):
            a[:, i] = np.asarray(mass_g_per_cm2[n]).reshape(-1)
        out = spectral_sum(a, mus, w)
    else:
        out = np.broadcast_to(w.sum(axis=0), (n_pix, 2))
    mean = out[:, 0].reshape(shape) * photons_scale
    var = out[:, 1].reshape(shape) * photons_scale
    ratio = np.where(mean > 0, var / np.maximum(mean, 1e-300), 0.0)
    return mean, ratio


def water_equivalent_cm(mass_g_per_cm2: dict, energy_kev: float, materials=None) -> np.ndarray:
    """Water-equivalent thickness (cm of unit-density water) at one energy: ``sum A_m mu_m / mu_water``."""
    mw = float(mass_attenuation("water", [energy_kev])[0])
    total = 0.0
    for n, a in mass_g_per_cm2.items():
        total = total + np.asarray(a, dtype=float) * float(mass_attenuation((materials or {}).get(n, n),
                                                                             [energy_kev])[0]) / mw
    return np.asarray(total, dtype=float)


def _blur(img: np.ndarray, sigma_mm: float, spacing) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    if sigma_mm <= 0:
        return img
    sig = (sigma_mm / spacing[0], sigma_mm / spacing[1])
    if all(int(4.0 * s + 0.5) == 0 for s in sig):  # gaussian_filter's kernel radius (truncate 4): the identity
        return img
    return gaussian_filter(img, sig, mode="nearest")


def physics_from_mass(mass_g_per_cm2: dict, projector: Projector, model: PhysicsModel | None = None, *, rng=None,
                      materials=None) -> PhysicsXRay:
    """The exposure from mass line integrals ({material: (rows, cols) g/cm^2}) seen by ``projector``."""
    from scipy.ndimage import gaussian_filter

    model = PhysicsModel() if model is None else model
    if not mass_g_per_cm2:
        raise InputError("no material to image")
    shapes = {np.shape(v) for v in mass_g_per_cm2.values()}
    if shapes != {tuple(projector.size_px)}:
        raise InputError(f"mass images {sorted(shapes)} do not match the detector {projector.size_px}")
    det, sp = model.detector, projector.pixel_spacing_mm
    scale = _geometry_factor(projector, model) * model.mas
    primary, ratio = polychromatic_primary(mass_g_per_cm2, model.spectrum, det, scale, materials)
    flat, ratio_flat = polychromatic_primary({}, model.spectrum, det, scale)  # no object: no attenuation
    water = water_equivalent_cm(mass_g_per_cm2, model.spectrum.mean_energy_kev, materials)
    if model.scatter is not None:
        sc = scatter_signal(primary, water, model.scatter, sp)
        tp, ts = model.scatter.primary_transmission, model.scatter.scatter_transmission
    else:
        sc, tp, ts = np.zeros_like(primary), 1.0, 1.0
    p_g, s_g, flat_g = primary * tp, sc * ts, flat * tp
    mean = p_g + s_g
    if model.noise:
        rng = np.random.default_rng(rng)
        k = np.where(ratio > 0, ratio, ratio_flat)  # the scatter is taken to share the primary's energy mix
        k = np.maximum(k, 1e-12)
        reading = rng.poisson(mean / k) * k
    else:
        reading = mean.copy()
    reading = _blur(reading, det.blur_sigma_mm, sp)
    flat_r = _blur(flat_g, det.blur_sigma_mm, sp)
    if det.glare_fraction > 0:
        gs = (det.glare_sigma_mm / sp[0], det.glare_sigma_mm / sp[1])
        reading = (1 - det.glare_fraction) * reading + det.glare_fraction * gaussian_filter(reading, gs,
                                                                                            mode="constant")
        flat_r = (1 - det.glare_fraction) * flat_r + det.glare_fraction * gaussian_filter(flat_r, gs, mode="constant")
    if model.noise and det.electronic_noise_du > 0:
        reading = reading + rng.normal(0.0, det.electronic_noise_du, reading.shape)
    # clipped at saturation (the flat field stays unclipped: a gain calibration); the log inside the irradiated
    # field (scale > 0 and flat > 0: an image intensifier's disc), 0 outside
    reading, log = reading_and_log(reading, flat_r, scale, max(det.electronic_noise_du, 1e-3), det.saturation_du)
    f32 = np.float32
    return PhysicsXRay(reading, log, p_g.astype(f32), s_g.astype(f32), flat_r.astype(f32),
                       {n: np.asarray(v, dtype=f32) for n, v in mass_g_per_cm2.items()}, water.astype(f32), model)


def simulate_physics(volume, tracker_from_ct, projector: Projector, model: PhysicsModel | None = None, *, rng=None,
                     method: str = "fast", **decompose_options) -> PhysicsXRay:
    """A physical exposure of a CT at one pose.

    volume : :class:`carmnav.ct.Volume` (HU; decomposed with :func:`decompose` and ``decompose_options``) or a
        :class:`MaterialVolumes` (decompose once, reuse across poses). tracker_from_ct : (4, 4) rigid pose of the
        CT in the tracker frame. projector : the imager, posed in the tracker frame. model : :class:`PhysicsModel`.
    rng : noise seed or Generator. method : DRR method of the mass line integrals.
    """
    if isinstance(volume, Volume):
        volume = decompose(volume, **decompose_options)
    elif decompose_options:
        raise InputError(f"{', '.join(decompose_options)} belong to decompose(); these materials are decomposed")
    if not isinstance(volume, MaterialVolumes):
        raise InputError(f"simulate_physics() needs a Volume or MaterialVolumes, got {type(volume).__name__}")
    if np.asarray(tracker_from_ct).ndim != 2:
        raise InputError("simulate_physics() renders one pose; pass a single 4x4 tracker_from_ct")
    mass = mass_line_integrals(volume, tracker_from_ct, projector, method=method)
    mats = {n: volume.material(n) for n in volume.names}
    return physics_from_mass(mass, projector, model, rng=rng, materials=mats)


def simulate_xray_physics(volume, tracker_from_ct, projector: Projector, model: PhysicsModel | None = None, *,
                          rng=None, method: str = "fast", **decompose_options):
    """:func:`simulate_physics` packed as a :class:`carmnav.drr.SimulatedXRay` (what the registration tests and
    benchmarks consume), so a physical X-ray can replace ``carmnav.drr.simulate_xray``'s without changing it:
    ``intensity`` and ``log`` as :class:`PhysicsXRay`, ``line_integral`` the noise-free, scatter-free log of the
    primary ``-log(P / I_flat)`` (polychromatic: not the DRR's), ``i_flat`` the flat field's largest reading."""
    from carmnav.drr import SimulatedXRay

    shot = simulate_physics(volume, tracker_from_ct, projector, model, rng=rng, method=method, **decompose_options)
    inside = shot.flat > 0
    li = np.zeros(shot.log.shape, dtype=np.float32)
    li[inside] = -np.log(np.maximum(shot.primary[inside], 1e-30) / shot.flat[inside])
    return SimulatedXRay(shot.intensity, shot.log, li, float(shot.flat.max()))
