"""Energy-integrating detectors: a CsI flat panel and an image intensifier.

A photon of energy E reaching the detector interacts in the scintillator (CsI, thickness ``t``) with probability
``eta(E) = 1 - exp(-mu_CsI(E) t)`` and is assumed to deposit all of E there (K-fluorescence escape ignored); the
signal is ``gain * sum_E N(E) eta(E) E`` in detector units (DU). Quantum noise: the interacting photons are
Poisson per energy bin, so the signal has mean ``m = g sum N eta E`` and variance ``v = g^2 sum N eta E^2``; it is
drawn as ``k * Poisson(m / k)`` with ``k = v / m`` (a scaled Poisson with exactly that mean and variance). The
scintillator's blur (a Gaussian PSF, sigma in detector mm; MTF ``exp(-2 pi^2 sigma^2 f^2)``) acts on the noisy
signal, then the image intensifier's veiling glare (a broad Gaussian carrying ``glare_fraction`` of the signal),
then electronic (readout) noise, Gaussian of ``electronic_noise_du``, and saturation at ``saturation_du``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from carmnav.xray._lookup import lookup
from carmnav.xray._materials import get_material
from carmnav.xray._spectrum import mass_attenuation

__all__ = ["DETECTORS", "Detector", "get_detector"]


@dataclass(frozen=True)
class Detector:
    """An energy-integrating X-ray detector.

    name : "csi" (flat panel) or "ii" (image intensifier). scintillator_mm : CsI thickness, mm.
    gain_du_per_kev : detector units per keV deposited. blur_sigma_mm : Gaussian PSF sigma at the detector, mm.
    electronic_noise_du : readout noise (standard deviation), DU. saturation_du : largest reading, DU.
    glare_fraction, glare_sigma_mm : veiling glare of an image intensifier (0 for a flat panel).
    field_diameter_mm : circular input field of an image intensifier (None: the whole rectangular panel).
    """

    name: str
    scintillator_mm: float
    gain_du_per_kev: float
    blur_sigma_mm: float
    electronic_noise_du: float
    saturation_du: float
    glare_fraction: float = 0.0
    glare_sigma_mm: float = 20.0
    field_diameter_mm: float | None = None

    def absorption(self, energies_kev) -> np.ndarray:
        """Interaction probability eta(E) in the CsI layer (dimensionless, 0-1)."""
        mu = mass_attenuation("csi", energies_kev) * get_material("csi").density_g_per_cm3 / 10.0  # 1/mm
        return 1.0 - np.exp(-mu * self.scintillator_mm)

    def response(self, energies_kev) -> tuple[np.ndarray, np.ndarray]:
        """(signal per photon, signal^2 per photon) at each energy: ``g eta E`` and ``g^2 eta E^2``, DU, DU^2."""
        e = np.asarray(energies_kev, dtype=float)
        eta = self.absorption(e)
        g = self.gain_du_per_kev
        return g * eta * e, g * g * eta * e * e

    def with_options(self, **changes) -> Detector:
        return replace(self, **changes)


#: The built-in detectors: a CsI:Tl flat panel (0.6 mm; PSF sigma 0.125 mm, MTF 0.5 at about 1.5 lp/mm) and an
#: image intensifier (0.4 mm CsI input phosphor, sigma 0.2 mm, 5 % veiling glare, 300 mm field). The gain makes a
#: 16-bit reading (65535 DU) saturate without an object at about 4.7 mAs, 80 kVp, 3 mm Al, 0.5 mm pixels, 1 m.
DETECTORS = {
    "csi": Detector("csi", 0.6, 1e-3, 0.125, 2.0, 65535.0),
    "ii": Detector("ii", 0.4, 1e-3, 0.2, 2.0, 65535.0, glare_fraction=0.05, glare_sigma_mm=20.0,
                   field_diameter_mm=300.0),
}


def get_detector(name) -> Detector:
    """A built-in detector by name ("csi", "ii"), or ``name`` itself when it is a :class:`Detector`."""
    return lookup(name, DETECTORS, Detector, "detector")
