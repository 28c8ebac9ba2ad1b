"""Rays that enter the volume exactly on a voxel boundary (found by benchmarks/drr.py --parts layouts on the chest
CT: the Siddon oracle walked one voxel column off for a whole detector row). Oracle: dense midpoint sampling of
the piecewise-constant volume along the ray, independent of both kernels."""

import numpy as np
import pytest

from carmnav.drr import _kernels as K
from carmnav.drr._prepare_kernels import prefix_tables

PAD = K.PAD
SHAPE = (40, 24, 64)  # unpadded; the ray's dominant axis is 2


@pytest.fixture(scope="module")
def padded():
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.01, 0.05, SHAPE).astype(np.float32)
    vol = np.ascontiguousarray(np.pad(mu, PAD, mode="edge"))
    # the "fast" method's cumulative sums in both formats: float64, and float32 in blocks plus float64 per block
    return vol, {blocked: prefix_tables(vol, blocked=blocked) for blocked in (False, True)}


def dense_integral(vol, s, d, n_samples=100_000):
    """Midpoint rule over the ray's part inside the box, reading voxel round(p) (padded coordinates)."""
    n0, n1, n2 = (x - 2 * PAD for x in vol.shape)
    t0, t1 = K._clip(*s, *d, n0, n1, n2)
    if t1 <= t0:
        return 0.0
    t = t0 + (np.arange(n_samples) + 0.5) / n_samples * (t1 - t0)
    idx = np.floor(s[None, :] + t[:, None] * d[None, :] + 0.5).astype(int)
    return float(vol[idx[:, 0], idx[:, 1], idx[:, 2]].mean() * (t1 - t0))


def boundary_rays(n):
    """Rays that reach the face m = PAD - 0.5 one to three ulps before the voxel boundary a = 17.5 + PAD, on the
    side they come from (the chest-CT case: the entry point rounded to 235.49999999999997), a spread of slopes."""
    rng = np.random.default_rng(11)
    b = 17.5 + PAD
    for _ in range(n):
        d = np.array([rng.uniform(0.5, 9.0) * rng.choice([-1, 1]), rng.uniform(-4.0, 4.0), rng.uniform(300.0, 900.0)])
        k = int(rng.integers(1, 4))
        a = b - k * np.spacing(b) if d[0] > 0 else b + k * np.spacing(b)
        entry = np.array([a, rng.uniform(3.0, 18.0) + PAD, PAD - 0.5])
        yield entry - 0.5 * d, d


def test_siddon_and_runs_match_dense_sampling_on_boundary_entries(padded):
    vol, prefix = padded
    n0, n1, n2 = SHAPE
    worst_siddon = worst_runs = 0.0
    for s, d in boundary_rays(200):
        ref = dense_integral(vol, s, d)
        sid = K._siddon_ray(vol, n0, n1, n2, *s, *d, 1.0)
        worst_siddon = max(worst_siddon, abs(sid - ref) / ref)
        for tables in prefix.values():
            runs = K._runs_ray(vol, *tables, n0, n1, n2, *s, *d, 1.0)
            worst_runs = max(worst_runs, abs(runs - ref) / ref)
    # dense sampling resolves a voxel boundary to 1e-5 of the chord; one voxel column off for a run is ~1e-3 or more
    assert worst_siddon < 1e-4
    assert worst_runs < 1e-4


def test_siddon_on_every_axis_and_direction(padded):
    """The same entry on each axis and in both directions (rays permuted and mirrored)."""
    vol, _ = padded
    n = SHAPE
    rng = np.random.default_rng(3)
    for axis in range(3):
        for sign in (1.0, -1.0):
            for _ in range(10):
                d = rng.uniform(-0.2, 0.2, 3)
                d[axis] = sign * rng.uniform(0.8, 1.2)
                d *= 60.0
                entry = np.array([rng.uniform(2.0, n[a] - 3.0) + PAD for a in range(3)])
                other = (axis + 1) % 3
                entry[other] = np.floor(entry[other]) + 0.5  # on a boundary of another axis
                entry[axis] = PAD - 0.5 if sign > 0 else n[axis] + PAD - 0.5
                s = entry - rng.uniform(0.1, 0.5) * d
                ref = dense_integral(vol, s, d)
                sid = K._siddon_ray(vol, *n, *s, *d, 1.0)
                assert abs(sid - ref) < 1e-4 * ref, (axis, sign)
