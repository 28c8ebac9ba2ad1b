"""Make the built-in spine phantom, render DRRs of it and simulate an X-ray.

Writes into OUT_DIR (default: a new temporary folder): the phantom's files, a PA DRR with its JSON geometry
sidecar (the X-ray format of docs/conventions.md) and a simulated exposure. Run:

    python examples/drr_of_the_phantom.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

from carmnav.drr import ncc, prepare, render, simulate_xray
from carmnav.geometry import Projector, SourcePose, transform_from_source_pose
from carmnav.io import write_xray
from carmnav.phantom import PhantomConfig, make_phantom

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="carmnav-drr-"))

# The phantom: L1-L5, discs and skin fiducials in a soft-tissue block (2 mm voxels to keep the example quick).
phantom = make_phantom(seed=0, config=PhantomConfig(spacing_mm=2.0))
files = phantom.save(out / "phantom")  # ct.nii.gz, labels.nii.gz, labels.csv, markers.json, skin.ply
print("phantom:", phantom.volume.shape, "voxels ->", ", ".join(p.name for p in files.values()))

# A PA view in the CT frame (RAS, mm): the source 600 mm posterior of the CT centre, the beam along +y
# (direction angles 90, 0, 90 deg with the x, y, z axes). Here the tracker frame is the CT frame.
tracker_from_ct = np.eye(4)
pose = transform_from_source_pose(SourcePose(0.0, -600.0, 0.0, np.pi / 2, 0.0, np.pi / 2, 0.0))
projector = Projector(sdd_mm=1000.0, size_px=(192, 192), pixel_spacing_mm=(2.0, 2.0), tracker_from_source=pose)

# Prepare the volume once (HU to mu, crop to the body), then render with each method.
volume = prepare(phantom.volume)
images = {m: render(volume, tracker_from_ct, projector, method=m) for m in ("fast", "exact", "joseph")}
for m, img in images.items():
    print(f"{m:7s} max line integral {img.max():.3f}, NCC vs exact {ncc(img, images['exact']):.6f}")
# "fast" and "exact" are two implementations of the same exact radiological path: equal up to rounding.
assert np.allclose(images["fast"], images["exact"], atol=1e-4)

# Write the DRR with its geometry (image[v, u]: rows, cols) and read back where it went.
sidecar = write_xray(out / "pa.json", images["fast"], projector, values="line_integral")
print("DRR written:", sidecar, "+", sidecar.with_suffix(".npy").name)

# A simulated exposure: I = I0 exp(-DRR), 10 % scatter, Poisson noise (seeded).
xray = simulate_xray(volume, tracker_from_ct, projector, i0=1e4, scatter_fraction=0.1, rng=0)
write_xray(out / "pa_xray.json", xray.intensity, projector, values="intensity")
print(f"simulated X-ray: intensity {xray.intensity.min():.0f} .. {xray.intensity.max():.0f} photons per pixel")
print("output folder:", out)
