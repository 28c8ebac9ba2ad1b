"""Parsers of the values typed at the command line that several commands share (one spelling, one message)."""

from __future__ import annotations

from carmnav.errors import InputError

__all__ = ["floats", "size_px"]


def floats(text: str, n: int, what: str) -> list[float]:
    """``n`` comma-separated numbers (spaces allowed) typed for the option ``what``."""
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise InputError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise InputError(f"{what} must be {n} comma-separated numbers, got {len(vals)} in {text!r}")
    return vals


def size_px(text: str) -> tuple[int, int]:
    """A detector size typed as ``N`` (square) or ``ROWSxCOLS``, pixels, each >= 1 (``--size`` of drr and plan)."""
    try:
        vals = [int(p) for p in text.lower().replace("*", "x").split("x")]
    except ValueError:
        vals = []
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 1:
        raise InputError(f"--size must be N or ROWSxCOLS pixels (e.g. 256 or 480x640), got {text!r}")
    return vals[0], vals[1]
