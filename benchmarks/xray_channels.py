"""Per-material mass integrals on a CT over 2^25 voxels: one walk for all materials (``render_channels``, what
``carmnav.xray.mass_line_integrals`` takes there) against one ``render`` per material, on the real chest CT
(512 x 512 x 133 = 34.9 M voxels; ../shared/data/chest-ct), an AP view of 256^2 pixels of 1.2 mm, both warm,
medians over ``--repeats``, interleaved; and their largest relative difference.

    python benchmarks/xray_channels.py [--repeats 7] [--ct ../shared/data/chest-ct/ct.nii.gz]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=ROOT.parent / "shared" / "data" / "chest-ct" / "ct.nii.gz")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    if not args.ct.exists():
        print(f"carmnav: error: no CT at {args.ct}; pass --ct with a CT over 2^25 voxels", file=sys.stderr)
        return 2
    from carmnav.ct import load_volume
    from carmnav.drr import render
    from carmnav.drr._channels import render_channels
    from carmnav.geometry import apply
    from carmnav.registration import carm_view
    from carmnav.xray import decompose
    from carmnav.xray._materials import _large

    vol = load_volume(args.ct)
    mats = decompose(vol)
    centre = apply(vol.ct_from_voxel, (np.array(vol.shape) - 1) / 2)
    proj = carm_view(centre, lao_deg=0.0, size_px=(256, 256), pixel_spacing_mm=(1.2, 1.2))
    pose, cv = np.eye(4), mats.channels()

    def renders():
        return {n: render(v, pose, proj, method="fast") for n, v in mats.volumes.items()}

    a, b = render_channels(cv, pose, proj), renders()  # warm: compile or load the kernels, build the layouts
    times = {"one walk, all materials (render_channels)": [], "one render per material": []}
    for _ in range(int(args.repeats)):
        t0 = time.perf_counter()
        render_channels(cv, pose, proj)
        times["one walk, all materials (render_channels)"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        renders()
        times["one render per material"].append(time.perf_counter() - t0)
    print(f"{args.ct.name}: {int(np.prod(vol.shape))} voxels, materials {', '.join(mats.names)}, over 2^25: "
          f"{_large(mats)}; 256^2 px of 1.2 mm, medians of {args.repeats}")
    for k, v in times.items():
        print(f"  {k}: {1000 * np.median(v):.1f} ms")
    rel = max(float(np.max(np.abs(a[n] - b[n])) / max(1e-12, float(np.max(np.abs(b[n]))))) for n in b)
    print(f"  largest difference: {rel:.1e} of the image maximum")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
