"""The fleet view of a batch run (``tofcal fleet RUN``): distributions, outliers, yield, drift.

:func:`fleet_view` reads ``RUN/fleet.sqlite`` and returns the fleet summary (what
``summary.json`` holds):

- per calibrated parameter (every intrinsic ``<cam>_fx .. _cy``, pose ``<cam>_t?_mm`` /
  ``_r?_deg`` and depth-model ``<cam>_depth_*`` column of the units that were calibrated):
  median, MAD, the robust scale ``s = max(1.4826 MAD, median standard error of the units)``
  (the floor keeps a fleet whose spread is below the calibration's own noise from flagging
  noise), each unit's robust z = (x - median) / s, and the units with ``|z| > z_limit``;
- jointly: a robust Mahalanobis distance ``D2 = z' R^-1 z`` over those z, with R the
  correlation of the z winsorized at +-2.5, shrunk to the identity by k / (n + k) (k
  parameters, n units), flagged above the chi-square quantile of k degrees of freedom at
  ``1 - joint_alpha``;
- yield: units done / failed, passed, and per gate passed / failed;
- trend over the run order per parameter: Spearman's rho with its p-value and the
  Theil-Sen slope per 100 units; ``drift`` when p < ``drift_p``.

:func:`write_fleet_report` writes the self-contained ``report.html`` (plots as base64
PNGs, a sortable unit table linking each unit's report) and ``summary.json``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

_PARAM_RE = re.compile(r"_(fx|fy|cx|cy|t[xyz]_mm|r[xyz]_deg)$|_depth_")
WINSOR = 2.5


def _is_param(col: str) -> bool:
    return bool(_PARAM_RE.search(col))


def robust_z(values: np.ndarray, *, std_floor: float = 0.0) -> tuple[np.ndarray, dict[str, float]]:
    """(z, stats) of ``values`` (n,) float (NaN = missing): z = (x - median) / s with
    s = max(1.4826 MAD, std_floor); NaN where x is."""
    x = np.asarray(values, float)
    ok = np.isfinite(x)
    if not ok.any():
        return np.full(x.shape, np.nan), {"median": None, "mad": None, "scale": None, "n": 0}
    med = float(np.median(x[ok]))
    mad = float(np.median(np.abs(x[ok] - med)))
    s = max(1.4826 * mad, float(std_floor))
    z = np.full(x.shape, np.nan)
    if s > 0:
        z[ok] = (x[ok] - med) / s
    else:
        z[ok] = 0.0
    return z, {"median": med, "mad": mad, "scale": s, "n": int(ok.sum())}


def joint_distance(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(D2 (n,), R (k, k)) of robust z scores Z (n units, k parameters; NaN = 0)."""
    Z = np.nan_to_num(np.asarray(Z, float))
    n, k = Z.shape
    W = np.clip(Z, -WINSOR, WINSOR)
    if n >= 3:
        C = np.cov(W, rowvar=False)
        d = np.sqrt(np.clip(np.diag(C), 1e-12, None))
        R = C / np.outer(d, d)
    else:
        R = np.eye(k)
    lam = k / (n + k)
    R = (1 - lam) * R + lam * np.eye(k)
    D2 = np.einsum("ij,jk,ik->i", Z, np.linalg.inv(R), Z)
    return D2, R


def fleet_view(run_dir: str | os.PathLike, *, z_limit: float = 5.0, joint_alpha: float = 1e-4,
               drift_p: float = 1e-3) -> dict[str, Any]:
    """The fleet summary of a batch run (see the module docstring). InputError when RUN has
    no fleet.sqlite."""
    from scipy import stats as sst

    from .store import open_store

    with open_store(run_dir, must_exist=True) as store:
        rows = store.units()
        cols = [c for c in store.metric_columns() if _is_param(c)]
    done = [r for r in rows if r["status"] == "done"]
    params: dict[str, Any] = {}
    Z = np.full((len(done), len(cols)), np.nan)
    for j, c in enumerate(cols):
        x = np.array([np.nan if r.get(c) is None else float(r[c]) for r in done])
        se = [r["std"].get(c) for r in done if r.get("std") and r["std"].get(c) is not None]
        floor = float(np.median(se)) if se else 0.0
        z, st = robust_z(x, std_floor=floor)
        Z[:, j] = z
        flagged = [done[i]["id"] for i in np.flatnonzero(np.abs(np.nan_to_num(z)) > z_limit)]
        params[c] = {**st, "std_floor": floor, "flagged": flagged,
                     "min": float(np.nanmin(x)) if np.isfinite(x).any() else None,
                     "max": float(np.nanmax(x)) if np.isfinite(x).any() else None}
        seq = np.array([r["seq"] for r in done], float)
        ok = np.isfinite(x)
        if ok.sum() >= 4 and np.ptp(x[ok]) > 0:
            rho, p = sst.spearmanr(seq[ok], x[ok])
            slope = sst.theilslopes(x[ok], seq[ok])[0]
            params[c]["trend"] = {"spearman_rho": float(rho), "p_value": float(p),
                                  "slope_per_100_units": float(slope * 100), "drift": bool(p < drift_p)}
        else:
            params[c]["trend"] = None
    k = len(cols)
    joint_limit = float(sst.chi2.ppf(1 - joint_alpha, k)) if k else None
    D2 = joint_distance(Z)[0] if done and k else np.zeros(len(done))
    units = []
    by_id = {r["id"]: i for i, r in enumerate(done)}
    for r in rows:
        u = {"id": r["id"], "seq": r["seq"], "status": r["status"], "verdict": r["verdict"], "error": r["error"],
             "failed_gates": r["failed_gates"].split(",") if r.get("failed_gates") else [],
             "check_verdict": r.get("check_verdict"), "wall_s": r.get("wall_s"),
             "report": f"units/{r['id']}/report/report.html" if r["status"] == "done" else None,
             "values": {c: r.get(c) for c in cols}, "z": {}, "flags": [], "joint_d2": None, "joint_flag": False}
        if r["id"] in by_id:
            i = by_id[r["id"]]
            u["z"] = {c: (None if not np.isfinite(Z[i, j]) else float(Z[i, j])) for j, c in enumerate(cols)}
            u["flags"] = [c for j, c in enumerate(cols) if np.isfinite(Z[i, j]) and abs(Z[i, j]) > z_limit]
            u["joint_d2"] = float(D2[i])
            u["joint_flag"] = bool(joint_limit is not None and D2[i] > joint_limit)
        u["flagged"] = bool(u["flags"] or u["joint_flag"])
        units.append(u)
    gates: dict[str, dict[str, int]] = {}
    for r in done:
        for g in r.get("gates") or []:
            e = gates.setdefault(g["metric"], {"passed": 0, "failed": 0})
            e["passed" if g["passed"] else "failed"] += 1
    n_pass = sum(r["verdict"] == "pass" for r in done)
    summary = {
        "schema": "tofcal.fleet", "schema_version": 1, "run": str(run_dir),
        "options": {"z_limit": z_limit, "joint_alpha": joint_alpha, "drift_p": drift_p},
        "yield": {"units": len(rows), "done": len(done), "failed": len(rows) - len(done), "passed": n_pass,
                  "yield": n_pass / len(rows) if rows else None, "gates": gates},
        "parameters": params, "joint": {"k": k, "limit_d2": joint_limit,
                                        "flagged": [u["id"] for u in units if u["joint_flag"]]},
        "flagged": [u["id"] for u in units if u["flagged"]],
        "drift": [c for c, p in params.items() if p["trend"] and p["trend"]["drift"]],
        "units": units,
    }
    from ..formats.results import strict_jsonable

    return strict_jsonable(summary)


# --- plots --------------------------------------------------------------------------------------
def _grid(n: int, ncols: int = 4):
    from matplotlib.figure import Figure

    nrows = max(1, -(-n // ncols))
    fig = Figure(figsize=(3.0 * ncols, 2.2 * nrows), dpi=100)
    axes = [fig.add_subplot(nrows, ncols, i + 1) for i in range(n)]
    return fig, axes


def _png(fig) -> bytes:
    from ..report.plots import _png as png

    fig.tight_layout()
    return png(fig)


def fleet_plots(summary: dict[str, Any]) -> list[tuple[str, str, bytes, str]]:
    """[(key, title, png, caption)]: distributions, trends over the run order, yield per gate."""
    params = summary["parameters"]
    names = [c for c, p in params.items() if p["n"]]
    done = [u for u in summary["units"] if u["status"] == "done"]
    zl = summary["options"]["z_limit"]
    out = []
    if names and done:
        fig, axes = _grid(len(names))
        for ax, c in zip(axes, names):
            p = params[c]
            x = np.array([np.nan if u["values"].get(c) is None else u["values"][c] for u in done], float)
            flag = np.array([c in u["flags"] for u in done])
            ok = np.isfinite(x)
            ax.hist(x[ok & ~flag], bins=min(30, max(5, int(ok.sum() // 2))), color="#2f6fb5", alpha=0.8)
            for v in x[ok & flag]:
                ax.axvline(v, color="#c00", lw=1.5)
            ax.axvspan(p["median"] - zl * p["scale"], p["median"] + zl * p["scale"], color="#2f6fb5", alpha=0.08)
            ax.set_title(c, fontsize=8)
            ax.tick_params(labelsize=7)
        out.append(("distributions", "Distributions over the units", _png(fig),
                    f"histogram of the units not flagged; red lines: flagged units; band: median +- {zl:g} robust "
                    "sigma"))
        fig, axes = _grid(len(names))
        seq = np.array([u["seq"] for u in done], float)
        for ax, c in zip(axes, names):
            p = params[c]
            x = np.array([np.nan if u["values"].get(c) is None else u["values"][c] for u in done], float)
            flag = np.array([c in u["flags"] for u in done])
            ax.plot(seq[~flag], x[~flag], ".", color="#2f6fb5", ms=4)
            ax.plot(seq[flag], x[flag], "x", color="#c00", ms=6)
            ax.axhline(p["median"], color="#555", lw=0.8)
            tr = p.get("trend")
            t = f"{c}" + (f" rho {tr['spearman_rho']:+.2f}" + (" DRIFT" if tr["drift"] else "") if tr else "")
            ax.set_title(t, fontsize=8, color="#c00" if tr and tr["drift"] else "#222")
            ax.tick_params(labelsize=7)
        out.append(("trends", "Parameters over the run order", _png(fig),
                    "each unit's value against its position in the run; rho: Spearman correlation with the order"))
    gates = summary["yield"]["gates"]
    if gates:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 0.35 * len(gates) + 1.0), dpi=100)
        ax = fig.add_subplot(1, 1, 1)
        names_g = list(gates)
        ps = np.array([gates[g]["passed"] for g in names_g])
        fs = np.array([gates[g]["failed"] for g in names_g])
        ax.barh(names_g, ps, color="#3a9a50", label="passed")
        ax.barh(names_g, fs, left=ps, color="#c33", label="failed")
        ax.legend(fontsize=8)
        ax.tick_params(labelsize=8)
        out.append(("yield", "Yield per gate", _png(fig), "units that passed / failed each gate (calibrated units)"))
    return out


# --- HTML ---------------------------------------------------------------------------------------
_SORT_JS = r"""
(function(){var t=document.getElementById('units');if(!t)return;var hs=t.tHead.rows[0].cells;
for(var i=0;i<hs.length;i++){(function(i){hs[i].style.cursor='pointer';hs[i].addEventListener('click',function(){
var b=t.tBodies[0],rows=Array.prototype.slice.call(b.rows),asc=hs[i].getAttribute('data-dir')!=='asc';
rows.sort(function(a,c){var x=a.cells[i].getAttribute('data-v'),y=c.cells[i].getAttribute('data-v');
var nx=x===''?-Infinity:parseFloat(x),ny=y===''?-Infinity:parseFloat(y);var r=(!isNaN(nx)&&!isNaN(ny))?nx-ny:String(x).localeCompare(String(y));
return asc?r:-r;});for(var k=0;k<rows.length;k++){b.appendChild(rows[k]);}
for(var j=0;j<hs.length;j++){hs[j].removeAttribute('data-dir');}hs[i].setAttribute('data-dir',asc?'asc':'desc');
document.body.setAttribute('data-sorted',String(i));});})(i);}
var m=/sort=(\d+)/.exec(location.hash);if(m&&hs[+m[1]]){hs[+m[1]].click();}})();
"""


def render_fleet_html(summary: dict[str, Any], plots: list[tuple[str, str, bytes, str]]) -> str:
    """The self-contained fleet page (the unit report's style and self-check script)."""
    import base64

    from ..report.html import _CSS, _SCRIPT_BODY, _SCRIPT_HEAD, _e

    y = summary["yield"]
    params = summary["parameters"]
    cols = [c for c, p in params.items() if p["n"]]
    parts = ["<h1>tofcal fleet report</h1>",
             f'<p class="meta">run: {_e(summary["run"])} &middot; {y["units"]} units: {y["done"]} calibrated, '
             f'{y["failed"]} failed, {y["passed"]} passed all gates (yield '
             f'{100 * (y["yield"] or 0):.1f} %) &middot; flagged as outliers: {len(summary["flagged"])}</p>']
    if summary["drift"]:
        parts.append(f'<p class="verdict-fail">drift over the run order: {_e(", ".join(summary["drift"]))}</p>')
    # unit table
    head = ["unit", "#", "status", "verdict", "failed gates", "outlier flags", "joint D2"] + cols
    rows = []
    for u in summary["units"]:
        cls = "bad" if (u["status"] == "failed" or u["verdict"] == "fail" or u["flagged"]) else "good"
        link = (f'<a href="{_e(u["report"])}">{_e(u["id"])}</a>' if u["report"] else _e(u["id"]))
        cells = [(u["id"], link), (u["seq"], _e(u["seq"])), (u["status"], _e(u["status"])),
                 (u["verdict"] or "", _e(u["verdict"] or "-")),
                 (",".join(u["failed_gates"]) or (u["error"] or ""), _e(", ".join(u["failed_gates"]) or
                                                                         (u["error"] or ""))),
                 (len(u["flags"]) + u["joint_flag"], _e(", ".join(u["flags"] + (["joint"] if u["joint_flag"]
                                                                                 else [])))),
                 ("" if u["joint_d2"] is None else u["joint_d2"],
                  "-" if u["joint_d2"] is None else f'{u["joint_d2"]:.1f}')]
        for c in cols:
            v, z = u["values"].get(c), (u["z"] or {}).get(c)
            txt = "-" if v is None else f"{v:.4g}"
            style = ' style="color:#c00;font-weight:bold"' if c in u["flags"] else ""
            cells.append(("" if v is None else v, f'<span{style} title="z {z:.2f}">{txt}</span>'
                          if z is not None else txt))
        rows.append(f'<tr class="{cls}" id="u-{_e(u["id"])}">' + "".join(
            f'<td data-v="{_e(v)}">{h}</td>' for v, h in cells) + "</tr>")
    table = ('<table id="units"><thead><tr>' + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr></thead><tbody>"
             + "".join(rows) + "</tbody></table>")
    parts.append("<h2>Units</h2><div class=\"caption\">click a column to sort; red: failed, did not pass, or "
                 "an outlier; a unit's id links to its report</div>" + table)
    # parameters
    prow = []
    for c in cols:
        p = params[c]
        tr = p.get("trend") or {}
        prow.append("<tr>" + "".join(f"<td>{_e(x)}</td>" for x in (
            c, f"{p['median']:.6g}", f"{p['mad']:.3g}", f"{p['scale']:.3g}", f"{p['std_floor']:.3g}",
            ", ".join(p["flagged"]) or "-", f"{tr['spearman_rho']:+.2f}" if tr else "-",
            f"{tr['p_value']:.2g}" if tr else "-", f"{tr['slope_per_100_units']:+.3g}" if tr else "-")) + "</tr>")
    parts.append("<h2>Parameters</h2><table id=\"params\"><thead><tr>" + "".join(f"<th>{h}</th>" for h in (
        "parameter", "median", "MAD", "robust sigma", "std floor", f"|z| > {summary['options']['z_limit']:g}",
        "rho (order)", "p", "slope / 100 units")) + "</tr></thead><tbody>" + "".join(prow) + "</tbody></table>"
        + f'<div class="caption">joint: robust Mahalanobis D2 over {summary["joint"]["k"]} parameters, limit '
        f'{(summary["joint"]["limit_d2"] or 0):.1f}; flagged: {_e(", ".join(summary["joint"]["flagged"]) or "-")}'
        "</div>")
    grow = "".join(f"<tr><td>{_e(g)}</td><td>{v['passed']}</td><td>{v['failed']}</td></tr>"
                   for g, v in y["gates"].items())
    if grow:
        parts.append("<h2>Yield per gate</h2><table id=\"yield\"><thead><tr><th>gate</th><th>passed</th>"
                     f"<th>failed</th></tr></thead><tbody>{grow}</tbody></table>")
    if plots:
        figs = "".join(f'<figure id="plot-{_e(k)}" class="wide"><img alt="{_e(t)}" src="data:image/png;base64,'
                       f'{base64.b64encode(png).decode("ascii")}"><figcaption><b>{_e(t)}</b>. {_e(cap)}</figcaption>'
                       "</figure>" for k, t, png, cap in plots)
        parts.append(f'<h2>Plots</h2><div class="plots">{figs}</div>')
    body = "\n".join(parts)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>tofcal fleet report"
            f"</title><style>{_CSS}</style><script>{_SCRIPT_HEAD}</script></head>\n<body>\n{body}\n"
            f"<script>{_SORT_JS}</script><script>{_SCRIPT_BODY}</script>\n</body></html>\n")


def write_fleet_report(run_dir: str | os.PathLike, out: str | os.PathLike | None = None, *,
                       z_limit: float = 5.0) -> tuple[dict[str, Any], list[Path]]:
    """(summary, [report.html, summary.json]) written next to ``out`` (default RUN/report.html)."""
    from ..formats.results import write_json_atomic, write_text_atomic

    run_dir = Path(run_dir)
    html_path = Path(out) if out is not None else run_dir / "report.html"
    if html_path.is_dir():
        raise InputError(f"{html_path}: is a folder; give the report's file name")
    summary = fleet_view(run_dir, z_limit=z_limit)
    if html_path.parent.resolve() != run_dir.resolve():  # unit links relative to the page
        rel = os.path.relpath(run_dir.resolve(), html_path.parent.resolve())
        for u in summary["units"]:
            if u["report"]:
                u["report"] = f"{rel}/{u['report']}"
    html = render_fleet_html(summary, fleet_plots(summary))
    return summary, [write_text_atomic(html_path, html), write_json_atomic(html_path.parent / "summary.json", summary)]
