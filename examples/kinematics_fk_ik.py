"""Forward and inverse kinematics of the mobile C-arm (8 joints; mm and rad inside the code).

FK gives the source pose in the base frame (frame 0 on the floor); IK takes a beam target (a source position and
a beam direction, 5 DoF) back to joints, first with the base fixed (closed form, every branch), then with the base
free to move (8 DoF: base x, y, yaw first). Writes the joint files into OUT_DIR (default: a temporary folder).

    python examples/kinematics_fk_ik.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

from carmnav.kinematics import IS_ANGLE, JOINT_NAMES, ik_beam, load_device, read_joints, write_joints

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="carmnav-kin-"))
out.mkdir(parents=True, exist_ok=True)

device = load_device("arcadis-varic")  # a frozen profile: link lengths, limits, imager
print(device.name, "joints:", ", ".join(JOINT_NAMES))

# FK: an angulated, orbited pose inside the limits (lift and horizontal in mm, angles in rad).
q = device.home.copy()
q[3], q[5], q[6], q[7] = 200.0, 80.0, np.deg2rad(20.0), np.deg2rad(-15.0)
base_from_source = device.fk(q)
source_mm, beam = base_from_source[:3, 3], base_from_source[:3, 2]  # source frame: +z along the central beam
print("source at", np.round(source_mm, 1), "mm, beam", np.round(beam, 3))

# IK with the base fixed: every closed-form branch; the one FK came from is among them.
fixed = ik_beam(device, source_mm, beam, base="fixed", current=q)
print(f"fixed base: {len(fixed.solutions)} branches, reachable {fixed.reachable}, "
      f"residual {fixed.residual_mm:.1e} mm / {fixed.residual_rad:.1e} rad")
assert np.allclose(device.fk(fixed.q)[:3, 3], source_mm, atol=1e-6)

# IK with a moving base, to a target 300 mm further along the base x axis than the arm can travel.
target_mm = source_mm + [300.0, 0.0, 0.0]
mobile = ik_beam(device, target_mm, beam, base="mobile", current=q)
print(f"mobile base: reachable {mobile.reachable}, residual {mobile.residual_mm:.1e} mm")
for move in mobile.moves:  # base joints first, then the arm joints in chain order
    angle = IS_ANGLE[JOINT_NAMES.index(move.joint)]
    delta, unit = (np.degrees(move.delta), "deg") if angle else (move.delta, "mm")  # degrees only for the user
    print(f"  move {move.joint} by {delta:+.2f} {unit}")

# The joint configurations as files (degrees and mm in the keys), read back.
write_joints(out / "q_fk.json", q, device.name)
write_joints(out / "q_mobile.json", mobile.q, device.name)
q_back, name = read_joints(out / "q_mobile.json")
assert name == device.name and np.allclose(q_back, mobile.q)
print("written:", out / "q_fk.json", out / "q_mobile.json")
