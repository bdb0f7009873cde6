"""The report as one self-contained HTML file and as Markdown (docs/report.md).

``report.html`` has no external resource: CSS inline, plots as base64 PNG data URIs. An
inline script records, on ``<body>``, whether every image decoded
(``data-images-ok``, ``data-images-total``) and how many console errors / uncaught errors
the page raised (``data-console-errors``), so a headless browser's ``--dump-dom`` shows it.
"""

from __future__ import annotations

import base64
import html as _html
import os
import re
from pathlib import Path
from typing import Any

from .plots import Plot
from .tables import Table, markdown_table, report_tables

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:24px auto;max-width:1200px;
color:#222;background:#fff;padding:0 16px}
h1{font-size:1.6em;margin-bottom:0.2em}h2{border-bottom:2px solid #2f6fb5;padding-bottom:4px;margin-top:1.6em}
.meta{color:#555;font-size:0.9em}
table{border-collapse:collapse;margin:10px 0 4px 0;font-size:0.88em}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right;white-space:nowrap}
th{background:#eef3fa}td:first-child,th:first-child,td.t{text-align:left}
tr.bad td{background:#fde8e8;color:#a00}tr.good td{background:#e8f7ea}tr.dim td{color:#777}
.caption{color:#555;font-size:0.85em;max-width:1100px;margin-bottom:14px}
.plots{display:flex;flex-wrap:wrap;gap:14px}
figure{margin:0;border:1px solid #ddd;padding:6px;background:#fafafa;flex:1 1 540px;max-width:585px}
figure.wide{max-width:1180px;flex-basis:100%}
figure img{max-width:100%;height:auto;display:block}
figcaption{font-size:0.85em;color:#444;margin-top:4px;max-width:760px}
.notes li{color:#7a5200}
.verdict-fail{color:#a00;font-weight:bold}.verdict-pass{color:#186a2b;font-weight:bold}
"""

# Runs first in <head>: count console errors and uncaught errors; after load, check images.
_SCRIPT_HEAD = """
(function(){var n=0;var ce=console.error;console.error=function(){n++;
document.documentElement.setAttribute('data-console-errors',String(n));return ce.apply(console,arguments);};
window.addEventListener('error',function(){n++;document.documentElement.setAttribute('data-console-errors',String(n));},true);
window.__tofcalErrors=function(){return n;};})();
"""
_SCRIPT_BODY = """
(function(){function check(){var imgs=document.images,ok=0;
for(var i=0;i<imgs.length;i++){if(imgs[i].complete&&imgs[i].naturalWidth>0){ok++;}}
var b=document.body;b.setAttribute('data-images-total',String(imgs.length));
b.setAttribute('data-images-ok',String(ok));
b.setAttribute('data-console-errors',String(window.__tofcalErrors?window.__tofcalErrors():-1));
b.setAttribute('data-checked','1');}
if(document.readyState==='complete'){check();}else{window.addEventListener('load',check);}})();
"""


def _e(s: Any) -> str:
    return _html.escape(str(s), quote=True)


_NUMERIC = re.compile(r"^[-+]?(\d|\.\d)[\d.eE+\- ]*(\(fixed\)|px|mm|%|x \d+)?$|^-$|^\d+/\d+$")


def _cell(c: str) -> str:
    cls = "" if _NUMERIC.match(str(c)) else ' class="t"'
    return f"<td{cls}>{_e(c)}</td>"


def table_html(t: Table) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in t.headers)
    body = "".join(f'<tr class="{_e(s)}">' + "".join(_cell(c) for c in r) + "</tr>"
                   for r, s in zip(t.rows, t.styles))
    note = f'<div class="caption">{_e(t.note)}</div>' if t.note else ""
    return f'<h3 id="{_e(t.key)}">{_e(t.title)}</h3><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}'


def _img(p: Plot) -> str:
    b64 = base64.b64encode(p.png).decode("ascii")
    cap = f"<figcaption><b>{_e(p.title)}</b>{'. ' + _e(p.caption) if p.caption else ''}</figcaption>"
    wide = ' class="wide"' if p.key == "per_view" else ""
    return f'<figure id="plot-{_e(p.key)}"{wide}><img alt="{_e(p.title)}" src="data:image/png;base64,{b64}">{cap}</figure>'


def _verdict(summary: dict[str, Any]) -> str:
    gates = summary.get("gates") or []
    if not gates:
        return ""
    bad = sum(1 for g in gates if not g["passed"])
    if bad:
        return f'<p class="verdict-fail">{bad} of {len(gates)} regression gates FAILED</p>'
    return f'<p class="verdict-pass">all {len(gates)} regression gates passed</p>'


def render_html(summary: dict[str, Any], plots: list[Plot], *, title: str = "tofcal calibration report") -> str:
    """The complete self-contained page."""
    tables = report_tables(summary)
    groups: list[tuple[str, list[Table]]] = [
        ("Reprojection errors", [t for t in tables if t.key == "errors" or t.key.startswith("per_view")]),
        ("Parameters", [t for t in tables if t.key in ("params", "extrinsics", "depth", "extrinsics_rig", "relative")
                        or t.key.startswith("depth_")]),
        ("Baselines", [t for t in tables if t.key.startswith("baseline")]),
        ("Regression gates", [t for t in tables if t.key == "gates"]),
        ("Validation on views the solve never saw", [t for t in tables if t.key.startswith("validation")]),
    ]
    prov = summary.get("provenance") or {}
    made = " &middot; ".join(f"{k}: {_e(prov[k])}" for k in ("tofcal_version", "time_utc") if prov.get(k))
    parts = [f"<h1>{_e(title)}</h1>",
             f'<p class="meta">source: {_e(summary.get("source", ""))} &middot; kind: {_e(summary.get("kind"))} '
             f'&middot; board: {_e(summary.get("board") or "-")}{" &middot; " + made if made else ""}</p>',
             f'<p class="meta">command: {_e(" ".join(map(str, prov["command_line"])))}</p>'
             if prov.get("command_line") else "", _verdict(summary)]
    warns = list(summary.get("solve_warnings") or [])
    if warns:  # what the solver said about this calibration: read before trusting the numbers
        parts.append("<h2>Solver warnings</h2><ul class=\"notes\">"
                     + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    for head, ts in groups:
        if ts:
            parts.append(f"<h2>{_e(head)}</h2>" + "".join(table_html(t) for t in ts))
    if plots:
        parts.append("<h2>Plots</h2><div class=\"plots\">" + "".join(_img(p) for p in plots) + "</div>")
    notes = list(summary.get("notes") or [])
    if notes:
        parts.append("<h2>Notes</h2><ul class=\"notes\">" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    body = "\n".join(p for p in parts if p)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{_e(title)}</title>"
            f"<style>{_CSS}</style><script>{_SCRIPT_HEAD}</script></head>\n<body>\n{body}\n"
            f"<script>{_SCRIPT_BODY}</script>\n</body></html>\n")


def render_markdown(summary: dict[str, Any], *, title: str = "tofcal calibration report") -> str:
    """``report.md``: the same tables and notes, no plots."""
    lines = [f"# {title}", "", f"source: `{summary.get('source', '')}`, kind: {summary.get('kind')}, "
             f"board: {summary.get('board') or '-'}", ""]
    if summary.get("solve_warnings"):
        lines += ["## Solver warnings", ""] + [f"- {w}" for w in summary["solve_warnings"]] + [""]
    for t in report_tables(summary):
        lines.append(markdown_table(t))
    if summary.get("notes"):
        lines += ["## Notes", ""] + [f"- {n}" for n in summary["notes"]] + [""]
    return "\n".join(lines)


def write_report_dir(out_dir: str | os.PathLike, summary: dict[str, Any], plots: list[Plot], *,
                     force: bool = False) -> list[Path]:
    """Write report.html, summary.json and report.md into ``out_dir``.

    None of the three is replaced without ``force`` (InputError naming the file).
    """
    from ..formats.results import write_json_atomic, write_text_atomic

    d = Path(out_dir)
    from ..errors import InputError

    if d.exists() and not d.is_dir():
        raise InputError(f"{d}: exists and is not a folder")
    html_path = d / "report.html"
    if not force:
        for p in (html_path, d / "summary.json", d / "report.md"):
            if p.exists():
                raise InputError(f"{p}: already exists (use --force to replace it)")
    return [write_text_atomic(html_path, render_html(summary, plots)),
            write_json_atomic(d / "summary.json", summary),
            write_text_atomic(d / "report.md", render_markdown(summary))]
