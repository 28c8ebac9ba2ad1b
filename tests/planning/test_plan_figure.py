"""The plan figure: its legend is outside the data (so it never hides the chosen source), it draws with
matplotlib's object API without the report's private helpers, and it writes the format asked for."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from carmnav.geometry import Projector
from carmnav.planning import Hand, PlanningError, PlanRequest, plan_figure, plan_view

PROJ = Projector(1000.0, (256, 256), (1.0, 1.0))


def _scene():
    # a hand near the beam on the detector side: the chosen source sits low and off-centre, where the old legend
    # (lower right, inside the axes) was drawn
    req = PlanRequest(roi_centre_mm=[0, 0, 1000], beam_direction=[0, 0, 1], projector=PROJ, near_mm=500.0,
                      far_mm=800.0, hands=(Hand([110, 0, 1150]),))
    return plan_view(req), req


def _drawn_figure(monkeypatch, plan, req):
    """The matplotlib Figure that plan_figure saves (captured at savefig)."""
    from matplotlib.figure import Figure

    seen = []
    original = Figure.savefig

    def spy(self, *args, **kwargs):
        seen.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    plan_figure(plan, req)
    assert len(seen) == 1
    return seen[0]


def test_legend_is_outside_the_axes_and_off_the_chosen_source(monkeypatch):
    plan, req = _scene()
    fig = _drawn_figure(monkeypatch, plan, req)
    if not hasattr(fig.canvas, "get_renderer"):  # a pyplot figure loses its canvas when closed
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    legend = ax.get_legend() or (fig.legends[0] if fig.legends else None)
    assert legend is not None
    box = legend.get_window_extent(renderer)
    axes_box = ax.get_window_extent(renderer)
    assert not box.overlaps(axes_box), "the legend covers part of the data area"
    # the chosen source, in display coordinates, is inside the axes and not under the legend
    c, b0 = req.roi_centre_mm, req.beam_direction
    e = np.array([1.0, 0, 0])
    d = plan.tracker_from_source[:3, 3] - c
    xy = ax.transData.transform([d @ e, d @ b0])
    assert axes_box.contains(*xy) and not box.contains(*xy)


def test_planning_draws_without_the_report_package():
    code = ("import sys; from carmnav.geometry import Projector; "
            "from carmnav.planning import Hand, PlanRequest, plan_figure, plan_view; "
            "r = PlanRequest(roi_centre_mm=[0, 0, 1000], beam_direction=[0, 0, 1], "
            "projector=Projector(1000.0, (64, 64), (4.0, 4.0)), hands=(Hand([110, 0, 1150]),)); "
            "png = plan_figure(plan_view(r), r); assert png[:4] == b'\\x89PNG'; "
            "print(sorted(m for m in sys.modules if m.startswith('carmnav.report')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("jpeg", b"\xff\xd8\xff"), ("pdf", b"%PDF"),
                                        ("svg", b"<?xml")])
def test_figure_formats(fmt, magic):
    plan, req = _scene()
    assert plan_figure(plan, req, format=fmt).startswith(magic)


def test_unknown_figure_format_is_refused():
    plan, req = _scene()
    with pytest.raises(PlanningError, match="unknown figure format 'gif'"):
        plan_figure(plan, req, format="gif")
