"""Every command shown in README.md and docs/*.md runs, so that a documented example can never rot.

The commands are the lines of the ```bash (also ```sh, ```shell, ```console) blocks, in document order. Rules:

- a line ending in a backslash continues on the next line; ``# ...`` starts a comment (outside quotes);
- a comment starting ``# exit N`` documents a failing example: that command must exit with code N (default 0);
- the README's set-up and test commands (lines with ``python3 -m venv`` or ``pip install``) are skipped: CI runs
  them itself (``.ci/run``), and the test command would run this suite again;
- ``carmnav demo`` runs with ``--quick`` (the same stages at smaller sizes: seconds instead of a minute);
- a command that refers to ``../shared/data`` (the real chest CT) is pointed at the repository's sibling folder
  and the document is skipped when that data is absent.

Each document's commands run in order in one fresh temporary folder (later commands use the files of earlier
ones, e.g. ``carmnav phantom phantom/`` first), with the ``carmnav`` of this Python environment first on PATH.
A fenced block without a language that shows a ``carmnav`` command is refused: tag it ```bash (it is then run)
or ```text (a synopsis with placeholders, not run).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED_DATA = ROOT.parent / "shared" / "data"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN_LANGS = {"bash", "sh", "shell", "console"}
SETUP_MARKERS = ("python3 -m venv", "pip install")
EXIT_MARKER = re.compile(r"#\s*exit\s+(\d+)\b")
TIMEOUT_S = 300


@dataclass(frozen=True)
class DocCommand:
    """One shell command of a document: ``line`` is its first line's number (1-based), ``exit_code`` expected."""

    doc: str
    line: int
    command: str
    exit_code: int = 0


def _strip_comment(line: str) -> str:
    """``line`` without its ``# comment`` (a ``#`` at the start or after a blank, outside quotes)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def fenced_blocks(text: str) -> list[tuple[str, int, list[str]]]:
    """(language, line number of the first content line, lines) of every fenced block of a Markdown text."""
    blocks = []
    lang, start, body = None, 0, []
    for n, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if lang is None:
            if stripped.startswith("```"):
                lang, start, body = stripped[3:].strip().lower(), n + 1, []
        elif stripped.startswith("```"):
            blocks.append((lang, start, body))
            lang = None
        else:
            body.append(raw)
    return blocks


def commands_of(text: str, doc: str = "") -> list[DocCommand]:
    """The commands of the runnable blocks of ``text``, continuations joined, comments and setup lines dropped."""
    out = []
    for lang, start, lines in fenced_blocks(text):
        if lang not in RUN_LANGS:
            continue
        parts: list[str] = []
        first = start
        for n, raw in enumerate(lines, start=start):
            line = raw.rstrip()
            if lang == "console" and not parts:
                if not line.lstrip().startswith("$"):
                    continue  # console output, not a command
                line = line.lstrip()[1:]
            if not parts:
                first = n
            m = EXIT_MARKER.search(line)
            code = _strip_comment(line)
            if code.endswith("\\"):
                parts.append(code[:-1].strip())
                continue
            parts.append(code.strip())
            cmd = " ".join(p for p in parts if p)
            parts = []
            if not cmd or any(s in cmd for s in SETUP_MARKERS):
                continue
            out.append(DocCommand(doc, first, cmd, int(m.group(1)) if m else 0))
        if parts:
            raise ValueError(f"{doc}:{first}: a continued line ends the block")
    return out


def synopsis_blocks_without_tag(text: str) -> list[int]:
    """Line numbers of untagged fenced blocks that show a ``carmnav`` command (tag them bash or text)."""
    return [start for lang, start, lines in fenced_blocks(text)
            if not lang and any(line.lstrip().startswith("carmnav ") for line in lines)]


def adapt(command: str) -> str:
    """The command as the test runs it: the demo on its quick setting, the shared data at its absolute path."""
    if re.search(r"\bcarmnav demo\b", command) and "--quick" not in command:
        command = re.sub(r"\bcarmnav demo\b", "carmnav demo --quick", command)
    return command.replace("../shared/data", str(SHARED_DATA))


# --- the extractor itself ---------------------------------------------------------------------------------------
def test_extractor_joins_continuations_drops_comments_and_reads_exit_markers():
    text = "\n".join([
        "text", "```bash",
        "carmnav phantom out/ --seed 0    # writes ct.nii.gz",
        "carmnav drr out/ct.nii.gz \\",
        "    --out 'a # b.png'",
        "# a comment line",
        "carmnav phantom out/ --seed -1   # exit 2 (a negative seed)",
        "python3 -m venv .venv && . .venv/bin/activate && pip install -e .",
        "```",
        "```text", "carmnav fk --q Q [--out fk.json]", "```",
        "```console", "$ carmnav --help", "Usage: carmnav", "```",
    ])
    cmds = commands_of(text, "x.md")
    assert [(c.line, c.command, c.exit_code) for c in cmds] == [
        (3, "carmnav phantom out/ --seed 0", 0),
        (4, "carmnav drr out/ct.nii.gz --out 'a # b.png'", 0),
        (7, "carmnav phantom out/ --seed -1", 2),
        (14, "carmnav --help", 0),
    ]
    assert synopsis_blocks_without_tag("```\ncarmnav fk --q Q\n```\n```text\ncarmnav ik\n```\n") == [2]


def test_adapt_uses_the_quick_demo_and_the_shared_data():
    assert adapt("carmnav demo --out d") == "carmnav demo --quick --out d"
    assert adapt("carmnav demo --quick --out d") == "carmnav demo --quick --out d"
    assert adapt("carmnav info ../shared/data/chest-ct/ct.nii.gz") == f"carmnav info {SHARED_DATA}/chest-ct/ct.nii.gz"


# --- the documents ----------------------------------------------------------------------------------------------
def test_the_readme_shows_commands():
    # guards the extractor against silently finding nothing (e.g. a renamed fence)
    cmds = commands_of((ROOT / "README.md").read_text(), "README.md")
    assert any(c.command.startswith("carmnav phantom") for c in cmds)
    assert any(c.command.startswith("carmnav demo") for c in cmds)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_untagged_block_shows_a_command(doc):
    lines = synopsis_blocks_without_tag(doc.read_text())
    assert not lines, (f"{doc.name}: fenced blocks at lines {lines} show carmnav commands without a language: tag "
                       "them ```bash (run by this test) or ```text (a synopsis with placeholders)")


@pytest.mark.slow
@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_documented_command_runs(doc, tmp_path):
    cmds = commands_of(doc.read_text(), doc.name)
    if not cmds:
        pytest.skip(f"{doc.name} shows no runnable command")
    if any("../shared/data" in c.command for c in cmds) and not SHARED_DATA.exists():
        pytest.skip(f"{doc.name} uses the real chest CT, absent at {SHARED_DATA}")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "COLUMNS": "120", "PYTHONIOENCODING": "utf-8"}
    failures = []
    for c in cmds:
        res = subprocess.run(["bash", "-c", adapt(c.command)], cwd=tmp_path, env=env, capture_output=True,
                             text=True, encoding="utf-8", errors="replace", timeout=TIMEOUT_S)
        if res.returncode != c.exit_code:
            tail = (res.stderr.strip() or res.stdout.strip()).splitlines()[-1:] or [""]
            failures.append(f"{c.doc}:{c.line}: `{c.command}` exited {res.returncode} (documented "
                            f"{c.exit_code}): {tail[0]}")
    assert not failures, "\n".join(failures)
