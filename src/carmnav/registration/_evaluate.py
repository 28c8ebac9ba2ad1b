"""``evaluate``: registration accuracy from seeded random starts (mTRE, success rate, capture range, time)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import apply
from carmnav.registration._pose import perturb

__all__ = ["Evaluation", "evaluate", "mtre", "random_offsets"]


def mtre(tracker_from_ct_a: np.ndarray, tracker_from_ct_b: np.ndarray, p_ct: np.ndarray) -> float:
    """Mean target registration error (mm): mean distance between the target points p_ct (N, 3) mapped by the two
    poses into the tracker frame."""
    p = np.asarray(p_ct, dtype=float)
    a = apply(tracker_from_ct_a, p)
    b = apply(tracker_from_ct_b, p)
    return float(np.linalg.norm(a - b, axis=1).mean())


def _ball(rng, n: int, radius: float) -> np.ndarray:
    """(n, 3) vectors with uniformly random direction and length uniform in [0, radius]."""
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(0.0, radius, n)[:, None]


def random_offsets(n: int, max_translation_mm: float, max_rotation_deg: float, seed: int = 0) -> np.ndarray:
    """(n, 6) seeded offsets [rotvec rad, translation mm]: rotation angle uniform in [0, max_rotation_deg] about a
    random axis, translation length uniform in [0, max_translation_mm] in a random direction (applied about the
    target centre, in the tracker frame)."""
    rng = np.random.default_rng(seed)
    return np.c_[_ball(rng, n, np.deg2rad(max_rotation_deg)), _ball(rng, n, max_translation_mm)]


@dataclass(eq=False)
class Evaluation:
    """Per-case arrays (n,) and summaries. success : mTRE < ``success_mm``."""

    initial_mtre_mm: np.ndarray
    final_mtre_mm: np.ndarray
    time_s: np.ndarray
    converged: np.ndarray
    success_mm: float
    offsets: np.ndarray
    results: list = field(default_factory=list, repr=False)

    @property
    def success(self) -> np.ndarray:
        return self.final_mtre_mm < self.success_mm

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())

    def capture_range(self, bin_edges_mm=None) -> list[dict]:
        """Success rate against initial mTRE: one dict per bin (lo_mm, hi_mm, n, success_rate)."""
        if bin_edges_mm is None:
            top = max(float(self.initial_mtre_mm.max()), 1.0)
            bin_edges_mm = np.linspace(0.0, np.ceil(top / 5) * 5, 6)
        out = []
        for lo, hi in zip(bin_edges_mm[:-1], bin_edges_mm[1:], strict=True):
            sel = (self.initial_mtre_mm >= lo) & (self.initial_mtre_mm < hi)
            out.append({"lo_mm": float(lo), "hi_mm": float(hi), "n": int(sel.sum()),
                        "success_rate": float(self.success[sel].mean()) if sel.any() else None})
        return out

    def summary(self) -> dict:
        conv = self.converged
        return {
            "n": int(len(self.final_mtre_mm)),
            "success_rate": self.success_rate,
            "median_mtre_mm": float(np.median(self.final_mtre_mm)),
            "mean_mtre_mm": float(np.mean(self.final_mtre_mm)),
            "p90_mtre_mm": float(np.percentile(self.final_mtre_mm, 90)),
            "median_initial_mtre_mm": float(np.median(self.initial_mtre_mm)),
            "median_time_s": float(np.median(self.time_s)),
            "converged_rate": float(conv.mean()),
            # The verdict's honesty: failures flagged as such, and successes it wrongly flags.
            "failures_flagged": int(np.sum(~self.success & ~conv)),
            "failures_unflagged": int(np.sum(~self.success & conv)),
            "successes_flagged": int(np.sum(self.success & ~conv)),
            "capture_range": self.capture_range(),
        }


def evaluate(register_fn, tracker_from_ct_true: np.ndarray, target_ct, *, n: int = 50,
             max_translation_mm: float = 20.0, max_rotation_deg: float = 10.0, seed: int = 0,
             success_mm: float = 1.0, xrays=None, progress=None, **register_kwargs) -> Evaluation:
    """Run ``register_fn(xrays_k, initial_tracker_from_ct, **register_kwargs)`` from ``n`` seeded random starts.

    register_fn : e.g. ``functools.partial(carmnav.registration.register, volume)``.
    tracker_from_ct_true : (4, 4) ground truth. target_ct : (N, 3) CT points of the target region (mm) for mTRE
        and for the rotation centre of the offsets (their mean).
    xrays : the X-rays, or a callable ``k -> xrays`` (e.g. a fresh noise draw per case).
    max_translation_mm, max_rotation_deg : offset ranges (see :func:`random_offsets`).
    progress : optional callable(k, evaluation-so-far dict) for reporting.
    """
    if xrays is None:
        raise InputError("evaluate() needs the X-rays (or a callable k -> X-rays)")
    p = np.asarray(target_ct, dtype=float)
    truth = np.asarray(tracker_from_ct_true, dtype=float)
    centre = apply(truth, p.mean(axis=0))
    offs = random_offsets(n, max_translation_mm, max_rotation_deg, seed)
    init_e, fin_e, times, conv, results = [], [], [], [], []
    for k, x in enumerate(offs):
        init = perturb(truth, x, centre)
        xr = xrays(k) if callable(xrays) else xrays
        t0 = time.perf_counter()
        res = register_fn(xr, init, **register_kwargs)
        times.append(time.perf_counter() - t0)
        init_e.append(mtre(init, truth, p))
        fin_e.append(mtre(res.tracker_from_ct, truth, p))
        conv.append(bool(res.converged))
        results.append(res)
        if progress is not None:
            progress(k, {"initial_mtre_mm": init_e[-1], "final_mtre_mm": fin_e[-1], "time_s": times[-1],
                         "converged": conv[-1]})
    return Evaluation(np.array(init_e), np.array(fin_e), np.array(times), np.array(conv), float(success_mm), offs,
                      results)
