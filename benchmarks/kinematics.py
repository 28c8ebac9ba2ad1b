"""Kinematics benchmark: carmnav against Pinocchio (FK, Jacobian) and roboticstoolbox-python (ik_LM with joint
limits) on the same chain, built from the device profile. See benchmarks/README_kinematics.md.

Run from the project venv, pointing at the peers' venv (its site-packages are appended to sys.path):
    python benchmarks/kinematics.py --peers /work/peers-kin [--device arcadis-varic] [--n 1000]
The workspace table of README_kinematics.md and docs/kinematics.md alone (no peers, about two seconds):
    python benchmarks/kinematics.py --workspace

Targets: FK of n seeded random configurations inside the limits (so every target is reachable). Success =
source within 0.01 mm, beam within 0.001 rad, and q inside the limits. Times are medians per call after one
warm-up call (numba JIT and caches excluded; the first call is reported separately).
"""

from __future__ import annotations

import argparse
import glob
import os
import platform
import site
import sys
import time

import numpy as np

from carmnav.kinematics import LIMIT_TOL, REACH_TOL_MM, REACH_TOL_RAD, ik_beam, load_device, random_configuration
from carmnav.kinematics import _kernels as K

TOL_MM, TOL_RAD = 0.01, 0.001


def _median_time(fn, args_list, repeat=1):
    ts = []
    for args in args_list:
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn(*args)
        ts.append((time.perf_counter() - t0) / repeat)
    return float(np.median(ts))


def _ok(dev, q, p, b):
    if q is None or not np.all(np.isfinite(q)) or not dev.within_limits(q, tol=LIMIT_TOL):
        return False
    t = dev.fk(q)
    ang = np.arctan2(np.linalg.norm(np.cross(t[:3, 2], b)), t[:3, 2] @ b)
    return np.linalg.norm(t[:3, 3] - p) <= TOL_MM and ang <= TOL_RAD


def pin_model(dev):
    import pinocchio as pin

    a1, a2, a3, a4, cx, cy, cz = dev.params[:7]
    m = pin.Model()
    joints = [(pin.JointModelPX(), (0, 0, 0)), (pin.JointModelPY(), (0, 0, 0)), (pin.JointModelRZ(), (0, 0, 0)),
              (pin.JointModelPZ(), (cx, cy, cz)), (pin.JointModelRZ(), (0, 0, 0)), (pin.JointModelPX(), (0, 0, 0)),
              (pin.JointModelRX(), (a1, 0, 0)), (pin.JointModelRY(), (0, 0, a2))]
    parent = 0
    for i, (jm, t) in enumerate(joints):
        parent = m.addJoint(parent, jm, pin.SE3(np.eye(3), np.array(t, dtype=float)), f"j{i}")
    fid = m.addFrame(pin.Frame("source", parent, 0, pin.SE3(np.eye(3), np.array([a3, 0, -a4])), pin.FrameType.OP_FRAME))
    return pin, m, m.createData(), fid


SCALE = np.array([1e-3, 1e-3, 1.0, 1e-3, 1.0, 1e-3, 1.0, 1.0])  # rtb in metres: ik_LM's damping mixes units


def rtb_ets(dev, fixed_base=None):
    """The same chain as an rtb ETS, lengths in metres (prismatic joints in m)."""
    import roboticstoolbox as rtb

    a1, a2, a3, a4, cx, cy, cz = dev.params[:7] * 1e-3
    lo, hi = dev.lower * SCALE, dev.upper * SCALE
    if fixed_base is None:
        base = [rtb.ET.tx(qlim=[lo[0], hi[0]]), rtb.ET.ty(qlim=[lo[1], hi[1]]), rtb.ET.Rz(qlim=[lo[2], hi[2]])]
    else:
        base = [rtb.ET.tx(fixed_base[0] * 1e-3), rtb.ET.ty(fixed_base[1] * 1e-3), rtb.ET.Rz(fixed_base[2])]
    arm = [rtb.ET.tx(cx), rtb.ET.ty(cy), rtb.ET.tz(cz), rtb.ET.tz(qlim=[lo[3], hi[3]]),
           rtb.ET.Rz(qlim=[lo[4], hi[4]]), rtb.ET.tx(qlim=[lo[5], hi[5]]), rtb.ET.tx(a1),
           rtb.ET.Rx(qlim=[lo[6], hi[6]]), rtb.ET.tz(a2), rtb.ET.Ry(qlim=[lo[7], hi[7]]), rtb.ET.tx(a3),
           rtb.ET.tz(-a4)]
    ets = rtb.ETS(base + arm)
    return ets


WORKSPACE_DEVICES = ("arcadis-varic", "generic-isocentric")


def workspace_table(devices=WORKSPACE_DEVICES, n: int = 500, seed: int = 0) -> str:
    """The workspace table of README_kinematics.md (markdown): per device, the beam targets reached inside the
    limits with the base fixed at home and with it moving (:func:`carmnav.kinematics.workspace_ratio`)."""
    from carmnav.kinematics import workspace_ratio

    rows = []
    for name in devices:
        dev = load_device(name)
        rep = workspace_ratio(dev, n=n, rng=seed)
        sw, hz = np.degrees(dev.upper[4]), dev.upper[5] - dev.lower[5]
        rows.append(f"| {name} (swivel +-{sw:g} deg, horizontal {hz:g} mm) | {rep.reached_5dof} / {rep.n} | "
                    f"{rep.reached_8dof} / {rep.n} | {rep.ratio:.1f} |")
    box = " x ".join(f"{2 * h:g}" for h in rep.table_half_size_mm)
    head = (f"Workspace (`carmnav.kinematics.workspace_ratio`, {n} beam targets around the table, seed {seed}: point "
            f"of interest uniform in a {box} mm box around the home isocentre, beam within "
            f"{np.degrees(rep.cone_half_angle_rad):g} deg of vertical):")
    cols = "| device | reached, base fixed at home (5 DoF) | reached, base moving (8 DoF) | ratio |"
    return "\n".join([head, "", cols, "| --- | --- | --- | --- |", *rows])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--peers", default="/work/peers-kin", help="venv holding pin and roboticstoolbox-python")
    ap.add_argument("--device", default="arcadis-varic")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workspace", action="store_true", help="print only the workspace table (n = 500) and stop")
    args = ap.parse_args()
    if args.workspace:
        print(workspace_table(seed=args.seed))
        return
    for sp in glob.glob(os.path.join(args.peers, "lib", "python3*", "site-packages")):
        site.addsitedir(sp)
    dev = load_device(args.device)
    n = args.n
    rng = np.random.default_rng(args.seed)
    qs = random_configuration(dev, rng, n=n)
    poses = dev.fk(qs)
    rows = []
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, device {dev.name}, n = {n}")

    # --- FK and Jacobian --------------------------------------------------------------------------------
    t0 = time.perf_counter()
    dev.fk(qs[0])
    first = time.perf_counter() - t0
    fk_ours = _median_time(dev.fk, [(q,) for q in qs], repeat=20)
    jac_ours = _median_time(dev.jacobian, [(q,) for q in qs], repeat=20)
    ws = dev.workspace()
    fk_ws = _median_time(ws.fk, [(q,) for q in qs], repeat=20)
    jac_ws = _median_time(ws.jacobian, [(q,) for q in qs], repeat=20)
    big = random_configuration(dev, 1, n=100_000)
    dev.fk(big[:10])
    t0 = time.perf_counter()
    dev.fk(big)
    batch = time.perf_counter() - t0
    rows.append(("FK single (Device.fk)", fk_ours, None, f"first call {first * 1e3:.1f} ms"))
    rows.append(("FK single (Workspace.fk, no alloc)", fk_ws, None, ""))
    rows.append(("Jacobian single (Device.jacobian)", jac_ours, None, ""))
    rows.append(("Jacobian single (Workspace.jacobian, no alloc)", jac_ws, None, ""))
    rows.append(("FK batch 1e5", batch, None, "whole batch"))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    try:
        pin, m, d, fid = pin_model(dev)

        def pin_fk(q):
            pin.forwardKinematics(m, d, q)
            pin.updateFramePlacement(m, d, fid)
            return d.oMf[fid]

        def pin_jac(q):
            return pin.computeFrameJacobian(m, d, q, fid, pin.LOCAL_WORLD_ALIGNED)

        err_fk = max(np.abs(pin_fk(q).homogeneous - dev.fk(q)).max() for q in qs[:200])
        err_j = max(np.abs(pin_jac(q) - dev.jacobian(q)).max() for q in qs[:200])
        fk_pin = _median_time(pin_fk, [(q,) for q in qs], repeat=20)
        jac_pin = _median_time(pin_jac, [(q,) for q in qs], repeat=20)
        rows[0] = rows[0][:2] + (fk_pin, rows[0][3] + f"; max |diff| vs pin {err_fk:.1e} mm")
        rows[2] = rows[2][:2] + (jac_pin, f"max |diff| vs pin {err_j:.1e}")
        bq = big[:100_000]
        t0 = time.perf_counter()
        for q in bq:
            pin_fk(q)
        rows[4] = rows[4][:2] + (time.perf_counter() - t0, "whole batch (pin: loop)")
    except ImportError as e:
        print(f"# pinocchio not available ({e})")

    # --- 5-DoF closed form (base fixed at each target's own base) ------------------------------------------
    ok5 = okw = 0
    ts5, tk5, tw5 = [], [], []
    ws = dev.workspace()
    for q, t in zip(qs, poses, strict=True):
        p, b = t[:3, 3].copy(), t[:3, 2].copy()
        cur = dev.home.copy()
        cur[:3] = q[:3]
        t0 = time.perf_counter()
        r = ik_beam(dev, p, b, base="fixed", current=cur)
        ts5.append(time.perf_counter() - t0)
        ok5 += _ok(dev, r.q, p, b)
        qb = cur[:3].copy()
        t0 = time.perf_counter()
        for _ in range(5):
            K.beam_ik_fixed(p, b, qb, dev.params, dev.lower, dev.upper, 0.0, REACH_TOL_MM, REACH_TOL_RAD)
        tk5.append((time.perf_counter() - t0) / 5)
        t0 = time.perf_counter()
        for _ in range(5):
            qw = ws.ik_beam_fixed(p, b, cur)
        tw5.append((time.perf_counter() - t0) / 5)
        okw += qw is not None and _ok(dev, qw, p, b)
    res = {"5dof_api": (np.median(ts5), ok5 / n), "5dof_kernel": (np.median(tk5), None),
           "5dof_ws": (np.median(tw5), okw / n)}

    # --- 8-DoF -------------------------------------------------------------------------------------------
    ok8 = 0
    ts8 = []
    okc = 0
    tsc = []
    for i, t in enumerate(poses):
        p, b = t[:3, 3].copy(), t[:3, 2].copy()
        t0 = time.perf_counter()
        r = ik_beam(dev, p, b, base="mobile", current=dev.home)
        ts8.append(time.perf_counter() - t0)
        ok8 += _ok(dev, r.q, p, b)
        if i < 200:
            t0 = time.perf_counter()
            r = ik_beam(dev, p, b, base="mobile", current=dev.home, method="clik")
            tsc.append(time.perf_counter() - t0)
            okc += _ok(dev, r.q, p, b)
    res["8dof"] = (np.median(ts8), ok8 / n)
    res["8dof_clik"] = (np.median(tsc), okc / min(n, 200))

    # --- roboticstoolbox ik_LM -----------------------------------------------------------------------------
    peer = {}
    try:
        import roboticstoolbox  # noqa: F401

        for key, nj in (("5dof", 5), ("8dof", 8)):
            ok = 0
            ts = []
            for q, t in zip(qs, poses, strict=True):
                if nj == 5:
                    ets = rtb_ets(dev, fixed_base=q[:3])
                    q0 = dev.home[3:] * SCALE[3:]
                else:
                    ets = rtb_ets(dev) if "_ets8" not in peer else peer["_ets8"]
                    peer["_ets8"] = ets
                    q0 = dev.home * SCALE
                tm = np.array(t)
                tm[:3, 3] *= 1e-3
                t0 = time.perf_counter()
                sol = ets.ik_LM(tm, q0=np.array(q0), ilimit=30, slimit=100, tol=1e-14, joint_limits=1)
                ts.append(time.perf_counter() - t0)
                qsol = np.concatenate([q[:3], sol.q / SCALE[3:]]) if nj == 5 else sol.q / SCALE
                ok += bool(sol.success) and _ok(dev, qsol, t[:3, 3], t[:3, 2])
            peer[key] = (np.median(ts), ok / n)
    except ImportError as e:
        print(f"# roboticstoolbox not available ({e})")

    print(f"# load average at the end: {os.getloadavg()[0]:.1f} (started at {load:.1f})")
    print("\n| operation | carmnav | peer | notes |")
    print("| --- | --- | --- | --- |")
    for name, ours, theirs, note in rows:
        unit = (1e6, "us") if ours < 1e-2 else (1e3, "ms")
        th = "" if theirs is None else f"{theirs * unit[0]:.2f} {unit[1]} (pin)"
        print(f"| {name} | {ours * unit[0]:.2f} {unit[1]} | {th} | {note} |")
    for key, label in (("5dof", "IK 5-DoF base fixed"), ("8dof", "IK 8-DoF base mobile")):
        ours_t, ours_s = res[key] if key == "8dof" else res["5dof_api"]
        pr = peer.get(key)
        th = "" if pr is None else f"{pr[0] * 1e3:.3f} ms, {pr[1] * 100:.1f}% (rtb ik_LM)"
        print(f"| {label} | {ours_t * 1e3:.3f} ms, {ours_s * 100:.1f}% | {th} | success: 0.01 mm, 0.001 rad, "
              "in limits |")
    print(f"| IK 5-DoF kernel only (all branches) | {res['5dof_kernel'][0] * 1e6:.2f} us | | beam_ik_fixed |")
    print(f"| IK 5-DoF Workspace.ik_beam_fixed (best branch, no alloc) | {res['5dof_ws'][0] * 1e6:.2f} us, "
          f"{res['5dof_ws'][1] * 100:.1f}% | | one compiled call |")
    print(f"| IK 8-DoF CLIK (seeded by default) | {res['8dof_clik'][0] * 1e3:.3f} ms, "
          f"{res['8dof_clik'][1] * 100:.1f}% | | first 200 targets |")
    print()
    print(workspace_table(seed=args.seed))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
