"""X-ray physics benchmark: the model against independent numbers, and its cost against a monochromatic DRR.

Run from the repository root with the project's venv (``pip install -e '.[xray]'``; see benchmarks/README_xray.md):

    python benchmarks/xray.py                 # validation and timing
    python benchmarks/xray.py --parts validation
    python benchmarks/xray.py --parts timing --size 256 --repeats 7

Parts:

- ``validation``: centre-pixel transmission (primary / flat, noise-free, no scatter) of a water slab (10, 20 cm)
  and a cortical-bone slab (3 cm at 1500 HU) against Beer-Lambert summed by hand over spekpy's spectrum at 0.25 keV
  bins (the model uses 1 keV), with xraydb's own material table for water and the ICRU-44 fractions for bone, and
  xraydb's formula parser for the CsI detector weight; the first HVL in Al of carmnav (xraydb Al, NIST air
  mu_en/rho) against spekpy's ``get_hvl1``; the scatter-to-primary ratio at the centre of a 20 cm water slab under
  a 30 x 30 cm field at the detector, without and with the grid. The hand calculations are imported from
  ``tests/xray/test_xray_validation.py``, so the numbers printed are the ones the tests assert.
- ``timing``: the spine phantom at 1 mm, a PA view, ``size`` x ``size`` pixels of 1.2 mm: a monochromatic DRR
  (``render`` on a prepared volume, method fast) against the physics image (``simulate_physics`` on decomposed
  materials: the mass integrals in one walk of the material-coded total density, the spectral sum, scatter,
  detector), with and without the CT's air as a material, all warm, medians over ``repeats``, interleaved, in one
  process (so the ratios compare like with like on a shared machine; the load average is printed before and
  after). Also its parts: the mass integrals by that walk, by one render per material (the previous path) and by
  the multi-channel walk (what a soft transition takes on CTs over 2^25 voxels), ``render(volume, mask=material
  mask)`` per material per call (mu instead of density, prepared again on every call since a mask array is never
  cached), and what follows the mass integrals (``physics_from_mass``: spectral sum, scatter, grid, detector).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests", "xray"))


def machine() -> str:
    import numba

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, numba threads "
            f"{numba.get_num_threads()}, Python {platform.python_version()}, numpy {np.__version__}")


def validation() -> None:
    import spekpy
    import xraydb
    from test_xray_validation import _spr, hand_csi_weight, hand_spectrum, model_transmission, slab_volume

    from carmnav import xray

    print("\n## Validation (independent numbers)\n")
    print("| case | carmnav | independent | rel. diff |")
    print("| --- | --- | --- | --- |")
    e, f = hand_spectrum()
    w = f * hand_csi_weight(e)
    for t_mm in (100.0, 200.0):
        tm, _ = model_transmission(slab_volume(t_mm, 0.0), "water")
        mu = xraydb.material_mu("water", e * 1000.0)
        th = float(np.sum(w * np.exp(-mu * t_mm / 10.0)) / np.sum(w))
        print(f"| water {t_mm / 10:.0f} cm, 80 kVp 3 mm Al, transmission | {tm:.5f} | {th:.5f} | "
              f"{(tm - th) / th:+.2%} |")
    hu = 1500.0
    rho = min(0.001029 * hu + 1.030, 0.0005886 * hu + 1.03)
    tm, _ = model_transmission(slab_volume(30.0, hu))
    fr = {"H": 0.034, "C": 0.155, "N": 0.042, "O": 0.435, "Na": 0.001, "Mg": 0.002, "P": 0.103, "S": 0.003,
          "Ca": 0.225}
    mu_rho = sum(wt * xraydb.mu_elam(el, e * 1000.0) for el, wt in fr.items())
    th = float(np.sum(w * np.exp(-mu_rho * rho * 3.0)) / np.sum(w))
    print(f"| cortical bone 3 cm ({hu:.0f} HU, {rho:.3f} g/cm^3), transmission | {tm:.5f} | {th:.5f} | "
          f"{(tm - th) / th:+.2%} |")
    for kvp, al in ((60.0, 2.5), (80.0, 3.0), (120.0, 4.0)):
        s = spekpy.Spek(kvp=kvp, th=12.0, dk=1.0)
        s.filter("Al", al)
        ref = s.get_hvl1()
        got = xray.hvl_mm_al(xray.tube_spectrum(kvp, filter_mm_al=al))
        print(f"| HVL {kvp:.0f} kVp {al:g} mm Al, mm Al (vs spekpy get_hvl1) | {got:.3f} | {ref:.3f} | "
              f"{(got - ref) / ref:+.2%} |")
    print(f"| SPR, 20 cm water, 30 x 30 cm field, no grid (literature 2-6) | {_spr(200.0):.2f} | 2-6 | |")
    print(f"| SPR, same, 10:1 grid | {_spr(200.0, grid=True):.2f} | | |")
    print(f"| SPR, 10 / 30 cm water, no grid | {_spr(100.0):.2f} / {_spr(300.0):.2f} | | |")


def _median_s(fns: dict, repeats: int) -> dict:
    """Interleaved medians (s) of each function after one warm-up call each."""
    for fn in fns.values():
        fn()
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in ts.items()}


def timing(size: int, repeats: int) -> None:
    from carmnav import xray
    from carmnav.drr import prepare, render
    from carmnav.drr._channels import render_channels
    from carmnav.geometry import Projector, SourcePose, transform_from_source_pose
    from carmnav.phantom import make_phantom

    load0 = _load()
    ph = make_phantom(0)
    vol = ph.volume
    t = transform_from_source_pose(SourcePose(0.0, -400.0, 0.0, *np.radians([90.0, 0.0, 90.0])))
    proj = Projector(1000.0, (size, size), (1.2 * 256 / size, 1.2 * 256 / size), tracker_from_source=t)
    eye = np.eye(4)
    t0 = time.perf_counter()
    dv = prepare(vol)
    t_prep = time.perf_counter() - t0
    t0 = time.perf_counter()
    mats = xray.decompose(vol)
    t_dec = time.perf_counter() - t0
    mats_no_air = xray.decompose(vol, materials=("soft_tissue", "bone"))
    model = xray.PhysicsModel()
    frac = xray.material_fractions(vol.hu)
    masks = {k: frac[k] > 0 for k in ("soft_tissue", "bone")}  # air has mu = 0 at -1000 HU: nothing to mask
    t0 = time.perf_counter()
    xray.simulate_physics(mats, eye, proj, model, rng=0)
    t_first = time.perf_counter() - t0

    mass = xray.mass_line_integrals(mats, eye, proj)
    per_material = {n: v for n, v in mats.volumes.items()}
    fns = {
        "monochromatic DRR (render, fast)": lambda: render(dv, eye, proj),
        "physics image (3 materials)": lambda: xray.simulate_physics(mats, eye, proj, model, rng=0),
        "physics image (no air: 2 materials)": lambda: xray.simulate_physics(mats_no_air, eye, proj, model, rng=0),
        "mass integrals, 3 materials, one walk of the material-coded total density (what simulate_physics does)":
            lambda: xray.mass_line_integrals(mats, eye, proj),
        "mass integrals, 3 materials, one render per material":
            lambda: [render(v, eye, proj) for v in per_material.values()],
        "mass integrals, 3 materials, the multi-channel walk (soft transitions on CTs over 2^25 voxels)":
            lambda: render_channels(mats.channels(), eye, proj, materials=False),
        "mass integrals, render(mask=) per material (soft tissue, bone: 2 prepares + renders)":
            lambda: [render(vol, eye, proj, mask=m) for m in masks.values()],
        "after the mass integrals: spectrum, scatter, detector (physics_from_mass)":
            lambda: xray.physics_from_mass(mass, proj, model, rng=0),
    }
    res = _median_s(fns, repeats)
    print(f"\n## Cost, phantom {vol.shape} at 1 mm, {size}x{size} pixels, median of {repeats} (warm)\n")
    print(f"prepare (mu) {t_prep:.2f} s; decompose (3 partial densities) {t_dec:.2f} s; first physics image "
          f"{t_first:.2f} s (spectrum, attenuation tables, material table; kernels compiled or loaded)\n")
    print("| what | ms | x monochromatic DRR |")
    print("| --- | --- | --- |")
    base = res["monochromatic DRR (render, fast)"]
    for k, v in res.items():
        print(f"| {k} | {1000 * v:.1f} | {v / base:.2f} |")
    print(f"\nload average before / after: {load0} / {_load()}")


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on this platform
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="+", default=["validation", "timing"], choices=["validation", "timing"])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    if "validation" in args.parts:
        validation()
    if "timing" in args.parts:
        timing(args.size, args.repeats)


if __name__ == "__main__":
    main()
