"""Registration cases for the harness (scenes built once per worker process), each one seeded case:

- :func:`phantom_registration_case`: X-rays simulated from the registered CT itself by the DRR engine (the same
  model as the registration: an inverse crime, kept for the harness tests and the scaling benchmark);
- :func:`physics_registration_case`: the independent case: physics X-rays (carmnav.xray) of the patient CT and a
  different planning CT (:func:`planning_ct`: another grid and spacing, HU noise, optionally a soft-tissue warp)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from carmnav.geometry import from_rotvec

__all__ = ["phantom_registration_case", "phantom_registration_cases", "physics_registration_case",
           "physics_registration_cases", "planning_ct", "physics_xrays"]

CHEST_CT = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "chest-ct"
"""The chest CT of the benchmark (a checkout beside ../shared/data; absent on a fresh clone)."""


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


# --- an independent case: physics X-rays of the "patient", registration on a different planning CT -------------
PLANNING_SPACING_FACTOR = 1.3
"""Default planning-CT voxel size, as a multiple of the patient CT's (resampled onto another grid)."""

PLANNING_NOISE_HU = 15.0
"""Default standard deviation of the white HU noise added to the planning CT."""


def planning_ct(volume, *, spacing_factor: float = PLANNING_SPACING_FACTOR, noise_hu: float = PLANNING_NOISE_HU,
                origin_shift: float = 0.37, warp_mm: float = 0.0, warp_centre_ct=None, keep_centre_ct=None,
                keep_radius_mm: float = 40.0, seed: int = 0):
    """A planning CT that is not the patient: ``volume`` (carmnav.ct.Volume, HU) resampled by trilinear
    interpolation onto a grid of ``spacing_factor`` times its voxel size whose first voxel centre is shifted by
    ``origin_shift`` new voxels along each axis (so no sample falls on an old voxel centre), plus white Gaussian HU
    noise of ``noise_hu`` (seed ``seed``). Same CT frame (RAS+, mm): the true ``tracker_from_ct`` is unchanged.

    warp_mm : optional smooth non-rigid change: a displacement of up to ``warp_mm`` along +y (anterior) with a
        Gaussian profile (sigma 25 mm) about ``warp_centre_ct`` (3,) mm, multiplied by a ramp that is 0 within
        ``keep_radius_mm`` of ``keep_centre_ct`` (the target) and 1 beyond twice that: the anatomy away from the
        target moves, the target does not. 0: no warp."""
    from scipy.ndimage import map_coordinates

    from carmnav.ct import Volume
    from carmnav.errors import InputError

    f = float(spacing_factor)
    if not (np.isfinite(f) and f > 0):
        raise InputError(f"spacing_factor must be positive, got {spacing_factor}")
    a = np.asarray(volume.ct_from_voxel, dtype=float)
    old = np.array(volume.shape, dtype=float)
    new_shape = np.maximum(np.floor((old - 1.0) / f - origin_shift).astype(int) + 1, 2)
    ijk_new = np.stack(np.meshgrid(*[np.arange(n, dtype=np.float64) for n in new_shape], indexing="ij"), axis=-1)
    # new voxel (i, j, k) sits at old voxel coordinates (origin_shift + i) * f
    old_from_new = np.diag([f, f, f, 1.0])
    old_from_new[:3, 3] = origin_shift * f
    src = ijk_new * f + origin_shift * f
    if warp_mm:
        p_ct = src @ a[:3, :3].T + a[:3, 3]
        wc = np.asarray(warp_centre_ct, dtype=float)
        kc = np.asarray(keep_centre_ct, dtype=float)
        bump = np.exp(-((p_ct - wc) ** 2).sum(axis=-1) / (2 * 25.0**2))
        ramp = np.clip((np.linalg.norm(p_ct - kc, axis=-1) - keep_radius_mm) / keep_radius_mm, 0.0, 1.0)
        disp_ct = np.zeros_like(p_ct)
        disp_ct[..., 1] = float(warp_mm) * bump * ramp
        src = src + disp_ct @ np.linalg.inv(a[:3, :3]).T
    hu = map_coordinates(np.asarray(volume.hu, dtype=np.float32), src.reshape(-1, 3).T, order=1, mode="nearest")
    hu = hu.reshape(tuple(new_shape)).astype(np.float32)
    if noise_hu:
        hu += np.random.default_rng(seed).normal(0.0, float(noise_hu), hu.shape).astype(np.float32)
    return Volume(hu, a @ old_from_new, name=f"planning CT ({f:g}x spacing, {noise_hu:g} HU noise)")


def _target_scene(scene: str, phantom_seed: int, phantom_spacing_mm: float):
    """(patient Volume, target points p_ct (N, 3) mm) of ``scene``: "phantom" (L3) or "chest" (T12 + L1 of
    ../shared/data/chest-ct)."""
    from carmnav.geometry import apply

    if scene == "phantom":
        from carmnav.phantom import PhantomConfig, make_phantom

        ph = make_phantom(int(phantom_seed), PhantomConfig(spacing_mm=phantom_spacing_mm))
        vol, lab, names = ph.volume, ph.labels, ["vertebrae_L3"]
    elif scene == "chest":
        from carmnav.ct import load_labels, load_volume

        vol = load_volume(CHEST_CT / "ct.nii.gz")
        lab = load_labels(CHEST_CT / "labels.nii.gz")
        names = ["vertebrae_T12", "vertebrae_L1"]
    else:
        from carmnav.errors import InputError

        raise InputError(f"unknown scene {scene!r}; use 'phantom' or 'chest'")
    ijk = np.argwhere(np.isin(lab.labels, [lab.id_of(n) for n in names]))
    return vol, apply(lab.ct_from_voxel, ijk[:: max(1, len(ijk) // 4000)])


def _scene_planning_ct(patient, c_ct, spacing_factor, noise_hu, warp_mm, planning_seed):
    """The planning CT of a physics scene: :func:`planning_ct` of ``patient`` with the soft-tissue warp centred
    70 mm anterior of the target centre ``c_ct`` and none at the target."""
    return planning_ct(patient, spacing_factor=spacing_factor, noise_hu=noise_hu, warp_mm=warp_mm,
                       warp_centre_ct=c_ct + np.array([0.0, 70.0, 0.0]), keep_centre_ct=c_ct, seed=planning_seed)


def physics_planning_ct(scene_key: tuple):
    """(planning CT Volume, target points p_ct) of the scene ``scene_key`` (the arguments of
    :func:`_physics_scene`, as :func:`physics_registration_case` builds them): the volume registration gets, for
    a peer registration on the same cases (benchmarks/peer_physics.py)."""
    scene, phantom_seed, phantom_spacing_mm, _, _, spacing_factor, noise_hu, warp_mm, planning_seed = scene_key
    patient, pts = _target_scene(scene, phantom_seed, phantom_spacing_mm)
    return _scene_planning_ct(patient, pts.mean(axis=0), spacing_factor, noise_hu, warp_mm, planning_seed), pts


def scene_key(*, scene: str = "phantom", phantom_seed: int = 0, phantom_spacing_mm: float = 1.0, size_px: int = 256,
              pixel_spacing_mm: float = 1.2, spacing_factor: float = PLANNING_SPACING_FACTOR,
              noise_hu: float = PLANNING_NOISE_HU, warp_mm: float = 0.0, planning_seed: int = 0, **_) -> tuple:
    """The cache key of :func:`_physics_scene` for :func:`physics_registration_case`'s scene arguments (others
    ignored)."""
    return (str(scene), int(phantom_seed), float(phantom_spacing_mm), int(size_px), float(pixel_spacing_mm),
            float(spacing_factor), float(noise_hu), float(warp_mm), int(planning_seed))


PHYSICS_TRUTH = from_rotvec([0.02, -0.03, 0.05], [10.0, 5.0, 300.0])
"""The physics scenes' true tracker_from_ct (4, 4): the CT rotated a few degrees and 300 mm up the beam axis."""


@functools.lru_cache(maxsize=2)
def _physics_scene(scene: str, phantom_seed: int, phantom_spacing_mm: float, size_px: int, pixel_spacing_mm: float,
                   spacing_factor: float, noise_hu: float, warp_mm: float, planning_seed: int):
    """The independent scene, cached per process: the patient CT's mass line integrals per material at the true
    pose for AP and lateral views (carmnav.xray: decomposed materials, rendered once; each case adds its own
    polychromatic exposure, scatter, detector and noise), and the planning CT (:func:`planning_ct`) prepared for
    registration. Returns (prepared planning volume, target points p_ct, truth, projectors, mass images per view,
    materials, roi box (2, 3) mm, planning grid description)."""
    from carmnav.geometry import apply
    from carmnav.registration import carm_view, prepared_volume
    from carmnav.xray import decompose, mass_line_integrals

    patient, pts = _target_scene(scene, phantom_seed, phantom_spacing_mm)
    truth = PHYSICS_TRUTH
    c_ct = pts.mean(axis=0)
    c_tr = apply(truth, c_ct)
    projectors = [carm_view(c_tr, lao_deg=a, size_px=(size_px, size_px),
                            pixel_spacing_mm=(pixel_spacing_mm, pixel_spacing_mm)) for a in (0.0, 90.0)]
    mats = decompose(patient)
    mass = [mass_line_integrals(mats, truth, p, method="exact") for p in projectors]
    materials = {n: mats.material(n) for n in mats.names}
    plan = _scene_planning_ct(patient, c_ct, spacing_factor, noise_hu, warp_mm, planning_seed)
    dv = prepared_volume(plan)
    box = np.array([pts.min(axis=0), pts.max(axis=0)])
    grid = {"patient_shape": list(patient.shape), "patient_spacing_mm": patient.spacing.tolist(),
            "planning_shape": list(plan.shape), "planning_spacing_mm": plan.spacing.tolist(),
            "planning_origin_mm": plan.ct_from_voxel[:3, 3].tolist(), "patient_origin_mm":
            patient.ct_from_voxel[:3, 3].tolist()}
    return dv, pts, truth, projectors, mass, materials, box, grid


def physics_xrays(scene_key: tuple, views: int, noise_seed: int) -> list:
    """[(log image, projector)] of the cached scene ``scene_key`` (the arguments of :func:`_physics_scene`): one
    physical exposure per view (carmnav.xray.physics_from_mass with the default PhysicsModel: 80 kVp, 3 mm Al,
    CsI flat panel, convolution scatter with a grid, blur, quantum and electronic noise from ``noise_seed``)."""
    from carmnav.xray import physics_from_mass

    _, _, _, projectors, mass, materials, _, _ = _physics_scene(*scene_key)
    rng = np.random.default_rng(int(noise_seed))
    model = _physics_model()
    return [(physics_from_mass(mass[j], projectors[j], model, rng=rng, materials=materials).log, projectors[j])
            for j in range(views)]


@functools.lru_cache(maxsize=1)
def _physics_model():
    from carmnav.xray import PhysicsModel

    return PhysicsModel()


def physics_registration_case(*, offset: list, noise_seed: int, views: int = 1, scene: str = "phantom",
                              phantom_seed: int = 0, phantom_spacing_mm: float = 1.0, size_px: int = 256,
                              pixel_spacing_mm: float = 1.2, spacing_factor: float = PLANNING_SPACING_FACTOR,
                              noise_hu: float = PLANNING_NOISE_HU, warp_mm: float = 0.0, planning_seed: int = 0,
                              restarts: int = 2, options: dict | None = None) -> dict:
    """One registration judged on data its model did not make: the "patient" (``scene``: the phantom's L3, or the
    chest CT's T12 + L1) imaged by the physics model (carmnav.xray: polychromatic 80 kVp spectrum, NIST
    attenuation of air / soft tissue / bone, CsI detector, scatter and grid, blur, Poisson and electronic noise from
    ``noise_seed``), registered on a different planning CT (:func:`planning_ct`: ``spacing_factor`` x the voxel
    size on a shifted grid, ``noise_hu`` HU noise, optional ``warp_mm`` soft-tissue warp away from the target), from
    ``truth`` perturbed by ``offset`` (6,) [rotvec rad, translation mm] about the target centre (tracker frame).
    ``views`` 1 (AP) or 2 (+ lateral), ``size_px`` square detectors of ``pixel_spacing_mm``, SDD 1000 mm, source
    600 mm from the target. ``restarts`` and ``options`` (RegistrationSettings fields) as
    :func:`carmnav.registration.register`.

    Returns initial and final mTRE (mm), the verdict (converged, depth_reliable, message), similarity, NCC per
    view, the verdict's statistics, the error about the target centre ``error_centre`` (6,) [rotvec rad, mm] (truth
    relative to the result, as ``Result.covariance_centre``'s xi), the covariance about the centre, attempts and
    the registration's time (s)."""
    from carmnav.geometry import apply
    from carmnav.registration import mtre, offset_params, perturb, register

    if views not in (1, 2):
        from carmnav.errors import InputError

        raise InputError(f"views must be 1 or 2, got {views}")
    key = scene_key(scene=scene, phantom_seed=phantom_seed, phantom_spacing_mm=phantom_spacing_mm, size_px=size_px,
                    pixel_spacing_mm=pixel_spacing_mm, spacing_factor=spacing_factor, noise_hu=noise_hu,
                    warp_mm=warp_mm, planning_seed=planning_seed)
    dv, pts, truth, _, _, _, box, _ = _physics_scene(*key)
    init = perturb(truth, np.asarray(offset, dtype=float), apply(truth, pts.mean(axis=0)))
    xr = physics_xrays(key, views, noise_seed)
    res = register(dv, xr, init, roi=box, restarts=restarts, **(options or {}))
    err = offset_params(truth, res.tracker_from_ct, res.centre_tracker)
    return {"initial_mtre_mm": mtre(init, truth, pts), "final_mtre_mm": mtre(res.tracker_from_ct, truth, pts),
            "converged": bool(res.converged), "depth_reliable": bool(res.depth_reliable), "message": res.message,
            "similarity": float(res.similarity), "ncc": [float(v) for v in res.ncc],
            "verdict_stats": dict(res.verdict_stats), "covariance_scale": float(res.covariance_scale),
            "error_centre": err.tolist(),
            "covariance_centre": None if res.covariance_centre is None else res.covariance_centre.tolist(),
            "covariance_calibrated": bool(res.covariance_calibrated),
            "covariance_factor": float(res.covariance_factor), "depth_std_mm": res.depth_std_mm,
            "beam_direction": [list(map(float, p.beam_direction)) for p in _physics_scene(*key)[3][:views]],
            "attempts": int(res.attempts), "register_time_s": float(res.time_s)}


def physics_registration_cases(n: int, *, seed: int = 0, max_translation_mm: float = 20.0,
                               max_rotation_deg: float = 10.0, views: int = 1, **scene) -> dict[str, dict]:
    """``n`` seeded cases for :func:`physics_registration_case`: the offsets of
    :func:`carmnav.registration.random_offsets` (``seed``) and noise seed ``1000 * seed + k``, so seed sets are
    disjoint in both; keyed ``phys-<scene>-<views>v-<seed>-<k>``."""
    from carmnav.registration import random_offsets

    offs = random_offsets(n, max_translation_mm, max_rotation_deg, seed)
    name = scene.get("scene", "phantom")
    return {f"phys-{name}-{views}v-{seed}-{k:04d}": {"offset": offs[k].tolist(), "noise_seed": 1000 * seed + k,
                                                     "views": views, **scene} for k in range(n)}
