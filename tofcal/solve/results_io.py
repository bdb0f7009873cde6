"""Results-file pieces built from a single-camera solve (docs/results-format.md).

``camera_block`` is the ``cameras.<name>`` entry (also used by the stereo writer);
``single_results`` the whole file of ``tofcal calibrate single``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..formats.results import new_results, provenance
from ..geometry import R_from_rvec
from .single import SingleResult


def camera_block(result: SingleResult, *, view_names: Sequence[str] | None = None) -> dict[str, Any]:
    """The ``cameras.<name>`` dict: image_size, lens_model, K, dist, std, rms_px, mean_px, per_view.

    view_names : names to use in ``per_view`` instead of ``result.view_names``.
    Extra fields: ``sigma_px`` (the per-axis noise estimate behind ``std``), ``n_points``
    and ``n_views`` (used in the solve).
    """
    names = list(result.view_names if view_names is None else view_names)
    if len(names) != len(result.per_view):
        raise ValueError(f"{len(names)} view names for {len(result.per_view)} views")
    per_view = []
    for name, row in zip(names, result.per_view):
        row = dict(row, view=name)
        row.setdefault("reason", "")
        per_view.append(row)
    d = result.camera.to_dict()
    d.update({
        "std": {"fx": result.std["fx"], "fy": result.std["fy"], "cx": result.std["cx"],
                "cy": result.std["cy"], "dist": list(result.std["dist"])},
        "rms_px": float(result.rms_px),
        "mean_px": float(result.mean_px),
        "sigma_px": float(result.sigma_px),
        "n_points": int(result.n_points),
        "n_views": int(sum(result.used)),
        "per_view": per_view,
    })
    return d


def views_block(result: SingleResult, *, camera_key: str = "rgb",
                view_names: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Per-view poses ``R_<cam>_board`` / ``t_<cam>_board_mm`` (+ rvec, std, used)."""
    names = list(result.view_names if view_names is None else view_names)
    out = []
    for i, name in enumerate(names):
        v: dict[str, Any] = {"view": name, "used": bool(result.used[i])}
        if result.rvecs[i] is not None:
            v[f"R_{camera_key}_board"] = R_from_rvec(result.rvecs[i]).tolist()
            v[f"t_{camera_key}_board_mm"] = np.asarray(result.tvecs[i]).tolist()
            v["rvec"] = np.asarray(result.rvecs[i]).tolist()
        s = result.pose_std[i] if i < len(result.pose_std) else None
        if s is not None:
            v["std"] = {"rvec": s[:3].tolist(), "t_mm": s[3:].tolist()}
        if not result.used[i]:
            v["reason"] = result.excluded.get(result.view_names[i], "")
        out.append(v)
    return out


def residuals_block(result: SingleResult, points_px: Sequence[np.ndarray],
                    ids: Sequence[np.ndarray] | None = None,
                    view_names: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Per-view observed points, residuals (observed - projected) and inlier flags."""
    names = list(result.view_names if view_names is None else view_names)
    out = []
    for i, name in enumerate(names):
        p = np.asarray(points_px[i], float).reshape(-1, 2)
        if len(p) == 0:
            continue
        e: dict[str, Any] = {"view": name, "points_px": p.tolist(),
                             "residuals_px": np.asarray(result.residuals[i]).tolist(),
                             "inlier": np.asarray(result.inliers[i], bool).tolist()}
        if ids is not None:
            e["ids"] = np.asarray(ids[i], int).tolist()
        out.append(e)
    return out


def solve_block(result: SingleResult) -> dict[str, Any]:
    """The ``solve`` dict: solver, iterations, cost, exclusions, rejections, warnings, options."""
    return {
        "solver": "tofcal block LM (Schur complement over board poses), analytic Jacobian",
        "iterations": int(result.n_iterations),
        "final_cost": float(result.cost),
        "sigma_px": float(result.sigma_px),
        "n_params": int(result.n_params),
        "param_names": list(result.param_names),
        "covariance": np.asarray(result.covariance).tolist(),
        "condition": float(result.condition),
        "excluded_views": dict(result.excluded),
        "rejected_points": dict(result.rejected_points),
        "warnings": list(result.warnings),
        "options": dict(result.options),
        "time_s": float(result.solve_time_s),
    }


def single_results(result: SingleResult, board: Any, capture_root: str | Path | None,
                   detections: Sequence[Any] | None, options: dict[str, Any], *,
                   camera_key: str = "rgb", inputs: Sequence[str | Path] = (),
                   argv: list[str] | None = None) -> dict[str, Any]:
    """The whole results file (kind ``single``) of ``tofcal calibrate single``.

    detections : per view (aligned with ``result.view_names``) the Detection used, or None;
        their points and ids go to ``residuals`` so a report never has to detect again.
    inputs : files to hash into the provenance (default: the detections' images that exist).
    """
    d = new_results("single")
    d["board"] = board.to_dict() if hasattr(board, "to_dict") else board
    d["cameras"][camera_key] = camera_block(result)
    d["views"] = views_block(result, camera_key=camera_key)
    if detections is not None:
        pts = [np.zeros((0, 2)) if det is None or not det.found else det.points_px for det in detections]
        ids = [np.zeros(0, int) if det is None or not det.found else det.ids for det in detections]
        d["residuals"] = {camera_key: residuals_block(result, pts, ids)}
    d["solve"] = solve_block(result)
    if capture_root is not None:
        d["solve"]["capture_set"] = str(capture_root)
    if not inputs and detections is not None:
        inputs = [det.image_path for det in detections
                  if det is not None and det.image_path and Path(det.image_path).is_file()]
    d["provenance"] = provenance(inputs=list(inputs), board=board, options=options, argv=argv)
    return d


# --- N-camera rigs (schema v2, docs/results-format.md) -----------------------------------------
def extrinsics_entry(reference: str, R_ref_cam: Any, t_ref_cam_mm: Any, *, std_rvec: Any = None,
                     std_t_mm: Any = None, std_rotation_rad: Any = None) -> dict[str, Any]:
    """``cameras.<name>.extrinsics``: X_reference = R X_this + t (mm), with standard errors."""
    from ..geometry import rvec_from_R

    R = np.asarray(R_ref_cam, float)
    d: dict[str, Any] = {"to": reference, "R": R.tolist(), "t_mm": np.asarray(t_ref_cam_mm, float).tolist(),
                         "rvec": rvec_from_R(R).tolist()}
    if std_rvec is not None:
        d["std_rvec_deg"] = np.degrees(np.asarray(std_rvec, float)).tolist()
        d["std_t_mm"] = np.asarray(std_t_mm, float).tolist()
        d["std_rotation_deg"] = float(np.degrees(np.linalg.norm(np.asarray(std_rotation_rad, float))))
    return d


def depth_model_entry(fit: Any) -> dict[str, Any]:
    """``cameras.<tof>.depth_model`` of a DepthFit (no std / range when not estimated)."""
    dm = fit.model.to_dict(fit.params, fit.std if fit.estimated else None)
    if fit.estimated and fit.valid_range_mm:
        dm["valid_range_mm"] = list(fit.valid_range_mm)
    dm["estimated"] = bool(fit.estimated)
    return dm


def rig_results(res: Any, board: Any, *, all_views: Sequence[str] | None = None,
                provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """The results file (kind ``rig``, schema v2) of a tofcal.solve.rig.RigResult."""
    from ..report.stats import depth_residuals_section, error_stats, per_view_entry, residuals_section

    ref = res.reference
    d = new_results("rig")
    d["board"] = board.to_dict()
    d["rig"] = {"reference": ref, "cameras": list(res.cameras)}
    order = list(all_views) if all_views else list(res.views)
    rejected = res.info.get("rejected_points", {})
    pooled = []
    for name, cam in res.cameras.items():
        block = cam.to_dict()
        block = {"kind": res.kinds[name], **block}
        block["std"] = res.std[name]
        per = res.residuals.get(name, {})
        allr = np.concatenate(list(per.values())) if per else np.zeros((0, 2))
        pooled.extend(per.values())
        s = error_stats(allr)
        block["rms_px"], block["mean_px"] = s["rms_px"], s["mean_px"]
        if per:
            block["sigma_px"] = res.sigmas[name]
        block["n_points"] = int(len(allr))
        block["n_views"] = int(len(per))
        rows = []
        for v in order:
            if v in per:
                rows.append(per_view_entry(v, per[v], n_rejected=rejected.get(name, {}).get(v, 0)))
            else:
                reason = res.excluded.get(v, "no detection" if v in res.views else "not used")
                rows.append(per_view_entry(v, np.zeros((0, 2)), excluded=True, reason=reason))
        block["per_view"] = rows
        es = res.ext_std[name]
        block["extrinsics"] = extrinsics_entry(ref, res.R_ref_cam[name], res.t_ref_cam_mm[name], std_rvec=es["rvec"],
                                               std_t_mm=es["t_mm"], std_rotation_rad=es["rotation_rad"])
        if res.kinds[name] == "tof":
            block["depth_model"] = depth_model_entry(res.depth[name])
            block["depth_kind"] = res.depth[name].depth_kind
        d["cameras"][name] = block
    s = error_stats(np.concatenate(pooled) if pooled else np.zeros((0, 2)))
    d["rig_stats"] = {"rms_px": s["rms_px"], "mean_px": s["mean_px"], "depth_residual_mm": {}}
    for name in res.depth:
        dres = list(res.residuals.get(f"{name}.depth", {}).values())
        if dres:
            d["rig_stats"]["depth_residual_mm"][name] = float(np.sqrt(np.mean(np.concatenate(dres) ** 2)))
    views = []
    for i, v in enumerate(res.views):
        e: dict[str, Any] = {"view": v, f"R_{ref}_board": res.R_ref_board[i].tolist(),
                             f"t_{ref}_board_mm": res.t_ref_board_mm[i].tolist(),
                             "cameras": [c for c in res.cameras if v in res.residuals.get(c, {})]}
        sig = {}
        for key, vs in res.view_sigmas.items():
            has = v in res.residuals.get(key, {})
            if has:
                sig[f"{key}_{'mm' if key.endswith('.depth') else 'px'}"] = float(vs[i])
        e["sigma"] = sig
        for name in res.depth:
            r = res.residuals.get(f"{name}.depth", {}).get(v)
            if r is not None:
                e.setdefault("depth", {})[name] = {"rms_mm": float(np.sqrt(np.mean(r ** 2))),
                                                   "mean_mm": float(np.mean(r)), "samples": int(len(r))}
        views.append(e)
    d["views"] = views
    d["residuals"] = residuals_section({c: res.observed[c] for c in res.cameras},
                                       {c: res.residuals[c] for c in res.cameras if res.residuals.get(c)})
    dsec = {name: depth_residuals_section(res.observed[f"{name}.depth"], res.residuals[f"{name}.depth"])
            for name in res.depth if res.residuals.get(f"{name}.depth")}
    if dsec:
        d["depth_residuals"] = dsec
    d["solve"] = {
        "method": "joint LM (exact normal equations), reprojection per camera + depth per ToF camera",
        "reference": ref, "weights": res.weights, "sigmas": res.sigmas,
        "weights_estimated": res.info.get("weights_estimated", []),
        "iterations": res.info.get("iterations"), "final_cost": res.info.get("cost"),
        "variance_factor": res.info.get("variance_factor"), "n_params": res.info.get("n_params"),
        "n_residuals": res.info.get("n_residuals_per_block"), "passes": res.info.get("passes"),
        "depth_outliers_dropped": res.info.get("depth_outliers_dropped"), "depth_only": res.info.get("depth_only"),
        "use_depth": res.info.get("use_depth"), "tree": res.info.get("tree"),
        "shared_views": res.info.get("shared_views"), "fixed": res.info.get("fixed"),
        "excluded": res.excluded, "rejected_points": rejected, "warnings": res.warnings,
        "time_s": res.info.get("time_s"),
    }
    if provenance is not None:
        d["provenance"] = provenance
    return d
