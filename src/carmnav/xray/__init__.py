"""X-ray physics on CPU: materials from the CT, a tube spectrum, polychromatic attenuation, scatter, detectors.

The DRR kernel (:func:`carmnav.drr.render`) stays the line-integral engine: :func:`decompose` splits a CT into
one partial-density volume per material (air / soft tissue / bone by HU with DeepDRR's thresholds, optionally a
soft transition, plus label-based materials such as a titanium implant), and :func:`mass_line_integrals` renders
each into a mass per area (g/cm^2) per pixel. :func:`tube_spectrum` (spekpy) and :func:`mass_attenuation`
(xraydb, NIST data) turn those into a polychromatic primary with beam hardening; :class:`ScatterModel` adds a
convolution scatter model with an anti-scatter grid; :class:`Detector` is an energy-integrating CsI flat panel or
an image intensifier (gain, blur, quantum and electronic noise, saturation). :func:`simulate_physics` chains them
for one pose. :class:`IIDistortion` simulates an image intensifier's pincushion and S-distortion;
:func:`calibrate_dot_grid` fits its correction from a dot-grid image and :func:`dewarp_image` applies it.
See docs/xray.md.

spekpy and xraydb are imported only when a spectrum or an attenuation coefficient is first needed
(``pip install 'carmnav[xray]'``).
"""

from carmnav.xray._detector import DETECTORS, Detector, get_detector
from carmnav.xray._distortion import (
    DistortionCorrection,
    IIDistortion,
    calibrate_dot_grid,
    detect_dots,
    dewarp_image,
    distort_image,
    dot_grid_mass,
    read_correction,
    write_correction,
)
from carmnav.xray._materials import (
    DEEPDRR_THRESHOLDS_HU,
    MATERIALS,
    Material,
    MaterialVolumes,
    decompose,
    density_from_hu,
    get_material,
    mass_line_integrals,
    material_fractions,
)
from carmnav.xray._scatter import ScatterModel, scatter_signal, spr_infinite
from carmnav.xray._simulate import (
    PhysicsModel,
    PhysicsXRay,
    physics_from_mass,
    polychromatic_primary,
    simulate_physics,
    simulate_xray_physics,
    water_equivalent_cm,
)
from carmnav.xray._spectrum import (
    KVP_RANGE,
    Spectrum,
    air_mu_en,
    heel_factor,
    hvl_mm_al,
    mass_attenuation,
    tube_spectrum,
)

__all__ = [
    "DEEPDRR_THRESHOLDS_HU",
    "DETECTORS",
    "KVP_RANGE",
    "MATERIALS",
    "Detector",
    "DistortionCorrection",
    "IIDistortion",
    "Material",
    "MaterialVolumes",
    "PhysicsModel",
    "PhysicsXRay",
    "ScatterModel",
    "Spectrum",
    "air_mu_en",
    "calibrate_dot_grid",
    "decompose",
    "density_from_hu",
    "detect_dots",
    "dewarp_image",
    "distort_image",
    "dot_grid_mass",
    "get_detector",
    "get_material",
    "heel_factor",
    "hvl_mm_al",
    "mass_attenuation",
    "mass_line_integrals",
    "material_fractions",
    "physics_from_mass",
    "polychromatic_primary",
    "read_correction",
    "scatter_signal",
    "simulate_physics",
    "simulate_xray_physics",
    "spr_infinite",
    "tube_spectrum",
    "water_equivalent_cm",
    "write_correction",
]
