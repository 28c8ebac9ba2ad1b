"""Without the reconstruction libraries (or Open3D's system libusb) the demo's appearance stage is skipped with
the reason, instead of failing the whole demo (a fresh machine without libusb-1.0 still runs `carmnav demo`)."""

import sys

from carmnav.demo import _stage_appearance
from carmnav.demo._context import DemoContext


def test_appearance_stage_says_why_it_is_skipped(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d now raises ImportError
    res = _stage_appearance.run(DemoContext(tmp_path, quick=True))
    assert "open3d" in res.results["skipped"] and "libusb" in res.results["skipped"]
    assert "skipped" in res.section.title
    assert "tracker_from_ct_surface" not in res.results
