"""carmnav: plan and guide a mobile C-arm so that one X-ray exposure gives the desired view.

Stages (one subpackage each, data flowing one way; see docs/architecture.md):
``geometry`` (frames, transforms, imager projection, X-ray cone), ``ct`` (volumes, labels, meshes),
``phantom`` (the built-in synthetic spine), ``drr`` (digitally reconstructed radiographs),
``registration`` (CT-to-tracker 2D/3D registration), ``kinematics`` (the 8-DoF mobile C-arm),
``planning`` (reference-pose planning), ``io`` (the JSON file formats), ``report`` and ``cli``.
"""

from carmnav.errors import CarmnavError, InputError

__version__ = "0.1.0"
__all__ = ["CarmnavError", "InputError", "__version__"]
