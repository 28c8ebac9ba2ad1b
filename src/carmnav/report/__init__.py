"""Reports: a self-contained HTML page with tables and figures (the demo's report.html)."""

from carmnav.report._figures import image_panel, phantom_overview, png_bytes, pyplot
from carmnav.report._html import Report, Section

__all__ = ["Report", "Section", "image_panel", "phantom_overview", "png_bytes", "pyplot"]
