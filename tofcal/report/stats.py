"""Reprojection-error statistics in every convention people quote.

- ``rms_px``: OpenCV's calibrateCamera / stereoCalibrate return value, the square root of the
  mean squared point distance (stereoCalibrate pools the points of both cameras).
- ``mean_px``: MATLAB Camera Calibrator's MeanReprojectionError, the mean Euclidean point
  distance.
- ``std_xy_px``: Bouguet's toolbox "pixel error", the per-axis standard deviation of the
  residuals.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..depth_model import depth_param_names


def error_stats(residuals_px: np.ndarray) -> dict[str, Any]:
    """Statistics of (N, 2) residuals (observed - projected), px."""
    r = np.asarray(residuals_px, dtype=float).reshape(-1, 2)
    if len(r) == 0:
        nan = float("nan")
        return {"n_points": 0, "rms_px": nan, "mean_px": nan, "median_px": nan, "p95_px": nan,
                "max_px": nan, "std_xy_px": [nan, nan], "mean_xy_px": [nan, nan]}
    e = np.hypot(r[:, 0], r[:, 1])
    return {
        "n_points": int(len(r)),
        "rms_px": float(np.sqrt(np.mean(e ** 2))),
        "mean_px": float(np.mean(e)),
        "median_px": float(np.median(e)),
        "p95_px": float(np.percentile(e, 95)),
        "max_px": float(np.max(e)),
        "std_xy_px": [float(np.std(r[:, 0], ddof=1 if len(r) > 1 else 0)),
                      float(np.std(r[:, 1], ddof=1 if len(r) > 1 else 0))],
        "mean_xy_px": [float(np.mean(r[:, 0])), float(np.mean(r[:, 1]))],
    }


def per_view_entry(view: str, residuals_px: np.ndarray, *, excluded: bool = False,
                   reason: str = "", n_rejected: int = 0) -> dict[str, Any]:
    """One row of a camera's ``per_view`` list in the results file: errors over the points the
    solve used (``n_points``); ``n_rejected`` corners of the view were rejected as outliers."""
    s = error_stats(residuals_px)
    d = {"view": view, "rms_px": s["rms_px"], "mean_px": s["mean_px"],
         "n_points": s["n_points"], "excluded": bool(excluded)}
    if n_rejected:
        d["n_rejected"] = int(n_rejected)
    if reason:
        d["reason"] = reason
    return d


# --------------------------------------------------------------------------------------
# Summary of a results file (what `tofcal report` prints, writes to summary.json and
# compares against baselines). Works from the results file alone; the optional
# "residuals" / "depth_residuals" sections (docs/report.md) give the full statistics.
# --------------------------------------------------------------------------------------

SUMMARY_SCHEMA = "tofcal.report"
SUMMARY_SCHEMA_VERSION = 1
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: cv2.fisheye (Kannala-Brandt) coefficients of a ``fisheye`` camera.
FISHEYE_DIST_NAMES = ("k1", "k2", "k3", "k4")
ERROR_KEYS = ("rms_px", "mean_px", "median_px", "p95_px", "max_px")


def dist_names(lens_model: str | None) -> tuple[str, ...]:
    """Names of the distortion coefficients of a lens model, in the file's order."""
    return FISHEYE_DIST_NAMES if lens_model == "fisheye" else DIST_NAMES


def _f(x: Any) -> float | None:
    """A finite float or None."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _excluded_views(cam: dict[str, Any]) -> dict[str, str]:
    return {str(p.get("view")): str(p.get("reason", "") or "excluded")
            for p in cam.get("per_view", []) or [] if p.get("excluded")}


def camera_residuals(results: dict[str, Any], camera: str, *, include_excluded: bool = False
                     ) -> list[dict[str, Any]]:
    """The ``residuals.<camera>`` entries as arrays: [{"view", "points_px" (N,2),
    "residuals_px" (N,2), "rejected_points_px" (M,2), "rejected_residuals_px" (M,2)}].

    The points the solve used are in ``points_px`` / ``residuals_px``; the corners it rejected
    as outliers (``inlier`` false in the file) are in the ``rejected_*`` arrays, so every
    statistic computed from ``residuals_px`` is the calibration's own (OpenCV's RMS over the
    points it fitted). Views the camera's ``per_view`` marks excluded are dropped unless
    ``include_excluded``; their points were all left out of the solve, so all of them are
    returned as ``points_px`` (the residuals of a pose fitted with the final camera).
    Missing section: empty list.
    """
    entries = (results.get("residuals") or {}).get(camera) or []
    excl = _excluded_views(results.get("cameras", {}).get(camera, {}))
    out = []
    for e in entries:
        view = str(e.get("view", ""))
        if not include_excluded and view in excl:
            continue
        r = np.asarray(e.get("residuals_px", []), float).reshape(-1, 2)
        p = np.asarray(e.get("points_px", np.full_like(r, np.nan)), float).reshape(-1, 2)
        if len(p) != len(r):
            p = np.full_like(r, np.nan)
        inl = np.asarray(e.get("inlier", np.ones(len(r), bool)), bool).reshape(-1)
        if len(inl) != len(r) or view in excl:
            inl = np.ones(len(r), bool)
        out.append({"view": view, "points_px": p[inl], "residuals_px": r[inl],
                    "rejected_points_px": p[~inl], "rejected_residuals_px": r[~inl]})
    return out


def _pooled_from_per_view(per_view: list[dict[str, Any]]) -> dict[str, float | None]:
    """rms and mean over all points of the used views, from per-view rms/mean and counts."""
    n_tot, ss, s = 0, 0.0, 0.0
    for p in per_view:
        n, rms, mean = p.get("n_points"), _f(p.get("rms_px")), _f(p.get("mean_px"))
        if p.get("excluded") or not n or rms is None or mean is None:
            continue
        n_tot += int(n)
        ss += int(n) * rms ** 2
        s += int(n) * mean
    if not n_tot:
        return {"rms_px": None, "mean_px": None, "n_points": 0}
    return {"rms_px": float(np.sqrt(ss / n_tot)), "mean_px": s / n_tot, "n_points": n_tot}


def _clean_stats(s: dict[str, Any]) -> dict[str, Any]:
    out = {k: _f(s.get(k)) for k in ERROR_KEYS}
    out["std_xy_px"] = [_f(v) for v in s.get("std_xy_px", [None, None])]
    out["mean_xy_px"] = [_f(v) for v in s.get("mean_xy_px", [None, None])]
    out["n_points"] = int(s.get("n_points", 0) or 0)
    return out


def camera_errors(results: dict[str, Any], camera: str) -> dict[str, Any]:
    """Reprojection error of one camera in every convention.

    From the ``residuals`` section when present (``"from": "residuals"``); otherwise rms
    and mean pooled from ``per_view`` (or the stored ``rms_px``/``mean_px``) and the order
    statistics are None (``"from": "per_view"`` / ``"stored"``).
    """
    cam = results.get("cameras", {}).get(camera, {})
    per_view = cam.get("per_view", []) or []
    res = camera_residuals(results, camera)
    if res:
        s = _clean_stats(error_stats(np.concatenate([e["residuals_px"] for e in res])))
        s["from"] = "residuals"
    else:
        pooled = _pooled_from_per_view(per_view)
        s = _clean_stats({"n_points": pooled["n_points"]})
        if pooled["rms_px"] is not None:
            s.update(rms_px=pooled["rms_px"], mean_px=pooled["mean_px"], **{"from": "per_view"})
        else:
            s.update(rms_px=_f(cam.get("rms_px")), mean_px=_f(cam.get("mean_px")), **{"from": "stored"})
        if cam.get("std_xy_px") is not None:  # e.g. Bouguet's "pixel error" from a baseline
            s["std_xy_px"] = [_f(v) for v in cam["std_xy_px"]]
    s["stored_rms_px"] = _f(cam.get("rms_px"))
    s["stored_mean_px"] = _f(cam.get("mean_px"))
    s["n_views"] = len(per_view)
    s["n_excluded"] = sum(1 for p in per_view if p.get("excluded"))
    return s


def per_view_table(results: dict[str, Any], camera: str) -> list[dict[str, Any]]:
    """Per-view rows: the stored ``per_view`` entries plus median/max when residuals exist."""
    cam = results.get("cameras", {}).get(camera, {})
    by_view = {e["view"]: e for e in camera_residuals(results, camera, include_excluded=True)}
    rows = []
    for p in cam.get("per_view", []) or []:
        row = {"view": str(p.get("view", "")), "rms_px": _f(p.get("rms_px")),
               "mean_px": _f(p.get("mean_px")), "n_points": int(p.get("n_points", 0) or 0),
               "excluded": bool(p.get("excluded", False)), "reason": str(p.get("reason", "") or "")}
        e = by_view.get(row["view"])
        n_rej = int(p.get("n_rejected", 0) or 0) or (len(e["rejected_residuals_px"]) if e is not None else 0)
        if n_rej and not row["excluded"]:
            row["n_rejected"] = n_rej
        if e is not None and len(e["residuals_px"]):
            s = error_stats(e["residuals_px"])
            row["median_px"], row["max_px"] = s["median_px"], s["max_px"]
        rows.append(row)
    return rows


def camera_params(cam: dict[str, Any]) -> list[dict[str, Any]]:
    """[{"name", "value", "se", "unit"}] for fx fy cx cy and the distortion coefficients."""
    K = np.asarray(cam.get("K", np.eye(3)), float)
    std = cam.get("std", {}) or {}
    rows = [{"name": n, "value": float(v), "se": _f(std.get(n)), "unit": "px"}
            for n, v in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2]))]
    if abs(K[0, 1]) > 0 or std.get("skew") is not None:
        rows.append({"name": "skew", "value": float(K[0, 1]), "se": _f(std.get("skew")), "unit": "px"})
    dist = list(np.ravel(cam.get("dist", [])))
    dstd = list(np.ravel(std.get("dist", []) or []))
    names = dist_names(cam.get("lens_model"))
    for i, v in enumerate(dist[: len(names)]):
        rows.append({"name": names[i], "value": float(v),
                     "se": _f(dstd[i]) if i < len(dstd) else None, "unit": ""})
    return rows


def extrinsics_params(ext: dict[str, Any]) -> dict[str, Any]:
    """ToF->RGB extrinsics: rvec in degrees, rotation angle, t in mm, with SEs when given."""
    from ..geometry import R_from_rvec, rvec_from_R

    if "R" in ext:
        R = np.asarray(ext["R"], float).reshape(3, 3)
        rvec = rvec_from_R(R)
    else:
        rvec = np.asarray(ext["rvec"], float).reshape(3)
        R = R_from_rvec(rvec)
    t = np.asarray(ext.get("t_mm", [0, 0, 0]), float).reshape(3)
    std = ext.get("std", {}) or {}
    sr = list(np.ravel(std.get("rvec", []) or []))
    st = list(np.ravel(std.get("t_mm", []) or []))
    rows = []
    for i, a in enumerate("xyz"):
        se = _f(sr[i]) if i < len(sr) else None
        rows.append({"name": f"r{a}_deg", "value": float(np.degrees(rvec[i])),
                     "se": None if se is None else float(np.degrees(se)), "unit": "deg"})
    for i, a in enumerate("xyz"):
        rows.append({"name": f"t{a}_mm", "value": float(t[i]),
                     "se": _f(st[i]) if i < len(st) else None, "unit": "mm"})
    return {"R": R.tolist(), "rvec": rvec.tolist(), "t_mm": t.tolist(),
            "rotation_angle_deg": float(np.degrees(np.linalg.norm(rvec))),
            "t_norm_mm": float(np.linalg.norm(t)), "params": rows}


def rig_extrinsics_params(ext: dict[str, Any]) -> dict[str, Any]:
    """:func:`extrinsics_params` of a v2 (rig_view) extrinsics entry {to, R, t_mm, rvec,
    std_rvec_deg, std_t_mm, std_rotation_deg}, plus ``to`` and ``rotation_angle_se_deg``."""
    std = {}
    if ext.get("std_rvec_deg") is not None:
        std["rvec"] = np.radians(np.asarray(ext["std_rvec_deg"], float)).tolist()
    if ext.get("std_t_mm") is not None:
        std["t_mm"] = list(ext["std_t_mm"])
    out = extrinsics_params({"R": ext["R"], "t_mm": ext["t_mm"], "std": std})
    out["to"] = ext.get("to")
    out["rotation_angle_se_deg"] = _f(ext.get("std_rotation_deg"))
    return out


def relative_transforms(view: dict[str, Any]) -> list[dict[str, Any]]:
    """Between every two non-reference cameras of a :func:`tofcal.formats.results.rig_view`:
    [{"from": b, "to": a, "R", "t_mm", "t_norm_mm", "rotation_angle_deg"}] with
    X_a = R X_b + t, derived from both cameras' extrinsics (no standard errors: they need the
    joint covariance of the two poses)."""
    from ..geometry import compose, invert

    ref = view["reference"]
    names = [n for n, c in view["cameras"].items() if n != ref and c.get("extrinsics")]
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ea, eb = view["cameras"][a]["extrinsics"], view["cameras"][b]["extrinsics"]
            R, t = compose(*invert(np.asarray(ea["R"], float), np.asarray(ea["t_mm"], float)),
                           np.asarray(eb["R"], float), np.asarray(eb["t_mm"], float))
            p = extrinsics_params({"R": R, "t_mm": t})
            out.append({"from": b, "to": a, "R": p["R"], "t_mm": p["t_mm"], "t_norm_mm": p["t_norm_mm"],
                        "rotation_angle_deg": p["rotation_angle_deg"]})
    return out


def rotation_diff_deg(R_a: Any, R_b: Any) -> float:
    """Angle (deg) of R_a R_b^T, accurate for tiny angles too (rotation vector, not arccos of the trace)."""
    from ..geometry import rvec_from_R

    dR = np.asarray(R_a, float).reshape(3, 3) @ np.asarray(R_b, float).reshape(3, 3).T
    return float(np.degrees(np.linalg.norm(rvec_from_R(dR))))


def _depth_entries(results: dict[str, Any], camera: str | None) -> list[dict[str, Any]]:
    """The depth residual entries of ``camera`` (a ToF camera), or with None the v1 list (or,
    in the rig layout, the entries of every ToF camera)."""
    from ..formats.results import depth_residuals_by_camera

    if camera is not None:
        return depth_residuals_by_camera(results).get(camera, [])
    dr = results.get("depth_residuals")
    if isinstance(dr, dict):
        return [e for v in dr.values() for e in v or []]
    return dr or []


def depth_residual_arrays(results: dict[str, Any], camera: str | None = None
                          ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(distance_mm (M,), residual_mm (M,), view per sample) from ``depth_residuals``
    (``camera``: of that ToF camera, in either layout; None: the v1 list)."""
    d, r, v = [], [], []
    for e in _depth_entries(results, camera):
        dd = np.asarray(e.get("distance_mm", []), float).ravel()
        rr = np.asarray(e.get("residual_mm", []), float).ravel()
        n = min(len(dd), len(rr))
        d.append(dd[:n])
        r.append(rr[:n])
        v += [str(e.get("view", ""))] * n
    if not d:
        return np.zeros(0), np.zeros(0), []
    return np.concatenate(d), np.concatenate(r), v


def _depth_formula(kind: Any) -> str:
    """The correction's formula (tofcal.depth_model: each model's ``formula``), for the report."""
    from ..depth_model import REGISTRY

    m = REGISTRY.get(kind) if isinstance(kind, str) else None
    return m.formula if m is not None else "z = scale * z_measured + offset_mm"


def depth_summary(results: dict[str, Any], camera: str | None = None) -> dict[str, Any] | None:
    """Depth model parameters with SEs and the depth-to-plane residual statistics.

    camera : a ToF camera (its ``depth_model`` in either layout, :func:`tofcal.formats.results.rig_view`;
        the stored rms from ``rig_stats.depth_residual_mm.<camera>``, else ``stereo``); None:
        the v1 top-level ``depth_model``.
    """
    if camera is None:
        dm = results.get("depth_model")
        depth_kind = results.get("depth_kind")
        stored = _f((results.get("stereo") or {}).get("depth_residual_mm"))
    else:
        from ..formats.results import rig_view

        block = rig_view(results)["cameras"].get(camera)
        if block is None or block.get("kind") != "tof":
            return None
        dm, depth_kind = block.get("depth_model"), block.get("depth_kind")
        by_cam = (results.get("rig_stats") or {}).get("depth_residual_mm")
        stored = _f(by_cam.get(camera)) if isinstance(by_cam, dict) else \
            _f((results.get("stereo") or {}).get("depth_residual_mm"))
    dist, res, _ = depth_residual_arrays(results, camera)
    if dm is None and not len(res) and stored is None:
        return None
    dm = dm or {}
    std = dm.get("std", {}) or {}
    params = []
    names = [n for n in ("scale", "offset_mm") if n in dm]
    names += [n for n in depth_param_names(dm) if n not in names]
    for n in names:
        params.append({"name": n, "value": float(dm[n]), "se": _f(std.get(n)),
                       "unit": "mm" if n.endswith("_mm") else "mm/m" if n.endswith("_mm_per_m") else ""})
    out: dict[str, Any] = {"kind": dm.get("kind"), "params": params, "formula": _depth_formula(dm.get("kind")),
                           "estimated": bool(dm.get("estimated", True)),
                           "valid_range_mm": dm.get("valid_range_mm"),
                           "depth_kind": depth_kind,
                           "stored_residual_rms_mm": stored}
    ok = np.isfinite(res)
    if ok.any():
        r = res[ok]
        out.update(residual_rms_mm=float(np.sqrt(np.mean(r ** 2))), residual_mean_mm=float(np.mean(r)),
                   residual_p95_abs_mm=float(np.percentile(np.abs(r), 95)),
                   residual_max_abs_mm=float(np.max(np.abs(r))), n_samples=int(ok.sum()),
                   distance_range_mm=[float(np.nanmin(dist)), float(np.nanmax(dist))]
                   if np.isfinite(dist).any() else None, **{"from": "depth_residuals"})
    else:
        out.update(residual_rms_mm=stored, n_samples=0, **{"from": "stored"})
    return out


def depth_per_view(results: dict[str, Any], camera: str | None = None) -> list[dict[str, Any]]:
    """Per-view depth residuals: from ``depth_residuals`` when present, else the ``views`` extras
    (depth_rms_mm, depth_mean_mm, depth_samples, plane_rms_mm) that calibrate stores.
    ``camera``: the residuals of that ToF camera only (the views' extras are the v1 ToF camera's)."""
    rows = []
    by_view: dict[str, np.ndarray] = {}
    for e in _depth_entries(results, camera):
        r = np.asarray(e.get("residual_mm", []), float).ravel()
        by_view[str(e.get("view", ""))] = r[np.isfinite(r)]
    extras = {str(v.get("view")): v for v in results.get("views", []) or []} if camera is None else {}
    for view in list(by_view) + [v for v in extras if v not in by_view]:
        v = extras.get(view, {})
        r = by_view.get(view)
        row = {"view": view, "rms_mm": _f(v.get("depth_rms_mm")), "mean_mm": _f(v.get("depth_mean_mm")),
               "n_samples": int(v.get("depth_samples", 0) or 0), "plane_rms_mm": _f(v.get("plane_rms_mm"))}
        if r is not None and len(r):
            row.update(rms_mm=float(np.sqrt(np.mean(r ** 2))), mean_mm=float(np.mean(r)), n_samples=int(len(r)))
        if row["rms_mm"] is not None or row["plane_rms_mm"] is not None:
            rows.append(row)
    return rows


def _pooled_errors(results: dict[str, Any], cams: list[str], stored: dict[str, Any]) -> dict[str, Any]:
    """Reprojection error pooled over the points of ``cams``; ``stored``: the file's figures."""
    res = [e["residuals_px"] for c in cams for e in camera_residuals(results, c)]
    if res:
        s = _clean_stats(error_stats(np.concatenate(res)))
        s["from"] = "residuals"
    else:
        pv = [p for c in cams for p in results["cameras"][c].get("per_view", []) or []]
        pooled = _pooled_from_per_view(pv)
        s = _clean_stats({"n_points": pooled["n_points"]})
        if pooled["rms_px"] is not None:
            s.update(rms_px=pooled["rms_px"], mean_px=pooled["mean_px"], **{"from": "per_view"})
        else:
            s.update(rms_px=_f(stored.get("rms_px")), mean_px=_f(stored.get("mean_px")), **{"from": "stored"})
    s["stored_rms_px"] = _f(stored.get("rms_px"))
    s["stored_mean_px"] = _f(stored.get("mean_px"))
    s["cameras"] = cams
    return s


def stereo_errors(results: dict[str, Any]) -> dict[str, Any] | None:
    """Pooled reprojection error over both cameras (what cv2.stereoCalibrate returns as RMS)."""
    if results.get("kind") != "stereo" and "stereo" not in results:
        return None
    cams = [c for c in ("rgb", "tof") if c in results.get("cameras", {})]
    return _pooled_errors(results, cams, results.get("stereo") or {})


def rig_errors(results: dict[str, Any]) -> dict[str, Any] | None:
    """Reprojection error pooled over every camera of a rig file (``rig_stats``); None otherwise."""
    from ..formats.results import is_rig, rig_view

    if not is_rig(results):
        return None
    return _pooled_errors(results, list(rig_view(results)["cameras"]), results.get("rig_stats") or {})


def rig_summary(results: dict[str, Any]) -> dict[str, Any]:
    """The N-camera part of a rig file's summary: reference, camera order, each camera's
    extrinsics to the reference (:func:`rig_extrinsics_params`), the derived transforms
    between the other cameras (:func:`relative_transforms`), pooled errors and per ToF camera
    the depth summary with its per-view rows."""
    from ..formats.results import rig_view

    view = rig_view(results)
    ref = view["reference"]
    depth = {}
    for n, c in view["cameras"].items():
        if c["kind"] == "tof":
            d = depth_summary(results, n)
            if d is not None:
                depth[n] = {**d, "per_view": depth_per_view(results, n)}
    return {"reference": ref, "cameras": list(view["cameras"]),
            "kinds": {n: c["kind"] for n, c in view["cameras"].items()},
            "extrinsics": {n: rig_extrinsics_params(c["extrinsics"]) for n, c in view["cameras"].items()
                           if n != ref and c.get("extrinsics")},
            "relative": relative_transforms(view), "errors": rig_errors(results), "depth": depth}


def summarize(results: dict[str, Any], *, source: str = "") -> dict[str, Any]:
    """The report summary of a results dict (also the --json output; docs/report.md)."""
    from ..formats.results import is_rig, rig_view

    notes: list[str] = []
    cams: dict[str, Any] = {}
    rig = is_rig(results)
    order = list(rig_view(results)["cameras"]) if rig else list(results.get("cameras") or {})
    for name in order:
        cam = results["cameras"][name]
        errs = camera_errors(results, name)
        if errs["from"] != "residuals":
            notes.append(f"{name}: no 'residuals' section in the results file: median, p95, max and "
                         "per-axis std need it")
        elif errs["stored_rms_px"] is not None and errs["rms_px"] is not None and \
                abs(errs["rms_px"] - errs["stored_rms_px"]) > 1e-4 * errs["stored_rms_px"] + 1e-9:
            notes.append(f"{name}: rms from the residuals ({errs['rms_px']:.6g} px) differs from the stored "
                         f"rms_px ({errs['stored_rms_px']:.6g} px)")
        cams[name] = {"image_size": list(cam.get("image_size", [0, 0])),
                      "lens_model": cam.get("lens_model", ""), "errors": errs,
                      "per_view": per_view_table(results, name), "params": camera_params(cam)}
        if rig:
            cams[name]["kind"] = rig_view(results)["cameras"][name]["kind"]
    out: dict[str, Any] = {
        "schema": SUMMARY_SCHEMA, "schema_version": SUMMARY_SCHEMA_VERSION,
        "source": source, "kind": results.get("kind"),
        "source_format": results.get("source_format", "tofcal"),
        "board": (results.get("board") or {}).get("spec"),
        "cameras": cams, "stereo": stereo_errors(results),
        "extrinsics": None, "depth": None if rig else depth_summary(results), "notes": notes,
        "solve_warnings": [str(w) for w in ((results.get("solve") or {}).get("warnings") or [])],
        "depth_per_view": [] if rig else depth_per_view(results),
        "provenance": {k: (results.get("provenance") or {}).get(k)
                       for k in ("tofcal_version", "time_utc", "command_line")},
    }
    ext = (results.get("extrinsics") or {}).get("tof_to_rgb")
    if ext and ("R" in ext or "rvec" in ext):
        out["extrinsics"] = extrinsics_params(ext)
    if rig:
        out["rig"] = rig_summary(results)
    return out


def residuals_section(points_px: dict[str, dict[str, np.ndarray]], residuals_px: dict[str, dict[str, np.ndarray]],
                      *, decimals: int = 6) -> dict[str, list[dict[str, Any]]]:
    """The optional ``residuals`` section of a results file (docs/report.md).

    points_px, residuals_px : {camera: {view: (N, 2) px}}; residuals are observed - projected.
    Values are rounded to ``decimals`` (1e-6 px keeps the recomputed rms within 1e-4 of the
    stored one and the file small). Views appear in the order of ``residuals_px``.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    for cam, per in residuals_px.items():
        rows = []
        for view, r in per.items():
            r = np.asarray(r, float).reshape(-1, 2)
            p = np.asarray(points_px.get(cam, {}).get(view, np.full_like(r, np.nan)), float).reshape(-1, 2)
            rows.append({"view": str(view), "points_px": np.round(p, decimals).tolist(),
                         "residuals_px": np.round(r, decimals).tolist()})
        out[cam] = rows
    return out


def depth_residuals_section(distance_mm: dict[str, np.ndarray], residual_mm: dict[str, np.ndarray], *,
                            max_per_view: int = 300, seed: int = 0, decimals: int = 3) -> list[dict[str, Any]]:
    """The optional ``depth_residuals`` section: per view, at most ``max_per_view`` samples.

    distance_mm, residual_mm : {view: (M,)} distance of each depth sample and its residual
    (measured - predicted), mm. Views with more samples are subsampled with a seeded rng
    (the same samples on every run); values rounded to ``decimals`` (1e-3 mm).
    """
    rng = np.random.default_rng(seed)
    out = []
    for view, r in residual_mm.items():
        r = np.asarray(r, float).ravel()
        d = np.asarray(distance_mm.get(view, np.full_like(r, np.nan)), float).ravel()
        n = min(len(r), len(d))
        idx = np.arange(n) if n <= max_per_view else np.sort(rng.choice(n, max_per_view, replace=False))
        out.append({"view": str(view), "distance_mm": np.round(d[idx], decimals).tolist(),
                    "residual_mm": np.round(r[idx], decimals).tolist()})
    return out
