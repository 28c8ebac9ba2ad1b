"""Planning benchmark: time per plan for the default method and the paper's Algorithm 1 on seeded random scenes.

Scenes: an AP view of the phantom's L3 in the demo room (patient prone on the table, Arcadis Varic model with its
base at the demo pose), one hand (a 40 mm sphere) or a hand plus forearm at random positions above the back, the
skin surface and the table as obstacles. Prints median and 90th-percentile times, how often each method found a
plan, and the mean cost where both did (lower is better).

    python benchmarks/planning.py [--scenes 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from carmnav.ct import roi
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.kinematics import load_device
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.planning import Hand, PlanningError, Table, plan_view, request_for_roi, surface_from_mesh

    ph = make_phantom(0, PhantomConfig(spacing_mm=2.0))
    room = default_room(ph)
    dev = load_device("arcadis-varic")
    pts, nrm = surface_from_mesh(ph.skin_mesh(), room.tracker_from_ct)
    c = room.tracker_from_ct[:3, :3] @ roi(ph.labels, "vertebrae_L3").centre_ct + room.tracker_from_ct[:3, 3]
    rng = np.random.default_rng(args.seed)
    rows = {(m, kind): [] for m in ("optimal", "paper") for kind in ("one hand", "hand + forearm")}
    costs = {k: [] for k in rows}
    found = {k: 0 for k in rows}
    for kind in ("one hand", "hand + forearm"):
        for _ in range(args.scenes):
            r = rng.uniform(60, 160)
            a = rng.uniform(0, 2 * np.pi)
            p0 = c + [r * np.cos(a), r * np.sin(a), rng.uniform(110, 220)]
            hand = Hand(p0, radius_mm=40) if kind == "one hand" else Hand(p0, p0 + 250 * np.r_[
                np.cos(a), np.sin(a), 0.4] / np.linalg.norm([1, 0.4]), radius_mm=40)
            req = request_for_roi(ph.labels, "vertebrae_L3", room.tracker_from_ct, dev.projector(np.eye(4)),
                                  view="ap", hands=[hand], surface_points_mm=pts, surface_normals=nrm,
                                  table=Table(room.table_min_mm, room.table_max_mm), near_mm=300, far_mm=450,
                                  device=dev, tracker_from_base=demo_base_pose(), current_q=dev.home)
            res = {}
            for m in ("optimal", "paper"):
                t0 = time.perf_counter()
                try:
                    res[m] = plan_view(req, method=m).cost["total"]
                    found[(m, kind)] += 1
                except PlanningError:
                    res[m] = None
                rows[(m, kind)].append(time.perf_counter() - t0)
            if res["optimal"] is not None and res["paper"] is not None:
                for m in res:
                    costs[(m, kind)].append(res[m])
    cpu = platform.processor() or platform.machine()
    print(f"planning benchmark, {args.scenes} scenes per kind, seed {args.seed}; {cpu}, {os.cpu_count()} cores")
    print(f"{'method':10s} {'scene':16s} {'median ms':>10s} {'p90 ms':>8s} {'found':>7s} "
          f"{'mean cost (both found)':>24s}")
    for (m, kind), ts in rows.items():
        ts = np.array(ts[1:] if len(ts) > 1 else ts) * 1000  # the first call includes JIT compilation
        mean_cost = np.mean(costs[(m, kind)]) if costs[(m, kind)] else float("nan")
        print(f"{m:10s} {kind:16s} {np.median(ts):10.1f} {np.percentile(ts, 90):8.1f} "
              f"{found[(m, kind)]:4d}/{args.scenes:<3d} {mean_cost:24.4f}")


if __name__ == "__main__":
    main()
