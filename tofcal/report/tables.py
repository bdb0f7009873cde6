"""The report's tables as plain data, rendered to the terminal (rich), HTML and Markdown.

One builder (:func:`report_tables`) turns a summary (:func:`tofcal.report.stats.summarize`)
plus baseline comparisons and gate results into :class:`Table` objects, so the terminal,
``report.html`` and ``report.md`` show the same numbers. Conventions: docs/report.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

CONVENTIONS_NOTE = (
    "rms: OpenCV (sqrt of the mean squared point distance; cv2.stereoCalibrate's RMS pools the "
    "points of both cameras, as the 'stereo' row does). mean: MATLAB MeanReprojectionError (mean "
    "Euclidean distance). std x/y: Bouguet toolbox 'pixel error' (per-axis std of the residuals).")


@dataclass
class Table:
    """A titled table of strings; ``styles`` marks rows ('bad', 'dim', 'good', '')."""

    key: str
    title: str
    headers: list[str]
    rows: list[list[str]] = field(default_factory=list)
    styles: list[str] = field(default_factory=list)
    note: str = ""

    def add(self, row: list[str], style: str = "") -> None:
        self.rows.append(row)
        self.styles.append(style)


def fmt(x: Any, digits: int = 4) -> str:
    """A number for a table: '-' for None/NaN, else ``digits`` significant figures."""
    if x is None:
        return "-"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return "-"
    if v == 0:
        return "0"
    if 1e-4 <= abs(v) < 1e6:
        dec = max(0, digits - 1 - int(math.floor(math.log10(abs(v)))))
        return f"{v:.{dec}f}"
    return f"{v:.{digits - 1}e}"


def fmt_se(value: Any, se: Any) -> str:
    """``value +- SE`` as MATLAB displays it: SE to 2 significant figures, value to the same place."""
    if value is None:
        return "-"
    v = float(value)
    if se is None or not math.isfinite(float(se)):
        return fmt(v, 6)
    s = float(se)
    if s == 0:
        return f"{fmt(v, 6)} (fixed)"
    dec = min(12, max(0, 1 - int(math.floor(math.log10(abs(s))))))
    return f"{v:.{dec}f} +- {s:.{dec}f}"


def _err_row(label: str, e: dict[str, Any]) -> list[str]:
    sx, sy = (e.get("std_xy_px") or [None, None])[:2]
    n_views = e.get("n_views")
    views = "-" if n_views in (None, "-") else f"{n_views - e.get('n_excluded', 0)}/{n_views}"
    return [label, fmt(e.get("rms_px"), 3), fmt(e.get("mean_px"), 3), fmt(sx, 3), fmt(sy, 3),
            fmt(e.get("median_px"), 3), fmt(e.get("p95_px"), 3), fmt(e.get("max_px"), 3),
            str(e.get("n_points", 0)), views]


def error_table(summary: dict[str, Any]) -> Table:
    t = Table("errors", "Reprojection error (px), every convention",
              ["camera", "rms", "mean", "std x", "std y", "median", "p95", "max", "points", "views"],
              note=CONVENTIONS_NOTE + " views: used/total.")
    sources = set()
    for name, cam in summary["cameras"].items():
        t.add(_err_row(name, cam["errors"]))
        sources.add(cam["errors"].get("from"))
    st = summary.get("stereo")
    if st:
        t.add(_err_row("stereo", {**st, "n_views": "-"}))
    rig = (summary.get("rig") or {}).get("errors")
    if rig:
        t.add(_err_row("rig (all cameras)", {**rig, "n_views": "-"}))
    if sources - {"residuals"}:
        t.note += (" '-': needs the results file's 'residuals' section (rms and mean then come from the "
                   "per-view entries).")
    return t


def per_view_tables(summary: dict[str, Any]) -> list[Table]:
    out = []
    for name, cam in summary["cameras"].items():
        if not cam["per_view"]:
            continue
        t = Table(f"per_view_{name}", f"Per view: {name}",
                  ["view", "rms px", "mean px", "median px", "max px", "points", "status"])
        for r in cam["per_view"]:
            status = (f"EXCLUDED: {r['reason'] or 'excluded'}" if r["excluded"] else
                      f"used, {r['n_rejected']} corner(s) rejected" if r.get("n_rejected") else "used")
            t.add([r["view"], fmt(r["rms_px"]), fmt(r["mean_px"]), fmt(r.get("median_px")),
                   fmt(r.get("max_px")), str(r["n_points"]), status], "bad" if r["excluded"] else "")
        out.append(t)
    return out


def depth_view_table(summary: dict[str, Any], camera: str | None = None) -> Table | None:
    """Per-view depth residuals: the v1 ToF camera's, or (``camera``) a rig's ToF camera's."""
    if camera is None:
        rows = summary.get("depth_per_view") or []
        key, title = "per_view_depth", "Per view: depth residuals (mm)"
    else:
        rows = summary["rig"]["depth"][camera].get("per_view") or []
        key, title = f"per_view_depth_{camera}", f"Per view: depth residuals of {camera} (mm)"
    if not rows:
        return None
    t = Table(key, title,
              ["view", "rms mm", "mean mm", "samples", "plane fit rms mm"],
              note="depth residual: measured - predicted depth of the board plane; plane fit: a plane "
                   "fitted to the view's depth points alone.")
    for r in rows:
        t.add([r["view"], fmt(r["rms_mm"]), fmt(r["mean_mm"]), str(r["n_samples"]), fmt(r["plane_rms_mm"])])
    return t


def param_table(summary: dict[str, Any]) -> Table:
    t = Table("params", "Intrinsics (value +- standard error)", ["camera", "parameter", "value +- SE", "unit"])
    for name, cam in summary["cameras"].items():
        w, h = cam["image_size"]
        t.add([name, "image size", f"{w} x {h}", "px"], "dim")
        if cam.get("kind"):  # a rig's camera
            t.add([name, "kind, lens model", f"{cam['kind']}, {cam.get('lens_model') or '-'}", ""], "dim")
        for p in cam["params"]:
            t.add([name, p["name"], fmt_se(p["value"], p["se"]), p["unit"]])
    return t


def extrinsics_table(summary: dict[str, Any]) -> Table | None:
    ext = summary.get("extrinsics")
    if not ext:
        return None
    t = Table("extrinsics", "Extrinsics ToF -> RGB (X_rgb = R X_tof + t)", ["parameter", "value +- SE", "unit"],
              note="r = Rodrigues vector of R in degrees; t in mm.")
    for p in ext["params"]:
        t.add([p["name"], fmt_se(p["value"], p["se"]), p["unit"]])
    t.add(["rotation angle", fmt(ext["rotation_angle_deg"]), "deg"], "dim")
    t.add(["|t|", fmt(ext["t_norm_mm"]), "mm"], "dim")
    return t


def rig_extrinsics_table(summary: dict[str, Any]) -> Table | None:
    """A rig: every camera's pose to the reference, one row per pair (reference <- camera)."""
    rig = summary.get("rig")
    if not rig or not rig["extrinsics"]:
        return None
    ref = rig["reference"]
    t = Table("extrinsics_rig", f"Extrinsics to the reference camera {ref} (X_{ref} = R X_camera + t), "
                                "value +- SE",
              ["pair", "tx mm", "ty mm", "tz mm", "|t| mm", "rotation deg", "rx deg", "ry deg", "rz deg"],
              note="rotation: the angle of R, its SE the solve's std_rotation_deg; r = Rodrigues vector of R "
                   "in degrees; t in mm.")
    for name, e in rig["extrinsics"].items():
        p = {q["name"]: q for q in e["params"]}
        t.add([f"{name} -> {ref}", *(fmt_se(p[k]["value"], p[k]["se"]) for k in ("tx_mm", "ty_mm", "tz_mm")),
               fmt(e["t_norm_mm"]), fmt_se(e["rotation_angle_deg"], e.get("rotation_angle_se_deg")),
               *(fmt_se(p[k]["value"], p[k]["se"]) for k in ("rx_deg", "ry_deg", "rz_deg"))])
    return t


def relative_table(summary: dict[str, Any]) -> Table | None:
    """A rig: the transforms between every two non-reference cameras, derived from their poses."""
    rows = (summary.get("rig") or {}).get("relative") or []
    if not rows:
        return None
    t = Table("relative", "Between the other cameras (derived from the extrinsics; X_to = R X_from + t)",
              ["pair", "tx mm", "ty mm", "tz mm", "|t| mm", "rotation deg"],
              note="Composed from both cameras' extrinsics to the reference; no standard errors (they need the "
                   "joint covariance of the two poses).")
    for r in rows:
        t.add([f"{r['from']} -> {r['to']}", *(fmt(v) for v in r["t_mm"]), fmt(r["t_norm_mm"]),
               fmt(r["rotation_angle_deg"])])
    return t


def depth_table(summary: dict[str, Any], camera: str | None = None) -> Table | None:
    """The depth model and residuals: the v1 ToF camera's, or (``camera``) a rig's ToF camera's."""
    d = summary.get("depth") if camera is None else summary["rig"]["depth"].get(camera)
    if not d:
        return None
    of = "" if camera is None else f" of {camera}"
    t = Table("depth" if camera is None else f"depth_{camera}",
              f"Depth model{of} ({d.get('kind') or '-'}, depth kind {d.get('depth_kind') or '-'})",
              ["quantity", "value", "unit"], note=d.get("formula") or "z = scale * z_measured + offset_mm")
    if not d.get("estimated", True):
        t.add(["depth model", "not estimated (calibrated without depth residuals): identity", ""], "dim")
    else:
        for p in d["params"]:
            t.add([p["name"], fmt_se(p["value"], p["se"]), p["unit"]])
    if d.get("valid_range_mm"):
        lo, hi = d["valid_range_mm"]
        t.add(["valid range", f"{fmt(lo)} .. {fmt(hi)}", "mm"])
    t.add(["depth-to-plane residual rms", fmt(d.get("residual_rms_mm")), "mm"])
    for k, label in (("residual_mean_mm", "residual mean"), ("residual_p95_abs_mm", "|residual| p95"),
                     ("residual_max_abs_mm", "|residual| max")):
        if d.get(k) is not None:
            t.add([label, fmt(d[k]), "mm"])
    if d.get("n_samples"):
        t.add(["samples", str(d["n_samples"]), ""], "dim")
    return t


def comparison_tables(comparisons: list[dict[str, Any]]) -> list[Table]:
    out = []
    for i, c in enumerate(comparisons):
        t = Table(f"baseline_{i}", f"Against baseline {c['label']} ({c.get('source_format', '?')})",
                  ["quantity", "ours", "baseline", "diff", "SE", "diff/SE"],
                  note="diff = ours - baseline; SE = sqrt(se_ours^2 + se_baseline^2) from the standard errors "
                       "that exist ('-': none). proj_px: max projection difference over the image (proj_cov_px: inside the region our board points covered); r_deg: angle "
                       "between the rotations; t_mm: |t_ours - t_baseline|.")
        for r in c["rows"]:
            z = r.get("diff_in_se")
            style = "bad" if z is not None and abs(z) > 3 else ""
            t.add([r.get("key", r["quantity"]), fmt(r["ours"], 6), fmt(r["baseline"], 6), fmt(r.get("diff")),
                   fmt(r.get("se_combined"), 2), fmt(z, 3)], style)
        if c.get("notes"):
            t.note += " " + " ".join(c["notes"])
        out.append(t)
    return out


def gate_table(gates: list[dict[str, Any]]) -> Table | None:
    if not gates:
        return None
    t = Table("gates", "Regression gates", ["gate", "metric", "ours", "baseline", "change", "limit", "result", "note"])
    for g in gates:
        t.add([g["gate"], g["metric"], fmt(g.get("ours"), 6), fmt(g.get("baseline"), 6), g.get("change_text", "-"),
               g.get("limit_text", "-"), "PASS" if g["passed"] else "FAIL", g.get("note", "")],
              "good" if g["passed"] else "bad")
    return t


def report_tables(summary: dict[str, Any]) -> list[Table]:
    """Every table of the report, in display order."""
    tofs = list((summary.get("rig") or {}).get("depth") or {})
    tables: list[Table | None] = [error_table(summary), *per_view_tables(summary), depth_view_table(summary),
                                  *(depth_view_table(summary, c) for c in tofs),
                                  param_table(summary),
                                  extrinsics_table(summary), rig_extrinsics_table(summary), relative_table(summary),
                                  depth_table(summary), *(depth_table(summary, c) for c in tofs),
                                  *comparison_tables(summary.get("comparisons", [])),
                                  gate_table(summary.get("gates", [])),
                                  *validation_tables(summary.get("validation"))]
    return [t for t in tables if t is not None]


_RICH_STYLE = {"bad": "red", "good": "green", "dim": "dim", "": ""}


def print_tables(console: Any, tables: list[Table], *, notes: list[str] = ()) -> None:
    """Print tables with rich on ``console`` (stdout in the CLI)."""
    from rich import box
    from rich.measure import Measurement
    from rich.table import Table as RichTable

    for t in tables:
        rt = RichTable(title=t.title, title_justify="left", caption=t.note or None, caption_justify="left",
                       box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
        for i, h in enumerate(t.headers):
            rt.add_column(h, justify="left" if i == 0 or not t.rows else "right", overflow="fold")
        for row, style in zip(t.rows, t.styles):
            rt.add_row(*row, style=_RICH_STYLE.get(style, ""))
        target = console
        if not console.is_terminal:  # a pipe or file: never wrap cells, let lines be long
            width = Measurement.get(console, console.options.update_width(4000), rt).maximum
            if width > console.width:
                from rich.console import Console

                target = Console(file=console.file, width=width, highlight=False, color_system=None)
        target.print(rt)
    for n in notes:
        console.print(f"note: {n}", markup=False)


def markdown_table(t: Table) -> str:
    """A GitHub-flavoured Markdown table with its title and note."""
    esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
    lines = [f"### {t.title}", "", "| " + " | ".join(map(esc, t.headers)) + " |",
             "|" + "|".join("---" for _ in t.headers) + "|"]
    lines += ["| " + " | ".join(map(esc, r)) + " |" for r in t.rows]
    if t.note:
        lines += ["", f"_{t.note}_"]
    return "\n".join(lines) + "\n"


# --- validation on views the solve never saw (tofcal validate, calibrate --holdout/--folds) ---------
def validation_tables(v: dict[str, Any] | None, *, per_view: bool = True) -> list[Table]:
    """Tables of a validation dict (tofcal.check.validate.ValidationResult.to_dict()): the
    transfer and depth summaries, and (``per_view``) one row per view."""
    if not v:
        return []
    where = "in-sample (the calibration used these views: optimistic)" if v.get("in_sample") else \
        "views the calibration did not use"
    out: list[Table] = []
    t = Table("validation", f"Validation: predicted from the other camera ({len(v.get('views') or [])} views, {where})",
              ["direction", "views", "points", "rms px", "median px", "median view rms px", "worst view"])
    for s in v.get("transfer") or []:
        t.add([f"{s['src']} -> {s['dst']}", str(s["n_views"]), str(s["n_points"]), f"{s['rms_px']:.3f}",
               f"{s['median_px']:.3f}", f"{s['median_view_rms_px']:.3f}",
               f"{s['worst_view']} ({s['worst_rms_px']:.2f} px)"])
    t.note = ("board pose from the source camera's corners (PnP), moved with the extrinsics, projected into the "
              "destination camera against its detected corners")
    out.append(t)
    if v.get("depth"):
        t = Table("validation_depth", "Validation: board plane along each ToF ray vs the corrected measured depth",
                  ["pose from", "ToF", "views", "samples", "median |res| mm", "bias mm", "rms mm"])
        for s in v["depth"]:
            t.add([s["src"] + (" (own IR pose)" if s.get("own_pose") else ""), s["tof"], str(s["n_views"]),
                   str(s["n_samples"]), f"{s['median_abs_mm']:.2f}", f"{s['bias_mm']:+.2f}", f"{s['rms_mm']:.2f}"])
        t.note = "bias = median of corrected measured depth - predicted plane depth"
        out.append(t)
    if per_view and v.get("transfer_views"):
        dirs = list(dict.fromkeys((r["src"], r["dst"]) for r in v["transfer_views"]))
        dsrc = list(dict.fromkeys((r["src"], r["tof"]) for r in v.get("depth_views") or [] if r["src"] != r["tof"]))
        t = Table("validation_views", "Validation per view",
                  ["view", *(f"{a}->{b} rms px" for a, b in dirs),
                   *(f"depth {b} from {a} median|bias mm" for a, b in dsrc)])
        by = {(r["view"], r["src"], r["dst"]): r for r in v["transfer_views"]}
        dby = {(r["view"], r["src"], r["tof"]): r for r in v.get("depth_views") or []}
        worst = {k: sorted(r["rms_px"] for r in v["transfer_views"] if (r["src"], r["dst"]) == k) for k in dirs}
        for view in v.get("views") or []:
            cells, bad = [view], False
            for k in dirs:
                r = by.get((view, *k))
                cells.append("-" if r is None else f"{r['rms_px']:.3f}")
                med = worst[k][len(worst[k]) // 2] if worst[k] else 0.0
                bad |= r is not None and r["rms_px"] > 3.0 * med and r["rms_px"] > 0.5
            for k in dsrc:
                r = dby.get((view, *k))
                cells.append("-" if r is None else f"{r['median_abs_mm']:.2f} | {r['bias_mm']:+.2f}")
            t.add(cells, "bad" if bad else "")
        t.note = "red: a view more than 3x the median view of its direction (and > 0.5 px): unsynchronized or moved?"
        out.append(t)
    return out
