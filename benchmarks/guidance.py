"""Benchmark of one guidance update (fit the cart and source bodies, read the joints by IK, retarget, compute the
moves): ``python benchmarks/guidance.py [N] [--fine]``. The goal of issue 12 is < 5 ms. ``--fine``: the guide
has the fine-alignment phase (``FineAlignment(frames=102)``, the experiment's window), so the updates near the
target average the still frames; the count of updates in each phase is printed.

The first update (JIT compilation or numba cache load of the IK kernels) is timed apart; then N updates on N
different simulated frames (0.25 mm marker noise, the C-arm moving along a path through the workspace): median,
99th percentile and maximum of the wall time (time.perf_counter) and of the thread's CPU time (time.thread_time,
which a busy shared machine does not inflate) around ``Guide.update``; the 1-minute load average is printed.
"""

from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np


def main(n: int = 2000, fine: bool = False) -> dict:
    from carmnav.geometry import from_euler
    from carmnav.guidance import FineAlignment, GuidanceTarget, Guide
    from carmnav.kinematics import load_device
    from carmnav.tracking import SimulatedTracker

    device = load_device("arcadis-varic")
    t_base = from_euler("z", [np.pi / 2], [0.0, -1611.0, 0.0])
    q_target = device.home + np.array([250.0, -180.0, 0.15, 60.0, 0.08, 40.0, 0.25, 0.35])
    target = GuidanceTarget(q_target, "mobile", t_base, t_base @ device.fk(q_target), device.name, True)
    sim = SimulatedTracker(device, t_base, device.home, noise_mm=0.25, latency_s=0.0, seed=0)
    rng = np.random.default_rng(0)
    frames = []
    for k in range(n + 1):  # a path from home to the target, then small wandering around it
        s = min(1.0, k / (0.5 * n))
        wander = rng.normal(0, 0.3, 8) * [1, 1, 0.002, 1, 0.002, 1, 0.002, 0.002]
        q = device.home + s * (q_target - device.home) + wander
        sim.set_joints(np.clip(q, device.lower, device.upper), k / sim.rate_hz)
        frames.append(sim.frame(k))
    guide = Guide(target, device, fine=FineAlignment(frames=102) if fine else None)
    t0 = time.perf_counter()
    guide.update(frames[0], frames[0].timestamp_s)
    first = time.perf_counter() - t0
    times, cpu, phases = [], [], {}
    for f in frames[1:]:
        c0 = time.thread_time()
        t0 = time.perf_counter()
        st = guide.update(f, f.timestamp_s)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        phases[st.phase] = phases.get(st.phase, 0) + 1
    ms, cpu_ms = 1000.0 * np.array(times), 1000.0 * np.array(cpu)
    out = {"updates": n, "first_ms": 1000.0 * first, "median_ms": float(np.median(ms)),
           "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
           "cpu_median_ms": float(np.median(cpu_ms)), "cpu_p99_ms": float(np.percentile(cpu_ms, 99)),
           "load_average": os.getloadavg()[0], "phases": phases,
           "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
                      f"{platform.python_version()}"}
    return out


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--fine"]
    r = main(int(args[0]) if args else 2000, fine="--fine" in sys.argv[1:])
    print(f"guidance update over {r['updates']} frames: wall median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
          f"max {r['max_ms']:.3f} ms; CPU median {r['cpu_median_ms']:.3f} ms, p99 {r['cpu_p99_ms']:.3f} ms (first "
          f"call {r['first_ms']:.1f} ms, JIT or cache load); {r['machine']}, load average {r['load_average']:.1f}; "
          f"updates per phase {r['phases']}")
