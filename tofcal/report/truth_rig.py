"""Compare an N-camera calibration with a synthetic rig's ground truth (results schema v2).

Both inputs are results dicts in schema v2 (/work/coord/SCHEMA-V2.md): the calibration of
kind "rig", the truth of kind "truth" as ``tofcal synth --rig robot|phone`` writes it.
Errors are estimate - truth; extrinsics are compared in the truth's reference frame
(X_reference = R X_camera + t, mm), whichever camera the calibration took as its reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..camera import CameraModel
from ..errors import InputError
from ..geometry import rotation_angle_deg


def _rig_poses(d: dict[str, Any], source: str) -> tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(reference, {camera: (R_ref_cam, t_ref_cam_mm)}) from a v2 results dict; cameras
    without extrinsics are left out (the reference is the identity)."""
    if not isinstance(d, dict) or not isinstance(d.get("cameras"), dict) or not d["cameras"]:
        raise InputError(f"{source}: not a results dict with cameras")
    rig = d.get("rig")
    if not isinstance(rig, dict) or rig.get("reference") not in d["cameras"]:
        raise InputError(f"{source}: no 'rig.reference' naming one of its cameras (needs results schema v2)")
    ref = rig["reference"]
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, cam in d["cameras"].items():
        ext = cam.get("extrinsics") if isinstance(cam, dict) else None
        if ext and "R" in ext and "t_mm" in ext:
            to = ext.get("to", ref)
            if to != ref:
                raise InputError(f"{source}: cameras.{name}.extrinsics.to is {to!r}, not the reference {ref!r}")
            poses[name] = (np.asarray(ext["R"], float).reshape(3, 3), np.asarray(ext["t_mm"], float).reshape(3))
        elif name == ref:
            poses[name] = (np.eye(3), np.zeros(3))
    return ref, poses


def _re_referenced(poses: dict[str, tuple[np.ndarray, np.ndarray]], new_ref: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The same camera poses expressed in camera ``new_ref``'s frame."""
    R_o_n, t_o_n = poses[new_ref]
    return {name: (R_o_n.T @ R, R_o_n.T @ (t - t_o_n)) for name, (R, t) in poses.items()}


def covered_points_px(truth: dict[str, Any], camera: str) -> np.ndarray | None:
    """(N, 2) true board points of every view ``camera`` saw (truth ``views[].points_px``),
    None when it saw none."""
    pts = [np.asarray(v["points_px"][camera], float) for v in truth.get("views", [])
           if camera in (v.get("points_px") or {})]
    return np.concatenate(pts) if pts else None


def compare_rig_to_truth(calib: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """Errors of an N-camera calibration against a synthetic rig's truth, per camera.

    calib : results dict, schema v2 (kind "rig"); truth : results dict, schema v2, kind
    "truth" (its views' ``points_px`` say where each camera saw the board).
    Returns {"reference": truth's reference, "cameras": {name: errors}, "missing": [cameras of
    the truth the calibration lacks]}; per camera:
    - ``fx_pct``, ``fy_pct``: (estimate - truth) / truth in %; ``cx_px``, ``cy_px`` and
      ``pp_px`` (their norm): principal point error;
    - non-reference cameras with extrinsics in both: ``t_err_mm`` (norm of the translation
      difference), ``t_err_xyz_mm`` and ``r_err_deg`` (angle of the rotation difference),
      relative to the truth's reference camera;
    - ``proj_max_px``, ``proj_mean_px``: projection difference of the estimated and the true
      model over the pixels of a 40x30 grid inside the convex hull of the true board points
      (:func:`covered_points_px`; :func:`tofcal.report.baseline.projection_diff`, which
      unprojects and reprojects with tofcal.geometry), when the camera saw the board;
    - ToF cameras with a depth model in both: ``depth_err_mm``, the worst |corrected depth
      (estimated model) - true depth| over the truth's ``valid_range_mm``
      (:func:`tofcal.report.truth.depth_model_error_mm`), and ``depth_kind_ok``.
    InputError when either dict is not v2 N-camera results.
    """
    from .baseline import projection_diff
    from .truth import depth_model_error_mm

    ref, true_poses = _rig_poses(truth, "truth")
    calib_ref, est_poses = _rig_poses(calib, "calibration")
    if calib_ref != ref:
        if ref not in est_poses:
            raise InputError(f"calibration: its reference is {calib_ref!r} and it has no extrinsics for the "
                             f"truth's reference {ref!r}")
        est_poses = _re_referenced(est_poses, ref)
    out: dict[str, Any] = {"reference": ref, "cameras": {}, "missing": []}
    for name, tc in truth["cameras"].items():
        ec = calib["cameras"].get(name)
        if ec is None:
            out["missing"].append(name)
            continue
        est, tru = CameraModel.from_dict(ec, name=name), CameraModel.from_dict(tc, name=name)
        e: dict[str, Any] = {"fx_pct": 100.0 * (est.fx - tru.fx) / tru.fx,
                             "fy_pct": 100.0 * (est.fy - tru.fy) / tru.fy,
                             "cx_px": est.cx - tru.cx, "cy_px": est.cy - tru.cy}
        e["pp_px"] = float(np.hypot(e["cx_px"], e["cy_px"]))
        if name != ref and name in est_poses and name in true_poses:
            (Re, te), (Rt, tt) = est_poses[name], true_poses[name]
            e["t_err_xyz_mm"] = (te - tt).tolist()
            e["t_err_mm"] = float(np.linalg.norm(te - tt))
            e["r_err_deg"] = rotation_angle_deg(Re, Rt)
        region = covered_points_px(truth, name)
        if region is not None and len(region) >= 3:
            diff = projection_diff(est, tru, region_px=region)
            e["proj_max_px"], e["proj_mean_px"] = diff["max_px"], diff["mean_px"]
        if tc.get("kind") == "tof" and ec.get("depth_model") and tc.get("depth_model"):
            lo, hi = tc["depth_model"].get("valid_range_mm", (500.0, 2500.0))
            e["depth_err_mm"] = depth_model_error_mm(ec["depth_model"], tc["depth_model"],
                                                     z_range_mm=(float(lo), float(hi)))
            e["depth_kind_ok"] = ec.get("depth_kind", "z") == tc.get("depth_kind", "z")
        out["cameras"][name] = e
    return out
