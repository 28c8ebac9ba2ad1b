"""Registration cases for the harness: the phantom scene (built once per worker process) and one seeded case."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["phantom_registration_case", "phantom_registration_cases"]


@functools.lru_cache(maxsize=2)
def _phantom_scene(phantom_seed: int, phantom_spacing_mm: float, size_px: int, pixel_spacing_mm: float):
    """(prepared volume, target points p_ct (N, 3) mm, tracker_from_ct truth, projectors, exact line integrals,
    roi box (2, 3) mm) of the phantom's L3 with AP and lateral views; cached per process, so a worker builds it
    once for all its cases."""
    from carmnav.drr import render
    from carmnav.geometry import apply, from_rotvec
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.registration import carm_view, prepared_volume

    ph = make_phantom(int(phantom_seed), PhantomConfig(spacing_mm=phantom_spacing_mm))
    lab = ph.labels
    ijk = np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))
    pts = apply(lab.ct_from_voxel, ijk[:: max(1, len(ijk) // 4000)])
    truth = from_rotvec([0.02, -0.03, 0.05], [10.0, 5.0, 300.0])
    c_tr = apply(truth, pts.mean(axis=0))
    projectors = [carm_view(c_tr, lao_deg=a, size_px=(size_px, size_px),
                            pixel_spacing_mm=(pixel_spacing_mm, pixel_spacing_mm)) for a in (0.0, 90.0)]
    dv = prepared_volume(ph.volume)
    li = [render(dv, truth, p, method="exact") for p in projectors]
    box = np.array([pts.min(axis=0), pts.max(axis=0)])
    return dv, pts, truth, projectors, li, box


def phantom_registration_case(*, offset: list, noise_seed: int, views: int = 1, phantom_seed: int = 0,
                              phantom_spacing_mm: float = 1.0, size_px: int = 256,
                              pixel_spacing_mm: float = 1.2) -> dict:
    """One registration of the phantom's L3 from ``truth`` perturbed by ``offset`` (6,) [rotvec rad, translation
    mm] about the target centre (tracker frame), on ``views`` simulated X-rays (1: AP, 2: + lateral; Poisson noise
    from ``noise_seed``; ``size_px`` square detectors of ``pixel_spacing_mm``, SDD 1000 mm, source 600 mm from
    the target), the phantom of ``phantom_seed`` at ``phantom_spacing_mm`` voxels. Returns initial and final mTRE
    (mm), the verdict, the similarity, attempts and the registration's time (s)."""
    from carmnav.geometry import apply
    from carmnav.registration import mtre, perturb, register, simulate_views

    dv, pts, truth, projectors, li, box = _phantom_scene(int(phantom_seed), float(phantom_spacing_mm), int(size_px),
                                                   float(pixel_spacing_mm))
    init = perturb(truth, np.asarray(offset, dtype=float), apply(truth, pts.mean(axis=0)))
    xr = simulate_views(dv, truth, projectors[:views], line_integrals=li[:views], seed=int(noise_seed))
    res = register(dv, xr, init, roi=box)
    return {"initial_mtre_mm": mtre(init, truth, pts), "final_mtre_mm": mtre(res.tracker_from_ct, truth, pts),
            "converged": bool(res.converged), "similarity": float(res.similarity), "attempts": int(res.attempts),
            "register_time_s": float(res.time_s)}


def phantom_registration_cases(n: int, *, seed: int = 0, max_translation_mm: float = 20.0,
                               max_rotation_deg: float = 10.0, views: int = 1, **scene) -> dict[str, dict]:
    """``n`` seeded cases for :func:`phantom_registration_case` (the offsets of
    :func:`carmnav.registration.random_offsets`, noise seed k), keyed ``reg-<views>v-<seed>-<k>``."""
    from carmnav.registration import random_offsets

    offs = random_offsets(n, max_translation_mm, max_rotation_deg, seed)
    return {f"reg-{views}v-{seed}-{k:04d}": {"offset": offs[k].tolist(), "noise_seed": k, "views": views, **scene}
            for k in range(n)}
