"""Planning benchmark: time per plan for the default method and the paper's Algorithm 1 on seeded random scenes.

Scenes: an AP view of the phantom's L3 in the demo room (patient prone on the table, Arcadis Varic model with its
base at the demo pose), one hand (a 40 mm sphere) or a hand plus forearm at random positions above the back, the
skin surface and the table as obstacles. Every timed plan gets a request of its own, built fresh (so no method
runs with anything another call computed), and one untimed warm-up plan first compiles the kinematics kernels
(its time is printed apart). Prints median and 90th-percentile times, how often each method found a plan, the
scenes where the paper's method found one and the default did not, and the mean cost where both did (lower is
better).

    python benchmarks/planning.py [--scenes 100] [--repeats 1] [--seed 0]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import numpy as np

METHODS = ("optimal", "paper")
KINDS = ("one hand", "hand + forearm")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=1, help="timed plans per scene and method (fresh request each)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from carmnav.ct import roi
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.geometry import apply
    from carmnav.kinematics import load_device
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.planning import Hand, PlanningError, Table, plan_view, request_for_roi, surface_from_mesh

    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    room = default_room(ph)
    dev = load_device("arcadis-varic")
    pts, nrm = surface_from_mesh(ph.skin_mesh(), room.tracker_from_ct)
    c = apply(room.tracker_from_ct, roi(ph.labels, "vertebrae_L3").centre_ct)

    def fresh_request(hand):
        return request_for_roi(ph.labels, "vertebrae_L3", room.tracker_from_ct, dev.projector(np.eye(4)),
                               view="ap", hands=[hand], surface_points_mm=pts, surface_normals=nrm,
                               table=Table(room.table_min_mm, room.table_max_mm), near_mm=300, far_mm=450,
                               device=dev, tracker_from_base=demo_base_pose(), current_q=dev.home)

    t0 = time.perf_counter()
    plan_view(fresh_request(Hand(c + [300.0, 300.0, 200.0], radius_mm=40)))  # warm-up: JIT compilation
    first_ms = (time.perf_counter() - t0) * 1000

    rng = np.random.default_rng(args.seed)
    times = {(m, k): [] for m in METHODS for k in KINDS}
    costs = {key: [] for key in times}
    found = {key: 0 for key in times}
    paper_only = {k: 0 for k in KINDS}
    for kind in KINDS:
        for _ in range(args.scenes):
            r = rng.uniform(60, 160)
            a = rng.uniform(0, 2 * np.pi)
            p0 = c + [r * np.cos(a), r * np.sin(a), rng.uniform(110, 220)]
            hand = Hand(p0, radius_mm=40) if kind == "one hand" else Hand(p0, p0 + 250 * np.r_[
                np.cos(a), np.sin(a), 0.4] / np.linalg.norm([1, 0.4]), radius_mm=40)
            res = {}
            for m in METHODS:
                for rep in range(args.repeats):
                    req = fresh_request(hand)
                    t0 = time.perf_counter()
                    try:
                        cost = plan_view(req, method=m).cost["total"]
                    except PlanningError:
                        cost = None
                    times[(m, kind)].append(time.perf_counter() - t0)
                    if rep == 0:
                        res[m] = cost
                found[(m, kind)] += res[m] is not None
            if res["optimal"] is not None and res["paper"] is not None:
                for m in res:
                    costs[(m, kind)].append(res[m])
            paper_only[kind] += res["paper"] is not None and res["optimal"] is None
    cpu = platform.processor() or platform.machine()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(f"planning benchmark, {when}: {args.scenes} scenes per kind, {args.repeats} timed plan(s) per scene and "
          f"method, seed {args.seed}; {cpu}, {os.cpu_count()} cores, load average {load:.1f}")
    print(f"first plan (warm-up, includes JIT compilation): {first_ms:.0f} ms")
    print(f"| {'method':8s} | {'scene':14s} | {'median ms':>9s} | {'p90 ms':>6s} | {'found':>7s} | "
          f"{'mean cost where both found':>26s} |")
    print("| --- | --- | --- | --- | --- | --- |")
    for (m, kind), ts in times.items():
        ts = np.array(ts) * 1000
        mean_cost = np.mean(costs[(m, kind)]) if costs[(m, kind)] else float("nan")
        print(f"| {m:8s} | {kind:14s} | {np.median(ts):9.1f} | {np.percentile(ts, 90):6.1f} | "
              f"{found[(m, kind)]:3d}/{args.scenes:<3d} | {mean_cost:26.3f} |")
    for kind in KINDS:
        print(f"{kind}: scenes where the paper's method found a plan and the default did not: {paper_only[kind]}")


if __name__ == "__main__":
    main()
