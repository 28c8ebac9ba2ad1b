"""The demo's kinematics figure draws a recognisable C-arm from the profile and FK: the C's arc, source and
detector housings where FK puts them, labels that do not overlap, the legend outside the data (issue 9)."""

import numpy as np
import pytest
from matplotlib.text import Annotation, Text

from carmnav.demo._context import DemoContext
from carmnav.demo._stage_kinematics import _kinematics_figure, run
from carmnav.geometry import apply
from carmnav.kinematics import fit_orbital_sweep, load_device


def _sweep(dev):
    q = dev.home.copy()
    pts = []
    for a in np.linspace(dev.lower[7], dev.upper[7], 30):
        q[7] = a
        pts.append(apply(dev.frames(q)["orbital"], [0.0, 0.0, -655.0]))
    return np.array(pts) + np.random.default_rng(0).normal(scale=0.25, size=(30, 3))


def _overlap(a, b):
    return not (a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0)


@pytest.mark.parametrize("name", ["arcadis-varic", "generic-isocentric"])
def test_side_view_parts_labels_and_legend(name):
    dev = load_device(name)
    sweep = _sweep(dev)
    fig = _kinematics_figure(dev, dev.home, sweep, fit_orbital_sweep(sweep))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    patches = {p.get_label(): p for p in ax.patches if not p.get_label().startswith("_")}
    for part in ("cart", "column", "arm", "C (orbital track)", "source housing", "detector housing"):
        assert any(k.startswith(part) for k in patches), f"{part} not drawn"
    fr = dev.frames(dev.home)

    def verts(label):
        p = next(v for k, v in patches.items() if k.startswith(label))
        return p.get_path().vertices @ p.get_patch_transform().get_matrix()[:2, :2].T

    # the housings sit at FK's source and detector; the C's arc runs at a4 about the orbital origin
    det = verts("detector housing")
    src = verts("source housing")
    d_xz, s_xz = fr["detector"][[0, 2], 3], fr["source"][[0, 2], 3]
    assert det[:, 0].min() < d_xz[0] < det[:, 0].max() and det[:, 1].min() == pytest.approx(d_xz[1], abs=1e-6)
    assert src[:, 0].min() < s_xz[0] < src[:, 0].max() and src[:, 1].min() < s_xz[1] <= src[:, 1].max()
    width = det[:, 0].max() - det[:, 0].min()
    assert width == pytest.approx(dev.size_px[1] * dev.pixel_spacing_mm[1], rel=1e-9)
    arc = verts("C (orbital track)")
    r = np.linalg.norm(arc - fr["orbital"][[0, 2], 3], axis=1)
    assert np.all(np.abs(r - dev.a4_mm) < 40.0)
    # every joint frame is labelled (coincident frames share one label), and no two labels overlap
    labels = [t for t in ax.texts if isinstance(t, Annotation)]
    names = sorted(n.strip() for t in labels for n in t.get_text().split(","))
    assert names == sorted(["base", "cart", "column", "lift", "swivel", "horizontal", "angular", "orbital", "source",
                            "detector"])
    boxes = [Text.get_window_extent(t, renderer) for t in labels]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not _overlap(boxes[i], boxes[j]), (labels[i].get_text(), labels[j].get_text())
    # legends outside the data
    for a in fig.axes:
        assert not _overlap(a.get_legend().get_window_extent(renderer), a.get_window_extent(renderer))


def test_stage_runs_alone(tmp_path):
    res = run(DemoContext(tmp_path, seed=0, quick=True))
    png = res.section.figures[0][1]
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert res.results["workspace"]["mobile_base"] >= res.results["workspace"]["fixed_base"]
