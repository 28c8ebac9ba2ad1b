"""What the demo stages share: the output folder, the subject (the phantom or a user's CT), the ROI, and the
results of earlier stages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from carmnav.report import Section

__all__ = ["DEFAULT_ROI", "DemoContext", "StageResult", "demo_context"]

DEFAULT_ROI = "vertebrae_L3"


@dataclass
class StageResult:
    """One stage's report section and its machine-readable results (JSON-serialisable)."""

    section: Section
    results: dict


@dataclass
class DemoContext:
    """out_dir : the demo's folder; seed : phantom seed (and the CT subject's marker layout); quick : smaller
    sizes (used by the tests); roi : the label the registration, planning and scene stages aim at; subject : a
    prepared :class:`carmnav.demo._subject.CtSubject` to run on instead of the phantom (None: the phantom);
    state : values a stage leaves for later ones (e.g. ``"phantom"``: the subject, phantom or CT;
    ``"tracker_from_ct"``)."""

    out_dir: Path
    seed: int = 0
    quick: bool = False
    state: dict = field(default_factory=dict)
    roi: str = DEFAULT_ROI
    subject: object = None

    @property
    def subject_word(self) -> str:
        """What the report calls the subject: "phantom" or "CT"."""
        return "phantom" if self.subject is None else "CT"

    @property
    def roi_short(self) -> str:
        """The ROI's name without the ``vertebrae_`` prefix (e.g. "L3")."""
        return self.roi.removeprefix("vertebrae_")


def demo_context(out_dir, seed: int = 0, quick: bool = False, ct=None, roi: str | None = None,
                 labels=None) -> DemoContext:
    """The context of one demo run. With ``ct`` (a CT file; ``labels`` its label map, default labels.nii.gz
    beside it) the CT is loaded and checked here, before any stage runs: a missing file, labels of another grid
    or an ``roi`` absent from the labels raise :class:`carmnav.errors.InputError`. Without ``ct`` the phantom is
    used, and ``roi`` must be one of its vertebrae (L1-L5)."""
    from carmnav.errors import InputError

    name = DEFAULT_ROI if roi is None else str(roi)
    if ct is None:
        if labels is not None:
            raise InputError("--labels needs --ct (the label map of that CT); drop --labels for the phantom")
        from carmnav.phantom import LABEL_NAMES

        names = [n for n in LABEL_NAMES.values() if n.startswith("vertebrae_")]
        if name not in names:
            raise InputError(f"ROI {name!r} is not in the phantom; pass --roi with one of {', '.join(names)}")
        return DemoContext(Path(out_dir), seed=seed, quick=quick, roi=name)
    from carmnav.demo._subject import load_ct_subject

    subject = load_ct_subject(ct, labels, name, seed=seed, quick=quick)
    return DemoContext(Path(out_dir), seed=seed, quick=quick, roi=name, subject=subject)
