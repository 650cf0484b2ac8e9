"""A self-contained static HTML page of a results folder (`mmppi report DIR`, written by `make demo`).

It collects, below DIR: the markdown pages (`README.md`, `results.md`: text, tables and code blocks), every
run (`summary.json`: one table row each, linking the run's folder), every figure and animation (`*.png`,
`*.gif`, `*.mp4`, grouped by folder) and the sweep tables (`runs.csv`, `runs.parquet`, linked). All links
are relative, so the folder can be copied or shared as it is; the page embeds no file and needs no server.
"""

from __future__ import annotations

import html
import json
import re
import time
from pathlib import Path
from typing import Any

MEDIA = (".png", ".gif", ".mp4")
PAGES = ("README.md", "results.md")
STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; padding: 0 1em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.5em; text-align: left; }
th { background: #eee; }
img, video { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; }
.fail { color: #b00; font-weight: bold; }
.ok { color: #060; }
"""


def _inline(text: str) -> str:
    """Escaped text with `code` spans and **bold**."""
    out = html.escape(text)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)


def markdown_to_html(text: str) -> str:
    """The subset of markdown this project writes: headings, paragraphs, lists, pipe tables, code blocks."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            out.append("<pre>" + html.escape("\n".join(lines[i + 1:j])) + "</pre>")
            i = j + 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
                if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                    rows.append(cells)
                i += 1
            head, body = rows[0], rows[1:]
            cells = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
            out.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>" + cells
                       + "</table>")
        elif line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
            i += 1
        elif line.lstrip().startswith(("* ", "- ")):
            items = []
            while i < len(lines) and lines[i].lstrip().startswith(("* ", "- ")):
                items.append(lines[i].lstrip()[2:])
                i += 1
                while (i < len(lines) and lines[i].startswith("  ")
                       and not lines[i].lstrip().startswith(("* ", "- "))):
                    items[-1] += " " + lines[i].strip()
                    i += 1
            out.append("<ul>" + "".join(f"<li>{_inline(t)}</li>" for t in items) + "</ul>")
        elif line.strip():
            para = [line.strip()]
            i += 1
            while (i < len(lines) and lines[i].strip()
                   and not lines[i].startswith(("#", "|", "```", "* ", "- "))):
                para.append(lines[i].strip())
                i += 1
            out.append(f"<p>{_inline(' '.join(para))}</p>")
        else:
            i += 1
    return "\n".join(out)


def _runs_table(directory: Path, summaries: list[Path]) -> str:
    head = ("run", "scenario", "controller", "result", "end", "min clearance [m]", "peak sideslip [deg]",
            "final speed [km/h]", "solve mean / p99 / max [ms]")
    rows = []
    for path in summaries:
        try:
            s: dict[str, Any] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        rel = path.parent.relative_to(directory).as_posix()
        ok = bool(s.get("success"))
        clear = s.get("min_clearance_m")
        ms = s.get("solve_ms", {})
        cells = [f'<a href="{html.escape(rel)}/summary.json">{html.escape(rel)}</a>',
                 html.escape(str(s.get("scenario"))), html.escape(str(s.get("controller"))),
                 f'<span class="{"ok" if ok else "fail"}">{"success" if ok else "FAIL"}</span>',
                 html.escape(str(s.get("end"))), "n/a" if clear is None else f"{clear:.2f}",
                 f"{s.get('max_abs_sideslip_deg', float('nan')):.1f}",
                 f"{3.6 * s.get('final_speed_mps', float('nan')):.0f}",
                 " / ".join(f"{ms.get(k, float('nan')):.1f}" for k in ("mean", "p99", "max"))]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    if not rows:
        return ""
    return ("<h2>Runs</h2><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>" + "".join(rows)
            + "</table>")


def _media(directory: Path, files: list[Path]) -> str:
    groups: dict[str, list[Path]] = {}
    for f in files:
        groups.setdefault(f.parent.relative_to(directory).as_posix(), []).append(f)
    out = ["<h2>Figures and animations</h2>"] if groups else []
    for folder, items in sorted(groups.items()):
        out.append(f"<h3>{html.escape(folder if folder != '.' else 'this folder')}</h3>")
        for f in sorted(items):
            rel = html.escape(f.relative_to(directory).as_posix())
            if f.suffix == ".mp4":
                out.append(f'<video controls src="{rel}"></video>')
            else:
                alt = html.escape(f.name)
                out.append(f'<a href="{rel}"><img src="{rel}" alt="{alt}" loading="lazy"></a>')
    return "\n".join(out)


def write_report(directory: Path, title: str | None = None) -> Path:
    """Write `directory/report.html` (module docstring); its path."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{directory}: not a directory")
    parts = [f"<h1>{html.escape(title or f'mmppi results: {directory.name}')}</h1>",
             f"<p>Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             "<code>mmppi report</code>.</p>"]
    for name in PAGES:
        for page in sorted(directory.rglob(name)):
            rel = page.relative_to(directory).as_posix()
            body = markdown_to_html(page.read_text())
            parts.append(f'<h2>{html.escape(rel)}</h2><div class="page">{body}</div>')
    tables = sorted(p for p in directory.rglob("runs.*") if p.suffix in (".csv", ".parquet"))
    if tables:
        parts.append("<h2>Sweep tables</h2><ul>" + "".join(
            f'<li><a href="{html.escape(p.relative_to(directory).as_posix())}">'
            f'{html.escape(p.relative_to(directory).as_posix())}</a></li>' for p in tables) + "</ul>")
    parts.append(_runs_table(directory, sorted(directory.rglob("summary.json"))))
    parts.append(_media(directory, [p for p in directory.rglob("*") if p.suffix in MEDIA and p.is_file()]))
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title or directory.name)}</title><style>{STYLE}</style></head><body>\n"
            + "\n".join(p for p in parts if p) + "\n</body></html>\n")
    out = directory / "report.html"
    out.write_text(page)
    return out


__all__ = ["markdown_to_html", "write_report"]
