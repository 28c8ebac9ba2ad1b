"""Plan the AP view of the L3 vertebra with the surgeon's hand near the beam, and write plan.json.

The phantom lies prone on a table (tracker frame: mm, +z up; head towards +x); the Arcadis Varic model stands
beside the table. The planner finds the X-ray source pose that images L3 along its anatomical AP axis, head at the
top of the image, with the hand at least 20 mm outside the X-ray cone and the housings clear of skin and table,
then the joints that reach it (fixed base and mobile base). Writes into OUT_DIR (default: a temporary folder).

    python examples/plan_a_view.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

from carmnav.ct import roi
from carmnav.geometry import apply, from_euler, make_transform
from carmnav.io import read_json
from carmnav.kinematics import load_device
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.planning import Hand, Table, plan_view, request_for_roi, surface_from_mesh, write_plan

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="carmnav-plan-"))
out.mkdir(parents=True, exist_ok=True)

phantom = make_phantom(seed=0, config=PhantomConfig(spacing_mm=2.0))

# The room: the table top at z = 900 mm; the patient prone, so CT posterior (-y) points up (+z), CT superior (+z)
# along tracker +x and the patient's right (CT +x) towards tracker -y. Columns: where CT x, y, z point.
ct_axes_in_tracker = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
table_top_z = 900.0
tracker_from_ct = make_transform(ct_axes_in_tracker, [0.0, 0.0, table_top_z + phantom.config.body_size_mm[1] / 2])
table = Table(np.array([-1000.0, -250.0, table_top_z - 30.0]), np.array([1000.0, 250.0, table_top_z]))

# The C-arm: its base frame on the floor 1611 mm from the table axis, turned to reach across the table.
device = load_device("arcadis-varic")
tracker_from_base = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])

# The surgeon's hand and forearm (a capsule of radius 40 mm) above the patient's back, near L3.
l3_tracker = apply(tracker_from_ct, roi(phantom.labels, "vertebrae_L3").centre_ct)
hand = Hand(l3_tracker + [40.0, 90.0, 135.0], l3_tracker + [200.0, 300.0, 215.0], radius_mm=40.0, name="right hand")

# The skin surface keeps the housings off the patient.
points, normals = surface_from_mesh(phantom.skin_mesh(), tracker_from_ct)
request = request_for_roi(phantom.labels, "vertebrae_L3", tracker_from_ct, device.projector(np.eye(4)), view="ap",
                          image_up="superior", hands=[hand], surface_points_mm=points, surface_normals=normals,
                          table=table, near_mm=300.0, far_mm=450.0, device=device, tracker_from_base=tracker_from_base,
                          current_q=device.home)
# The Arcadis Varic images through a round image intensifier: a circular X-ray cone.
plan = plan_view(request, method="optimal", cone="circular")
print(f"mode {plan.mode}: source {plan.distance_mm:.1f} mm from L3, beam tilted {np.degrees(plan.tilt_rad):.2f} deg "
      "from the AP axis")
print("clearances (mm):", {k: round(v, 1) for k, v in plan.clearances_mm.items()})
print("mobile base reachable:", plan.joints_mobile_base["reachable"])

path = out / "plan.json"
write_plan(path, plan)
saved = read_json(path)
print("written:", path, "- source pose (deg, mm):", {k: round(v, 2) for k, v in saved["source_pose"].items()})
