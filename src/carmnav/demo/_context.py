"""What the demo stages share: the output folder, the phantom, and the results of earlier stages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from carmnav.report import Section

__all__ = ["DemoContext", "StageResult"]


@dataclass
class StageResult:
    """One stage's report section and its machine-readable results (JSON-serialisable)."""

    section: Section
    results: dict


@dataclass
class DemoContext:
    """out_dir : the demo's folder; seed : phantom seed; quick : smaller sizes (used by the tests);
    state : values a stage leaves for later ones (e.g. ``"phantom"``, ``"tracker_from_ct"``)."""

    out_dir: Path
    seed: int = 0
    quick: bool = False
    state: dict = field(default_factory=dict)
