"""Write and read the JSON files of docs/conventions.md: a transform, a joint configuration, an IK target and an
X-ray with its geometry. Every file has ``"version": 1``; keys carry their units (mm, deg at the user's edge).

    python examples/json_files.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

from carmnav.geometry import Projector, apply, from_euler, invert
from carmnav.io import read_json, read_transform, read_xray, write_json, write_transform, write_xray
from carmnav.kinematics import load_device, read_ik_target, read_joints, write_joints

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="carmnav-json-"))
out.mkdir(parents=True, exist_ok=True)

# 1. A rigid transform a_from_b: p_a = a_from_b @ p_b. On disk {"from": "ct", "to": "tracker", "matrix": 4x4}.
tracker_from_ct = from_euler("xyz", [0.1, -0.2, 0.3], [10.0, 20.0, 900.0])
write_transform(out / "tracker_from_ct.json", tracker_from_ct, "ct", "tracker")
back = read_transform(out / "tracker_from_ct.json", expect_from="ct", expect_to="tracker")  # refuses other frames
assert np.allclose(back, tracker_from_ct)
p_ct = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
assert np.allclose(apply(invert(back), apply(back, p_ct)), p_ct)  # ct_from_tracker @ tracker_from_ct = I

# 2. A joint configuration (mm and deg in the keys; radians inside the code).
device = load_device("arcadis-varic")
q = device.home.copy()
q[6] = np.deg2rad(30.0)  # angular joint at 30 deg
write_joints(out / "q.json", q, device.name)
print("q.json joints:", read_json(out / "q.json")["joints"])
q_back, name = read_joints(out / "q.json")
assert name == device.name and np.allclose(q_back, q)

# 3. An IK target in the C-arm base frame: a 5-DoF beam target (add "roll_deg" for 6 DoF).
base_from_source = device.fk(q)
write_json(out / "target.json", {"frame": "base", "source_position_mm": base_from_source[:3, 3].tolist(),
                                 "beam_direction": base_from_source[:3, 2].tolist()})
target = read_ik_target(out / "target.json")
print("target:", np.round(target.source_position_mm, 1), "mm, beam", np.round(target.beam_direction, 3))

# 4. An X-ray with its geometry sidecar: the image file (.npy here) beside a JSON with tracker_from_source, the
#    SDD, the size (rows, cols), the pixel spacing (row, col) and the principal point (u, v).
projector = Projector(1000.0, (64, 80), (0.5, 0.5), tracker_from_source=from_euler("x", [np.pi / 2], [0, -600, 0]))
image = np.random.default_rng(0).random((64, 80)).astype(np.float32)
sidecar = write_xray(out / "xray.json", image, projector, values="line_integral")
xray = read_xray(sidecar)
assert np.allclose(xray.image, image) and np.allclose(xray.projector.tracker_from_source, projector.tracker_from_source)
print("xray.json:", {k: v for k, v in read_json(sidecar).items() if k != "tracker_from_source"})
print("written:", ", ".join(sorted(p.name for p in out.iterdir())))
