"""Register the phantom CT into the tracker frame from two simulated X-rays (AP and lateral).

The true pose of the CT is known, X-rays are simulated at it (exact line integrals, scatter, Poisson noise), the
registration starts from a pose about 9 mm / 4 deg off, and the error is measured as the mean target
registration error (mTRE) over the L3 vertebra. Writes the registered pose as a transform file into OUT_DIR
(default: a new temporary folder). Run:

    python examples/register_a_simulated_xray.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

from carmnav.ct import roi
from carmnav.geometry import apply, from_euler
from carmnav.io import write_transform
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.registration import carm_view, mtre, perturb, prepared_volume, register, simulate_views

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="carmnav-reg-"))
out.mkdir(parents=True, exist_ok=True)

phantom = make_phantom(seed=0, config=PhantomConfig(spacing_mm=2.0))
l3 = roi(phantom.labels, "vertebrae_L3")

# The truth: the CT turned 90 deg about the tracker's z axis and lifted to the table (tracker_from_ct).
true_tracker_from_ct = from_euler("z", [np.pi / 2], [0.0, 0.0, 1000.0])
centre_tracker = apply(true_tracker_from_ct, l3.centre_ct)

# Two C-arm views of L3 (LAO 0 and LAO 90) set up in the CT frame, then placed in the tracker frame.
projectors = []
for lao_deg in (0.0, 90.0):
    view_ct = carm_view(l3.centre_ct, lao_deg=lao_deg, size_px=(128, 128), pixel_spacing_mm=(1.6, 1.6))
    projectors.append(view_ct.with_pose(true_tracker_from_ct @ view_ct.tracker_from_source))
# The X-rays hold the same line integrals as the DRRs the registration renders (plus noise and scatter): an
# optimistic test, with no model mismatch between simulation and registration.
xrays = simulate_views(phantom.volume, true_tracker_from_ct, projectors, seed=1)  # [(log image, projector), ...]

# The start: the truth perturbed by a rotation vector (rad) and a translation (mm) about the L3 centre.
initial = perturb(true_tracker_from_ct, np.r_[np.deg2rad([2.0, -3.0, 2.5]), 6.0, -4.0, 5.0], centre_tracker)
volume = prepared_volume(phantom.volume)  # prepare once, reuse across registrations
result = register(volume, xrays, initial, roi=l3)

# mTRE over the L3 voxels (CT frame, mm) before and after.
lab = phantom.labels
l3_ct = apply(lab.ct_from_voxel, np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))[::5].astype(float))
print(f"initial mTRE {mtre(initial, true_tracker_from_ct, l3_ct):.2f} mm")
print(f"registered mTRE {mtre(result.tracker_from_ct, true_tracker_from_ct, l3_ct):.3f} mm, "
      f"converged {result.converged} ({result.message}), {result.time_s:.1f} s")
path = out / "tracker_from_ct.json"
write_transform(path, result.tracker_from_ct, "ct", "tracker", converged=bool(result.converged))
print("written:", path)
