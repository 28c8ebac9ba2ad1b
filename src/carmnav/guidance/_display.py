"""The guidance display: plain text (logs, tests, non-interactive runs) and a rich table (the live terminal)."""

from __future__ import annotations

from carmnav.guidance._guide import GuidanceState

__all__ = ["format_state", "state_table"]


def format_state(state: GuidanceState) -> str:
    """The state as plain text: the status line, then (unless stopped) the frame's age and one line per joint
    (``>`` marks the next move, ``ok`` the joints within tolerance)."""
    lines = [state.message]
    if not state.shows_pose:
        return "\n".join(lines)
    lines.append(f"frame {state.frame_index} captured at {state.timestamp_s:.3f} s ({1000 * state.age_s:.0f} ms ago); "
                 f"source {state.source_error_mm:.1f} mm / {state.beam_error_deg:.2f} deg from the plan")
    for m in state.moves:
        mark = ">" if state.next_move is not None and m.joint == state.next_move.joint else " "
        flag = "ok" if m.within else "  "
        lines.append(f"{mark} {m.joint:<15} {m.remaining:+10.1f} {m.unit:<3} (tol {m.tolerance:.2f}) {flag}")
    return "\n".join(lines)


def state_table(state: GuidanceState):
    """A rich renderable of the state (for ``rich.live.Live``)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    style = {"move": "bold yellow", "done": "bold green", "check": "bold magenta", "stopped": "bold white on red"}
    head = Text(state.message, style=style.get(state.status, ""))
    if not state.shows_pose:
        return Group(head, Text("no pose shown: guidance waits for fresh tracking", style="red"))
    t = Table(title=f"frame {state.frame_index}, {1000 * state.age_s:.0f} ms old; source "
                    f"{state.source_error_mm:.1f} mm / {state.beam_error_deg:.2f} deg off the plan")
    for col in ("", "joint", "remaining", "unit", "tolerance", ""):
        t.add_column(col)
    for m in state.moves:
        nxt = state.next_move is not None and m.joint == state.next_move.joint
        t.add_row(">" if nxt else "", m.joint, f"{m.remaining:+.1f}", m.unit, f"{m.tolerance:.2f}",
                  "ok" if m.within else "", style="bold yellow" if nxt else ("green" if m.within else ""))
    return Group(head, t)
