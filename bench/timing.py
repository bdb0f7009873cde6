"""Wall time per stage (detect, solve, report) and end to end, against the OpenCV-only
pipeline on the same set, and how it grows with the number of views and the ToF size.

The stage times come from the accuracy runs (:func:`bench.accuracy.evaluate_set` times the
detection stage and every solve on the set it scores); :func:`report_stage` times what
``tofcal report calib.json -o DIR`` does in-process (summary, plots, HTML). The OpenCV-only
pipeline's time includes its own detection (that is what its user runs).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .common import summarize


def report_stage(calib: dict[str, Any], *, capture_root: Path, out_dir: Path) -> dict[str, Any]:
    """Time build_summary + make_plots + write_report_dir (the `tofcal report` library calls)."""
    from tofcal.report import build_summary
    from tofcal.report.html import write_report_dir
    from tofcal.report.plots import make_plots

    # module imports are outside the timed stages on both sides (the OpenCV-only
    # pipeline's cv2 is imported before it is timed too): matplotlib's here
    import matplotlib.figure  # noqa: F401
    from matplotlib.backends import backend_agg  # noqa: F401
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401

    t: dict[str, float] = {}
    t0 = time.perf_counter()
    summary = build_summary(calib, source="bench")
    t["summary"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    plots, notes = make_plots(calib, root=capture_root)
    t["plots"] = time.perf_counter() - t1
    summary["notes"] = list(summary.get("notes", [])) + notes
    t2 = time.perf_counter()
    write_report_dir(out_dir, summary, plots, force=True)
    t["write"] = time.perf_counter() - t2
    t["total"] = time.perf_counter() - t0
    t["n_plots"] = len(plots)
    return t


def end_to_end(row: dict[str, Any], report_s: float | None) -> dict[str, Any]:
    """tofcal detect + joint solve (with depth) + report vs the OpenCV-only pipeline, one set."""
    ts = row["times_s"]
    stages = {"detect": ts.get("detect"), "solve": ts.get("solve_tofcal_depth"), "report": report_s}
    total = sum(v for v in stages.values() if v is not None) if all(v is not None for v in stages.values()) else None
    # the faster OpenCV-only variant that produced a calibration (the conservative choice)
    cvs = {m: ts.get(f"solve_{m}") for m in ("opencv", "opencv_flags") if row["stereo"].get(m, {}).get("ok")}
    cv = min(cvs.values()) if cvs else None
    without = (stages["detect"] + stages["solve"]) if (stages["detect"] and stages["solve"]) else None
    return {"set": row["set"], "config": row["config"], "stages_s": stages, "tofcal_total_s": total,
            "opencv_total_s": cv, "opencv_variant": min(cvs, key=cvs.get) if cvs else None,
            "opencv_variants_s": cvs, "ratio": (total / cv) if (total and cv) else None,
            "tofcal_without_report_s": without,
            # `tofcal calibrate stereo` is detect + solve (+ writing calib.json): it makes no report,
            # and neither does the OpenCV-only pipeline (issue 16's end-to-end ratio)
            "calibrate_ratio": (without / cv) if (without and cv) else None}


def scaling(rows: list[dict[str, Any]], *, key: str) -> list[dict[str, Any]]:
    """Stage times of rows that differ in ``key`` ("n_views" or "tof_size"), sorted by it."""
    out = []
    for r in rows:
        ts = r["times_s"]
        n = r["config"]["n_views"]
        out.append({
            key: r["config"][key], "n_views": n,
            "detect_s": ts.get("detect"), "detect_per_view_s": ts.get("detect") / n if ts.get("detect") else None,
            "solve_depth_s": ts.get("solve_tofcal_depth"), "solve_nodepth_s": ts.get("solve_tofcal_nodepth"),
            "opencv_s": ts.get("solve_opencv"), "opencv_flags_s": ts.get("solve_opencv_flags"),
        })
    return sorted(out, key=lambda e: (e[key] if key == "n_views" else e[key][0] * e[key][1]))


def growth(points: list[dict[str, Any]], *, x: str, y: str) -> float | None:
    """y(last) / y(first) over the sorted points (None when missing)."""
    pts = [p for p in points if p.get(y)]
    if len(pts) < 2:
        return None
    return pts[-1][y] / pts[0][y]


def stage_table(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean stage times per method over rows (for the wall-time table)."""
    keys = sorted({k for r in rows for k in r["times_s"]})
    return {k: summarize(r["times_s"].get(k) for r in rows) for k in keys}
