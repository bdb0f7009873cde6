"""Accuracy against ground truth on synthetic rigs, for every method on the same inputs.

:func:`evaluate_set` runs, on one synthetic capture set: the detection stage (timed), the
tofcal joint solve with and without depth residuals and with pitch-matched RGB corners,
the OpenCV-only pipeline (own detection) and the OpenCV solvers on tofcal's detections,
and the single-camera intrinsics of tofcal, OpenCV and mrcal on the same detections; each
result is compared with truth.json (tofcal.report.truth). :func:`aggregate` turns the rows
of several seeds into mean / spread per (config, method, metric).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from . import solvers
from .common import detection_points, log, read_truth, set_dir, summarize

#: the stereo methods, in table order: key -> label
STEREO_METHODS = {
    "tofcal_depth": "tofcal joint, depth residuals",
    "tofcal_nodepth": "tofcal joint, --no-depth",
    "tofcal_pitch": "tofcal joint + depth, pitch-matched RGB",
    "opencv": "OpenCV-only pipeline",
    "opencv_flags": "OpenCV-only, SB flags searched per image",
    "opencv_on_tofcal_det": "OpenCV solvers on tofcal detections",
}
#: the OpenCV-only variants the headline compares with (the lower error of the two)
OPENCV_VARIANTS = ("opencv", "opencv_flags")
SINGLE_METHODS = {"tofcal": "tofcal calibrate_single", "opencv": "cv2.calibrateCamera",
                  "mrcal": "mrcal.optimize"}


def flatten_errors(cmp: dict[str, Any]) -> dict[str, float]:
    """compare_to_truth output -> flat {metric: |error|} (signed parts kept as *_signed)."""
    out: dict[str, float] = {}
    for k in ("t_err_mm", "r_err_deg", "depth_err_mm"):
        if cmp.get(k) is not None:
            out[k] = float(cmp[k])
    for cam, e in cmp.get("cameras", {}).items():
        for k in ("fx_pct", "fy_pct", "cx_px", "cy_px"):
            out[f"{cam}_{k}"] = abs(float(e[k]))
            out[f"{cam}_{k}_signed"] = float(e[k])
        out[f"{cam}_pp_px"] = float(np.hypot(e["cx_px"], e["cy_px"]))
        out[f"{cam}_proj_max_px"] = float(e["proj_max_px"])
        if "proj_cov_max_px" in e:
            out[f"{cam}_proj_cov_max_px"] = float(e["proj_cov_max_px"])
    if "t_err_xyz_mm" in cmp:
        for a, v in zip("xyz", cmp["t_err_xyz_mm"]):
            out[f"t_err_{a}_mm_signed"] = float(v)
    return out


def _estimates(calib: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """(estimate - truth, predicted std) per scalar parameter, for the efficiency check."""
    from tofcal.geometry import rvec_from_R

    out: dict[str, Any] = {}
    for cam in ("rgb", "tof"):
        c, t = calib["cameras"].get(cam), truth["cameras"].get(cam)
        if not c or not t or "std" not in c:
            continue
        for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            out[f"{cam}_{name}"] = (c["K"][i][j] - t["K"][i][j], c["std"][name])
    e, te = calib["extrinsics"]["tof_to_rgb"], truth["extrinsics"]["tof_to_rgb"]
    if "std" in e:
        dr = rvec_from_R(np.asarray(e["R"])) - rvec_from_R(np.asarray(te["R"]))
        for k, a in enumerate("xyz"):
            out[f"t_{a}"] = (e["t_mm"][k] - te["t_mm"][k], e["std"]["t_mm"][k])
            out[f"rvec_{a}"] = (float(dr[k]), e["std"]["rvec"][k])
    dm, tdm = calib.get("depth_model", {}), truth.get("depth_model", {})
    if dm.get("estimated") and dm.get("std"):
        for k in ("scale", "offset_mm"):
            if k in dm and k in tdm and dm["std"].get(k):
                out[f"depth_{k}"] = (dm[k] - tdm[k], dm["std"][k])
    return {k: [float(a), float(b)] for k, (a, b) in out.items() if b and np.isfinite(b) and b > 0}


def evaluate_set(cfg, *, methods: tuple[str, ...] = tuple(STEREO_METHODS), singles: bool = True,
                 jobs: int | None = None, keep: dict | None = None) -> dict[str, Any]:
    """Run every method on the synthetic set of ``cfg``; errors against its truth.

    keep : when a dict, the capture set, detections and tofcal results are stored in it
    (for the timing / memory sections to reuse without detecting again).
    """
    from tofcal.board import Board
    from tofcal.capture import load_capture_set
    from tofcal.detect.stage import detect_set
    from tofcal.report.truth import camera_errors, compare_to_truth

    from .detection import detection_stats

    folder = set_dir(cfg)
    truth = read_truth(folder)
    cs = load_capture_set(folder)
    board = Board.parse(cfg.board)
    row: dict[str, Any] = {"config": {"board": cfg.board, "seed": cfg.seed, "n_views": cfg.n_views,
                                      "rgb_size": list(cfg.rgb_size), "tof_size": list(cfg.tof_size)},
                           "set": str(folder), "times_s": {}, "stereo": {}, "single": {}}
    log(f"set {folder.parent.name}/{folder.name}: detecting ({cfg.n_views} views)")
    t0 = time.perf_counter()
    ds = detect_set(cs, board, jobs=jobs, progress=False)
    row["times_s"]["detect"] = time.perf_counter() - t0
    row["detection"] = detection_stats(ds, truth, board)

    results: dict[str, Any] = {}
    if "tofcal_depth" in methods or "tofcal_pitch" in methods:
        results["tofcal_depth"] = solvers.tofcal_stereo(cs, ds, board, use_depth=True)
    if "tofcal_nodepth" in methods:
        results["tofcal_nodepth"] = solvers.tofcal_stereo(cs, ds, board, use_depth=False)
    if "tofcal_pitch" in methods and board.kind == "checkerboard":
        prior = results["tofcal_depth"].get("result") or (results.get("tofcal_nodepth") or {}).get("result")
        if prior is not None:
            results["tofcal_pitch"] = solvers.tofcal_stereo_pitch(cs, ds, board, prior=prior)
        else:
            results["tofcal_pitch"] = {"ok": False, "error": "no first calibration for the pitch scale",
                                       "time_s": 0.0}
    if board.kind == "checkerboard":
        if "opencv" in methods:
            results["opencv"] = solvers.opencv_pipeline(cs, board)
        if "opencv_flags" in methods:
            results["opencv_flags"] = solvers.opencv_pipeline_flag_search(cs, board)
        if "opencv_on_tofcal_det" in methods:
            results["opencv_on_tofcal_det"] = solvers.opencv_pipeline(
                cs, board, rgb_points=detection_points(ds, "rgb"), ir_points=detection_points(ds, "ir"))
    else:
        for m in ("opencv", "opencv_flags", "opencv_on_tofcal_det"):
            if m in methods:
                results[m] = {"ok": False, "error": "the OpenCV-only pipeline handles checkerboards only",
                              "time_s": 0.0, "not_applicable": True}
    for m, r in results.items():
        if m not in methods:
            continue
        entry = {k: v for k, v in r.items() if k not in ("calib", "result")}
        if r.get("ok"):
            cmp = compare_to_truth(r["calib"], truth)
            entry["errors"] = flatten_errors(cmp)
            entry["estimates"] = _estimates(r["calib"], truth)
        row["stereo"][m] = entry
        row["times_s"][f"solve_{m}"] = r.get("time_s")
    if singles:
        for cam_det, cam_truth in (("rgb", "rgb"), ("ir", "tof")):
            row["single"][cam_truth] = {}
            for m, fn in (("tofcal", solvers.single_tofcal), ("opencv", solvers.single_opencv),
                          ("mrcal", solvers.single_mrcal)):
                r = fn(ds, cam_det, board)
                if r.get("ok"):
                    r["errors"] = camera_errors(r["camera"], truth["cameras"][cam_truth])
                row["single"][cam_truth][m] = r
    if keep is not None:
        keep.update({"cs": cs, "ds": ds, "board": board, "truth": truth, "folder": folder,
                     "results": results})
    ok = {m: r.get("ok") for m, r in results.items()}
    log(f"  detect {row['times_s']['detect']:.1f} s; methods ok: {ok}")
    return row


def config_label(c: dict[str, Any]) -> str:
    kind = c["board"].split(":", 1)[0]
    return f"{kind} tof{c['tof_size'][0]}x{c['tof_size'][1]} {c['n_views']}v"


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """{config label: {"seeds": [...], "stereo": {method: {metric: summary}}, "single": ...}}."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(config_label(r["config"]), []).append(r)
    out: dict[str, Any] = {}
    for label, rs in groups.items():
        g: dict[str, Any] = {"config": {k: v for k, v in rs[0]["config"].items() if k != "seed"},
                             "seeds": [r["config"]["seed"] for r in rs], "stereo": {}, "single": {}}
        methods = {m for r in rs for m in r["stereo"]}
        for m in [m for m in STEREO_METHODS if m in methods]:
            ok = [r["stereo"][m] for r in rs if r["stereo"].get(m, {}).get("ok")]
            failed = [r["stereo"][m].get("error") for r in rs if m in r["stereo"] and not r["stereo"][m].get("ok")]
            keys = sorted({k for e in ok for k in e.get("errors", {})})
            na = all(r["stereo"][m].get("not_applicable") for r in rs if m in r["stereo"])
            g["stereo"][m] = {"n_ok": len(ok), "n_failed": len(failed), "errors_failed": failed, "not_applicable": na,
                              "metrics": {k: summarize(e["errors"].get(k) for e in ok) for k in keys},
                              "time_s": summarize(e.get("time_s") for e in ok),
                              "ir_views": summarize(e.get("n_views", {}).get("tof") for e in ok)}
        for cam in ("rgb", "tof"):
            g["single"][cam] = {}
            for m in SINGLE_METHODS:
                ok = [r["single"][cam][m] for r in rs if r.get("single", {}).get(cam, {}).get(m, {}).get("ok")]
                if not ok:
                    continue
                g["single"][cam][m] = {
                    "n_ok": len(ok),
                    "metrics": {k: summarize(abs(e["errors"][k]) for e in ok)
                                for k in ("fx_pct", "fy_pct", "cx_px", "cy_px", "proj_max_px")},
                    "time_s": summarize(e["time_s"] for e in ok),
                    "rms_px": summarize(e.get("rms_px") for e in ok)}
        g["detect_time_s"] = summarize(r["times_s"].get("detect") for r in rs)
        out[label] = g
    return out


def metric(agg: dict[str, Any], label: str, method: str, name: str, stat: str = "mean") -> float | None:
    """A metric's summary statistic; method "opencv_best" = the lower of OPENCV_VARIANTS."""
    if method == "opencv_best":
        vals = [metric(agg, label, m, name, stat) for m in OPENCV_VARIANTS]
        vals = [v for v in vals if v is not None]
        return min(vals) if vals else None
    try:
        e = agg[label]["stereo"][method]
        if e["n_failed"]:  # a mean over the seeds that worked would flatter the method
            return None
        return e["metrics"][name][stat]
    except (KeyError, TypeError):
        return None


def ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return float(a / b)
