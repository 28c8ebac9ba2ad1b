"""X-ray tube spectra from spekpy, mass attenuation from xraydb (NIST), and the half-value layer.

:func:`tube_spectrum` asks spekpy (Poludniowski et al.; ``pip install spekpy``) for a tungsten-anode spectrum at a
kVp, an aluminium (and optional copper) filtration and an anode angle, once per setting (cached). Fluence is per
energy bin, per mm^2, per mAs at 1000 mm from the focal spot on the central axis.

:func:`mass_attenuation` sums xraydb's elemental total mass attenuation (Elam et al., coherent scattering
included) over a material's mass fractions: cm^2/g.

:func:`hvl_mm_al` finds the aluminium thickness that halves the air kerma of a spectrum, with xraydb's Al
attenuation and the NIST (Hubbell and Seltzer) mass energy-absorption coefficients of dry air: an HVL computed
independently of spekpy's own (``Spek.get_hvl1``), which the tests compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from carmnav.errors import InputError
from carmnav.xray._materials import get_material

__all__ = ["KVP_RANGE", "Spectrum", "hvl_mm_al", "mass_attenuation", "tube_spectrum", "air_mu_en"]

#: kVp range carmnav asks spekpy for (tungsten anode; spekpy's model is validated from 20 to 300 kV, Bujila et
#: al. 2020); outside it the call is refused.
KVP_RANGE = (20.0, 300.0)
#: Anode angles (degrees) accepted: spekpy's geometry divides by sin(angle).
ANODE_ANGLE_RANGE_DEG = (3.0, 45.0)

# NIST X-ray mass energy-absorption coefficients of dry air (Hubbell & Seltzer, NISTIR 5632, Table 4):
# energy (MeV), mu_en/rho (cm^2/g).
_AIR_MU_EN = np.array([
    (1.0e-02, 4.742), (1.5e-02, 1.334), (2.0e-02, 0.5389), (3.0e-02, 0.1537), (4.0e-02, 0.06833),
    (5.0e-02, 0.04098), (6.0e-02, 0.03041), (8.0e-02, 0.02407), (1.0e-01, 0.02325), (1.5e-01, 0.02496),
    (2.0e-01, 0.02672), (3.0e-01, 0.02872), (4.0e-01, 0.02949), (5.0e-01, 0.02966),
])


def air_mu_en(energies_kev) -> np.ndarray:
    """Mass energy-absorption coefficient of dry air (cm^2/g) at ``energies_kev``, log-log interpolated in the
    NIST table (10-500 keV; below 10 keV extrapolated along the first segment)."""
    e = np.log(np.asarray(energies_kev, dtype=float) / 1000.0)
    x, y = np.log(_AIR_MU_EN[:, 0]), np.log(_AIR_MU_EN[:, 1])
    slope = (y[1] - y[0]) / (x[1] - x[0])
    out = np.interp(e, x, y)
    below = e < x[0]
    out[below] = y[0] + slope * (e[below] - x[0])
    return np.exp(out)


@lru_cache(maxsize=256)
def _mass_attenuation_cached(mat, energies_kev: tuple) -> np.ndarray:
    import xraydb

    e_ev = np.asarray(energies_kev, dtype=float) * 1000.0
    mu = np.zeros(len(e_ev))
    for el, w in mat.composition:
        mu += w * np.asarray(xraydb.mu_elam(el, e_ev, kind="total"), dtype=float)
    mu.setflags(write=False)
    return mu


def mass_attenuation(material, energies_kev) -> np.ndarray:
    """Total mass attenuation coefficient mu/rho (cm^2/g) of a material (name or :class:`Material`) at the
    energies (keV), from xraydb's elemental data by mass fractions (cached per material and energies)."""
    mat = get_material(material)
    e = tuple(float(x) for x in np.atleast_1d(energies_kev))
    if not e or min(e) <= 0:
        raise InputError("energies must be positive, keV")
    return _mass_attenuation_cached(mat, e)


@dataclass(frozen=True, eq=False)
class Spectrum:
    """A tube spectrum.

    energies_kev : (N,) bin centres, keV. fluence : (N,) photons per bin per mm^2 per mAs at 1000 mm on the
    central axis. kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev : the setting it was made for.
    """

    energies_kev: np.ndarray
    fluence: np.ndarray
    kvp: float
    filter_mm_al: float
    filter_mm_cu: float
    anode_angle_rad: float
    bin_kev: float

    @property
    def mean_energy_kev(self) -> float:
        """Fluence-weighted mean energy, keV."""
        return float(np.sum(self.energies_kev * self.fluence) / np.sum(self.fluence))

    @property
    def total_fluence(self) -> float:
        """Photons per mm^2 per mAs at 1000 mm."""
        return float(np.sum(self.fluence))

    def describe(self) -> dict:
        return {"kvp": self.kvp, "filter_mm_al": self.filter_mm_al, "filter_mm_cu": self.filter_mm_cu,
                "anode_angle_deg": float(np.degrees(self.anode_angle_rad)), "bin_kev": self.bin_kev,
                "mean_energy_kev": round(self.mean_energy_kev, 3)}


def _check_setting(kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev):
    kvp = float(kvp)
    if not (np.isfinite(kvp) and KVP_RANGE[0] <= kvp <= KVP_RANGE[1]):
        raise InputError(f"kVp {kvp:g} is outside the spectrum model's range {KVP_RANGE[0]:g}-{KVP_RANGE[1]:g} kV "
                         "(spekpy, tungsten anode)")
    for what, v in (("aluminium filtration", filter_mm_al), ("copper filtration", filter_mm_cu)):
        if not (np.isfinite(float(v)) and 0 <= float(v) <= 100):
            raise InputError(f"{what} must be between 0 and 100 mm, got {v}")
    deg = float(np.degrees(float(anode_angle_rad)))
    if not (np.isfinite(deg) and ANODE_ANGLE_RANGE_DEG[0] <= deg <= ANODE_ANGLE_RANGE_DEG[1]):
        raise InputError(f"anode angle {deg:g} deg is outside {ANODE_ANGLE_RANGE_DEG[0]:g}-"
                         f"{ANODE_ANGLE_RANGE_DEG[1]:g} deg")
    bk = float(bin_kev)
    if not (np.isfinite(bk) and 0.1 <= bk <= 10):
        raise InputError(f"spectrum bin width must be 0.1-10 keV, got {bin_kev}")
    return kvp, float(filter_mm_al), float(filter_mm_cu), float(anode_angle_rad), bk


@lru_cache(maxsize=64)
def _spek(kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev):
    """The filtered spekpy model of a setting (cached)."""
    try:
        import spekpy
    except ImportError as e:  # pragma: no cover - spekpy is a dependency of the xray extra
        raise InputError("the X-ray physics model needs spekpy: pip install 'carmnav[xray]'") from e
    try:
        s = spekpy.Spek(kvp=kvp, th=float(np.degrees(anode_angle_rad)), dk=bin_kev)
        if filter_mm_al > 0:
            s.filter("Al", filter_mm_al)
        if filter_mm_cu > 0:
            s.filter("Cu", filter_mm_cu)
    except Exception as e:  # spekpy raises bare Exceptions for settings it refuses
        raise InputError(f"spekpy refused the spectrum setting: {e}") from None
    return s


@lru_cache(maxsize=64)
def _tube_spectrum_cached(kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev) -> Spectrum:
    s = _spek(kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev)
    k, f = s.get_spectrum(diff=False)  # photons per bin per cm^2 per mAs at 100 cm
    k = np.asarray(k, dtype=float)
    f = np.nan_to_num(np.asarray(f, dtype=float), nan=0.0, posinf=0.0, neginf=0.0) / 100.0  # per mm^2
    keep = f > f.max() * 1e-6  # drop empty bins (the filter removes the lowest energies)
    k, f = k[keep], f[keep]
    k.setflags(write=False)
    f.setflags(write=False)
    return Spectrum(k, f, kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev)


def tube_spectrum(kvp: float = 80.0, *, filter_mm_al: float = 3.0, filter_mm_cu: float = 0.0,
                  anode_angle_rad: float = float(np.radians(12.0)), bin_kev: float = 1.0) -> Spectrum:
    """The spectrum of a tungsten-anode tube (spekpy), cached per setting.

    kvp : tube voltage, kV (20-300). filter_mm_al, filter_mm_cu : total filtration, mm of Al and Cu.
    anode_angle_rad : anode (target) angle, rad (3-45 deg). bin_kev : energy bin width, keV.
    """
    return _tube_spectrum_cached(*_check_setting(kvp, filter_mm_al, filter_mm_cu, anode_angle_rad, bin_kev))


def heel_factor(spectrum: Spectrum, offsets_mm, sdd_mm: float) -> np.ndarray:
    """Relative emission (1 on the central axis) towards detector offsets ``offsets_mm`` (mm, along the
    anode-cathode axis, positive towards the cathode) for a detector at ``sdd_mm``: the heel effect and the longer
    oblique path through the filter, as spekpy models them, without the inverse square. The spectral change
    off-axis is ignored; only the fluence scales."""
    s = _spek(spectrum.kvp, spectrum.filter_mm_al, spectrum.filter_mm_cu, spectrum.anode_angle_rad,
              spectrum.bin_kev)
    z_cm = float(sdd_mm) / 10.0
    off = np.asarray(offsets_mm, dtype=float)
    grid = np.linspace(off.min(), off.max(), 9) if off.size > 1 and off.max() > off.min() else np.array([off.min()])
    flu0 = s.get_flu(x=0.0, y=0.0, z=z_cm)
    vals = np.array([s.get_flu(x=float(g) / 10.0, y=0.0, z=z_cm) for g in grid]) / flu0
    # spekpy's fluence at (x, 0, z) falls off as 1 / (x^2 + z^2); undo that (the simulation applies the
    # inverse square and the obliquity per pixel) and keep the heel effect and the longer oblique filter path
    vals = vals * (z_cm**2 + (grid / 10.0) ** 2) / z_cm**2
    return np.interp(off, grid, vals) if len(grid) > 1 else np.full(off.shape, vals[0])


def hvl_mm_al(spectrum: Spectrum) -> float:
    """First half-value layer in aluminium, mm: the Al thickness that halves the air kerma of ``spectrum``
    (narrow beam; xraydb's Al attenuation, NIST air mu_en/rho)."""
    from scipy.optimize import brentq

    e = spectrum.energies_kev
    w = spectrum.fluence * e * air_mu_en(e)
    mu_al = mass_attenuation("aluminium", e) * get_material("aluminium").density_g_per_cm3 / 10.0  # 1/mm
    k0 = w.sum()

    def f(t):
        return np.sum(w * np.exp(-mu_al * t)) / k0 - 0.5

    return float(brentq(f, 0.0, 200.0, xtol=1e-6))
