"""Time to allocate and fill a large float32 array: NumPy's default (transparent-huge-page advice) against
carmnav._memory.empty (an anonymous map without the advice), in the same run.

    python benchmarks/memory.py [--mb 560] [--repeats 3]

Prints a table (wall and system seconds per fill, median) and the kernel's THP settings, which decide whether the
advice costs anything: with ``defrag`` set to ``madvise`` each first touch of an advised region may compact memory.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

from carmnav._memory import empty, numpy_hugepages


def _fill(make) -> tuple[float, float]:
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    a = make()
    a[...] = 1.0
    t1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    del a
    return t1 - t0, r1.ru_stime - r0.ru_stime


def _thp(name: str) -> str:
    p = Path("/sys/kernel/mm/transparent_hugepage") / name
    return p.read_text().strip() if p.exists() else "n/a"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mb", type=float, default=560.0, help="array size, MB (560: a 512x512x532 float32 CT)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    n = int(args.mb * 1e6 / 4)
    print(f"THP enabled: {_thp('enabled')}; defrag: {_thp('defrag')}; load average {os.getloadavg()[0]:.2f}")
    previous = numpy_hugepages(True)
    rows = {"np.empty (NumPy's huge-page advice on)": [], "carmnav._memory.empty (no advice)": [],
            "np.empty (advice off: numpy_hugepages(False))": []}
    for _ in range(args.repeats):  # interleaved, so that a change of load hits every row alike
        numpy_hugepages(True)
        rows["np.empty (NumPy's huge-page advice on)"].append(_fill(lambda: np.empty(n, np.float32)))
        rows["carmnav._memory.empty (no advice)"].append(_fill(lambda: empty(n, np.float32)))
        numpy_hugepages(False)
        rows["np.empty (advice off: numpy_hugepages(False))"].append(_fill(lambda: np.empty(n, np.float32)))
    numpy_hugepages(previous)
    print(f"| allocation of {args.mb:.0f} MB, filled once | wall (s) | system (s) |")
    print("| --- | --- | --- |")
    for name, runs in rows.items():
        w, s = np.median(np.array(runs), axis=0)
        print(f"| {name} | {w:.3f} | {s:.3f} |")


if __name__ == "__main__":
    main()
