"""Cheap case functions for the harness tests (importable by the worker processes)."""

import numpy as np


def monte_carlo_case(*, seed: int, n: int = 2000, fail: bool = False) -> dict:
    """A seeded Monte Carlo estimate of pi and the mean of a normal sample; raises when ``fail``."""
    if fail:
        raise ValueError(f"case with seed {seed} fails on purpose")
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.0, 1.0, (n, 2))
    return {"pi": float(4.0 * np.mean(np.sum(xy**2, axis=1) <= 1.0)),
            "mean": float(rng.standard_normal(n).mean())}


def marker_case(*, seed: int, folder: str) -> dict:
    """Writes one marker file per call (to count how often a case ran), returns the seed squared."""
    from pathlib import Path

    p = Path(folder) / f"ran-{seed}-{np.random.default_rng().integers(1 << 62)}"
    p.write_text("x")
    return {"square": seed * seed}


def numpy_case(*, seed: int) -> dict:
    """Returns NumPy scalars, an array and a NaN (stored as plain JSON: numbers, a list, null)."""
    rng = np.random.default_rng(seed)
    return {"x": rng.standard_normal(), "v": rng.integers(0, 9, 3), "n": np.int64(seed), "bad": np.nan}


def sleepy_case(*, seed: int, sleep_s: float = 0.0) -> dict:
    """Sleeps ``sleep_s`` seconds (a hung case when long), then returns the seed."""
    import time

    time.sleep(sleep_s)
    return {"seed": seed}


def dying_case(*, seed: int, die: bool = False) -> dict:
    """Ends its worker process at once when ``die`` (as a segfault or the OOM killer would), else returns the seed."""
    import os

    if die:
        os._exit(3)
    return {"seed": seed}
