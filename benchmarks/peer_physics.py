"""DiffDRR side by side with carmnav on the physics registration cases (issue 10): the same X-rays made by
carmnav.xray's physical model (80 kVp spectrum, materials, scatter, CsI detector, noise), the same planning CT (a
different grid and HU noise, evaluation.planning_ct), the same starts.

    python benchmarks/peer_physics.py [--scene phantom|chest] [--cases 3] [--seed 7] [--peer-iterations 100]

carmnav registers each case with `carmnav.evaluation.physics_registration_case` (its default settings, 256^2 at
1.2 mm); DiffDRR (benchmarks/_diffdrr_peer.py, in the peer environment PEER_PYTHON, default /work/peers/bin/python;
see ../shared/PEERS.md) gets the same log images block-averaged to 128^2 and the planning CT as a NIfTI file.
Prints one row per case (mTRE after registration, time) and the medians. The seed is one no threshold was chosen
on (benchmarks/registration_verdict.py tunes on its own seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from carmnav.ct import save_volume
from carmnav.evaluation._registration import (
    _physics_scene,
    physics_planning_ct,
    physics_registration_case,
    physics_registration_cases,
    physics_xrays,
    scene_key,
)
from carmnav.geometry import apply
from carmnav.registration import perturb
from carmnav.registration._views import block_mean

PEER_SIZE_PX = 128


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="phantom", choices=["phantom", "chest"])
    ap.add_argument("--cases", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--max-translation-mm", type=float, default=20.0)
    ap.add_argument("--max-rotation-deg", type=float, default=10.0)
    ap.add_argument("--peer-iterations", type=int, default=100)
    ap.add_argument("--peer-renderer", default="trilinear", choices=["trilinear", "siddon"])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    py = os.environ.get("PEER_PYTHON", "/work/peers/bin/python")
    print(f"# peer physics benchmark {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, {os.cpu_count()} "
          f"CPUs, load average {os.getloadavg()[0]:.2f}; scene {args.scene}, one AP view, seed {args.seed}")
    cases = physics_registration_cases(args.cases, seed=args.seed, max_translation_mm=args.max_translation_mm,
                                       max_rotation_deg=args.max_rotation_deg, views=1, scene=args.scene)
    ours = []
    for name, case in cases.items():
        r = physics_registration_case(**case)
        ours.append(r)
        print(f"carmnav {name}: mTRE {r['initial_mtre_mm']:.2f} -> {r['final_mtre_mm']:.3f} mm, "
              f"{r['register_time_s']:.2f} s, converged {r['converged']}", flush=True)
    key = scene_key(scene=args.scene)
    _, pts, truth, projectors, _, _, _, _ = _physics_scene(*key)
    plan, _ = physics_planning_ct(key)
    p = projectors[0]
    f = max(1, p.size_px[0] // PEER_SIZE_PX)
    xrays = [block_mean(physics_xrays(key, 1, c["noise_seed"])[0][0], f) for c in cases.values()]
    inits = [perturb(truth, np.asarray(c["offset"]), apply(truth, pts.mean(axis=0))) for c in cases.values()]
    small = p.downsampled(f)
    if not Path(py).exists():
        print(f"DiffDRR: no peer python at {py} (set PEER_PYTHON; ../shared/PEERS.md); its column is missing")
        return
    with tempfile.TemporaryDirectory() as tmp:
        ct_path = save_volume(plan, Path(tmp) / "planning_ct.nii.gz")
        npz = Path(tmp) / "peer.npz"
        np.savez(npz, xrays=np.stack(xrays), size_px=small.size_px, pixel_spacing_mm=small.pixel_spacing_mm,
                 sdd_mm=small.sdd_mm, tracker_from_source=small.tracker_from_source, truth=truth,
                 inits=np.stack(inits), target_ct=pts[::10], ct_path=str(ct_path), threads=args.threads,
                 iterations=args.peer_iterations, renderer=args.peer_renderer)
        proc = subprocess.run([py, str(Path(__file__).with_name("_diffdrr_peer.py")), str(npz)],
                              capture_output=True, text=True, timeout=7200)
    if proc.returncode != 0:
        sys.exit("DiffDRR failed: " + (proc.stderr.strip().splitlines() or ["?"])[-1])
    peer = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"\nside by side ({args.scene}, physics X-rays, planning CT on another grid; carmnav 256^2 / 1.2 mm, "
          f"DiffDRR {args.peer_renderer} {PEER_SIZE_PX}^2, {args.peer_iterations} Adam iterations; DiffDRR's NCC "
          f"at the true pose {peer['ncc_at_truth']:.4f}):")
    print("| case | start mTRE (mm) | carmnav mTRE (mm) | carmnav time (s) | carmnav verdict | DiffDRR mTRE (mm) "
          "| DiffDRR time (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for k, (o, q) in enumerate(zip(ours, peer["cases"], strict=True)):
        print(f"| {k} | {o['initial_mtre_mm']:.2f} | {o['final_mtre_mm']:.3f} | {o['register_time_s']:.2f} | "
              f"{'converged' if o['converged'] else 'not converged'} | {q['mtre_mm']:.3f} | {q['time_s']:.1f} |")
    mo = [o["final_mtre_mm"] for o in ours]
    mq = [q["mtre_mm"] for q in peer["cases"]]
    print(f"| median | | {np.median(mo):.3f} | {np.median([o['register_time_s'] for o in ours]):.2f} | "
          f"{sum(o['converged'] for o in ours)}/{len(ours)} converged | {np.median(mq):.3f} | "
          f"{np.median([q['time_s'] for q in peer['cases']]):.1f} |")
    print(f"under 1 mm: carmnav {sum(m < 1 for m in mo)}/{len(mo)}, DiffDRR {sum(m < 1 for m in mq)}/{len(mq)}; "
          f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
