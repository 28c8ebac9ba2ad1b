"""benchmarks/drr.py has an independent oracle (closed-form line integrals) and prints the tables that
benchmarks/README_drr.md shows."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "drr.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_drr", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_analytic_chords_of_an_axis_aligned_ray(bench):
    """A ray along voxel axis i through a box's interior crosses it for exactly its extent along i (in mm)."""
    from carmnav.geometry import Projector, make_transform

    ct_from_voxel = np.diag([0.8, 0.9, 2.5, 1.0])
    boxes = (((2, 12), (1, 9), (1, 5), 0.0), ((4, 7), (3, 6), (2, 4), 1000.0))
    # source on the -i side, beam +x (along i), one pixel whose ray runs through voxel (j, k) = (4.2, 2.7)
    src = np.array([-50.0, 4.2 * 0.9, 2.7 * 2.5])
    rot = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    proj = Projector(200.0, (1, 1), (1.0, 1.0), tracker_from_source=make_transform(rot, src))
    img = bench.analytic_images(ct_from_voxel, boxes, proj)
    # body: voxels 2..11 along i = 10 voxels = 8 mm at mu 0.02; the dense box adds 3 voxels = 2.4 mm at +0.02
    assert img.shape == (1, 1)
    np.testing.assert_allclose(img[0, 0], 0.02 * 8.0 + 0.02 * 2.4, rtol=1e-6)  # mu is float32


def test_the_oracle_is_not_carmnav_and_agrees_with_it(bench):
    """carmnav's fast and exact renderers match the benchmark's closed-form box integrals on an oblique grid."""
    from carmnav.ct import Volume
    from carmnav.drr import render

    shape, spacing = (30, 24, 12), (0.8, 0.9, 2.5)
    boxes = (((3, 27), (4, 20), (1, 11), 0.0), ((10, 18), (8, 14), (3, 8), 1000.0))
    hu = np.full(shape, -1000.0, np.float32)
    for ri, rj, rk, v in boxes:
        hu[ri[0]:ri[1], rj[0]:rj[1], rk[0]:rk[1]] = v
    vol = Volume(hu, bench.oblique_ct_from_voxel(shape, spacing))
    args = type("A", (), {"sad": 200.0, "sdd": 400.0, "detector_mm": 120.0})()
    for _, proj in bench.posed_projectors(np.zeros(3), args, 24):
        truth = bench.analytic_images(vol.ct_from_voxel, boxes, proj)
        assert (truth > 0).sum() > 50 and (truth == 0).sum() > 0
        for method in ("fast", "exact"):
            np.testing.assert_allclose(render(vol, np.eye(4), proj, method=method), truth, atol=2e-6)


def test_sphere_oracle_is_mu_times_the_chord(bench):
    from carmnav.geometry import Projector, beam_frame, make_transform

    src = np.array([0.0, -300.0, 0.0])
    proj = Projector(600.0, (1, 1), (1.0, 1.0), tracker_from_source=make_transform(beam_frame([0, 1.0, 0]), src))
    np.testing.assert_allclose(bench.sphere_images(proj)[0, 0], 0.02 * 2 * bench.SPHERE_RADIUS_MM, rtol=1e-12)


@pytest.mark.slow
def test_the_cheap_parts_print_the_readme_tables():
    res = subprocess.run([sys.executable, str(SCRIPT), "--parts", "analytic", "--sizes", "48", "--repeats", "1"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    readme = (ROOT / "benchmarks" / "README_drr.md").read_text()
    lines = res.stdout.splitlines()
    for header in [l for l in lines if l.startswith("| volume |")]:
        assert header in readme, header  # the README shows the tables this part prints
    worst = {tuple(c.strip() for c in l.split("|")[1:3]): float(l.split("|")[3])
             for l in lines if l.startswith("| boxes (exact) | carmnav")}
    assert worst[("boxes (exact)", "carmnav fast")] < 1e-6
    assert worst[("boxes (exact)", "carmnav exact")] < 1e-6
    assert worst[("boxes (exact)", "carmnav joseph")] > 1e-4  # an interpolating kernel is not exact here
