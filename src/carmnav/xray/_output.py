"""``carmnav drr --physics``: parse the physics options, simulate, write the intensity and log images.

Both images get the X-ray sidecar of docs/conventions.md (:func:`carmnav.io.write_xray`): the intensity at the
``--out`` path (``"values": "intensity"``, detector units) and the log image ``-log(I / I_flat)`` beside it as
``<stem>_log<suffix>`` (``"values": "line_integral"``), each with a ``"physics"`` key describing the model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from carmnav.errors import InputError

__all__ = ["log_path", "parse_label_materials", "physics_model", "write_physics_xray"]


def log_path(out: Path) -> Path:
    """``xray.png`` -> ``xray_log.png``."""
    out = Path(out)
    return out.with_name(f"{out.stem}_log{out.suffix}")


def parse_label_materials(items) -> dict:
    """``["vertebrae_L3=titanium", ...]`` -> {material: [label names]} (a material may collect several labels)."""
    from carmnav.xray._materials import get_material

    out: dict = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--label-material must be LABEL=MATERIAL (e.g. vertebrae_L3=titanium), got {item!r}")
        lab, mat = (x.strip() for x in item.split("=", 1))
        if not lab:
            raise InputError(f"--label-material {item!r}: no label name before '='")
        out.setdefault(get_material(mat).name, []).append(lab)
    return out


def physics_model(*, kvp: float, filter_mm_al: float, filter_mm_cu: float = 0.0, anode_angle_deg: float = 12.0,
                  mas: float = 1.0, detector: str = "csi", scatter: bool = True, grid: bool = True,
                  heel: bool = False, noise: bool = True):
    """The :class:`PhysicsModel` of the command-line options (degrees only here, at the edge)."""
    from carmnav.xray._scatter import ScatterModel
    from carmnav.xray._simulate import PhysicsModel
    from carmnav.xray._spectrum import tube_spectrum

    spec = tube_spectrum(kvp, filter_mm_al=filter_mm_al, filter_mm_cu=filter_mm_cu,
                         anode_angle_rad=float(np.radians(anode_angle_deg)))
    return PhysicsModel(spectrum=spec, mas=mas, detector=detector, scatter=ScatterModel(grid=grid) if scatter else None,
                        heel=heel, noise=noise)


def write_physics_xray(out: Path, volume, tracker_from_ct, projector, model, /, *, labels=None, label_materials=None,
                       transition_hu: float = 0.0, seed: int = 0, **extra):
    """Simulate one exposure and write both images; returns (result, [(image path, sidecar path), ...]).

    extra : more sidecar keys; ``extra["method"]`` (default "fast") is also the DRR method of the mass integrals."""
    from carmnav.drr._output import write_rendered
    from carmnav.xray._materials import decompose
    from carmnav.xray._simulate import simulate_physics

    mats = decompose(volume, transition_hu=transition_hu, label_materials=label_materials or None, labels=labels)
    res = simulate_physics(mats, tracker_from_ct, projector, model, rng=seed, method=extra.get("method", "fast"))
    body = res.log > 0.05  # pixels behind the patient: the PNG window of both images
    body = body if body.any() else None
    desc = {**model.describe(), "materials": mats.description}
    written = [write_rendered(out, res.intensity, projector, "intensity", body=body, physics=desc, seed=seed,
                              i_flat_max=float(res.flat.max()), **extra),
               write_rendered(log_path(out), res.log, projector, "line_integral", body=body, physics=desc, seed=seed,
                              **extra)]
    return res, written
