"""A self-contained HTML report: sections of text, tables and embedded PNG figures."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field

__all__ = ["Report", "Section"]


@dataclass
class Section:
    title: str
    text: str = ""
    tables: list[tuple[str, dict]] = field(default_factory=list)
    figures: list[tuple[str, bytes]] = field(default_factory=list)


@dataclass
class Report:
    """Collects sections; :meth:`html` renders one file with the figures inlined (opens offline)."""

    title: str
    sections: list[Section] = field(default_factory=list)

    def add(self, section: Section) -> Section:
        self.sections.append(section)
        return section

    def html(self) -> str:
        out = [
            "<!doctype html><html><head><meta charset='utf-8'>",
            f"<title>{html.escape(self.title)}</title>",
            "<style>body{font-family:system-ui,sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}"
            "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
            "text-align:left;font-size:14px}img{max-width:100%;border:1px solid #eee}h2{border-bottom:1px solid #ddd}"
            "figcaption{color:#555;font-size:13px}</style></head><body>",
            f"<h1>{html.escape(self.title)}</h1>",
            "<ul>" + "".join(f"<li><a href='#s{i}'>{html.escape(s.title)}</a></li>"
                             for i, s in enumerate(self.sections)) + "</ul>",
        ]
        for i, s in enumerate(self.sections):
            out.append(f"<h2 id='s{i}'>{html.escape(s.title)}</h2>")
            if s.text:
                out.append("".join(f"<p>{html.escape(p)}</p>" for p in s.text.split("\n\n")))
            for caption, rows in s.tables:
                out.append(f"<table><caption>{html.escape(caption)}</caption>")
                for k, v in rows.items():
                    out.append(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>")
                out.append("</table>")
            for caption, png in s.figures:
                b64 = base64.b64encode(png).decode("ascii")
                out.append(f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{b64}'>"
                           f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return ", ".join(_fmt(x) for x in v)
    return str(v)
