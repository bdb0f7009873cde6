"""Side-by-side comparison of a calibration with baselines (docs/report.md).

A baseline is any file :func:`load_baseline` reads into the tofcal results layout: another
tofcal results file, or (through ``tofcal.formats.load_any``) OpenCV FileStorage, MATLAB and
Bouguet results. Each compared quantity gives ours, baseline, ``diff = ours - baseline`` and
``diff / sqrt(se_ours^2 + se_baseline^2)`` from whichever standard errors exist.

The projection difference (:func:`projection_diff`) is the robust way to compare two sets of
intrinsics: the largest pixel disagreement of the two models over the image.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .stats import (DIST_NAMES, camera_errors, camera_params, depth_summary, extrinsics_params,
                    stereo_errors)


def load_baseline(path: str | os.PathLike) -> dict[str, Any]:
    """Read a baseline into the results layout; InputError (one line) when it cannot.

    Uses ``tofcal.formats.load_any`` when it exists; otherwise only tofcal results JSON.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    try:
        from ..formats import load_any  # type: ignore[attr-defined]
    except ImportError:
        load_any = None
    if load_any is not None:
        d = load_any(path)
    elif path.suffix.lower() == ".json":
        from ..formats.results import read_results

        d = read_results(path)
    else:
        raise InputError(f"{path}: unknown baseline layout (this build reads tofcal results JSON only)")
    if not isinstance(d, dict) or not isinstance(d.get("cameras"), dict) or not d["cameras"]:
        raise InputError(f"{path}: unknown baseline layout (no camera found)")
    for name, cam in d["cameras"].items():
        if "K" not in cam:
            raise InputError(f"{path}: baseline camera {name!r} has no camera matrix (K)")
    return d


def match_cameras(ours: dict[str, Any], base: dict[str, Any]) -> tuple[list[tuple[str, str]], list[str]]:
    """Pairs (our camera, baseline camera): same names, or the only camera of each."""
    a, b = list(ours.get("cameras", {})), list(base.get("cameras", {}))
    pairs = [(n, n) for n in a if n in b]
    notes = []
    if not pairs and len(a) == 1 and len(b) == 1:
        pairs = [(a[0], b[0])]
        if a[0] != b[0]:
            notes.append(f"our camera {a[0]!r} compared with the baseline's only camera {b[0]!r}.")
    left = [n for n in b if n not in {p[1] for p in pairs}]
    if left:
        notes.append(f"baseline cameras not compared: {', '.join(left)}.")
    return pairs, notes


def _camera_model(cam: dict[str, Any], name: str = ""):
    from ..camera import CameraModel

    return CameraModel.from_dict(cam, name=name)


def coverage_points(results: dict[str, Any], camera: str) -> np.ndarray | None:
    """(N, 2) px where ``camera`` saw the board: the residuals section's observed points, else
    the board points projected from the solved poses (``views``: in the RGB frame, a rig's in
    its reference frame; a view listing the cameras that saw it counts for those only);
    None when neither exists."""
    from ..board import Board
    from ..formats.results import is_rig, rig_view
    from ..geometry import compose, invert, project_points
    from .stats import camera_residuals

    res = camera_residuals(results, camera)
    if res:
        p = np.concatenate([e["points_px"] for e in res])
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            return p
    view = rig_view(results)
    frame = view["reference"] if is_rig(results) else "rgb"  # the frame of the views' poses
    kR, kt = f"R_{frame}_board", f"t_{frame}_board_mm"
    views = [v for v in results.get("views", []) or [] if kR in v and kt in v]
    cam = (results.get("cameras") or {}).get(camera)
    if not views or not results.get("board") or cam is None:
        return None
    obj = Board.from_dict(results["board"]).object_points()
    model = _camera_model(cam, camera)
    ext = view["cameras"][camera].get("extrinsics")
    if camera != frame and not (ext and ext.get("to") == frame):
        return None
    used = {p.get("view") for p in cam.get("per_view", []) or [] if not p.get("excluded")}
    pts = []
    for v in views:
        if used and v["view"] not in used:
            continue
        if isinstance(v.get("cameras"), list) and camera not in v["cameras"]:
            continue
        R, t = np.asarray(v[kR], float), np.asarray(v[kt], float)
        if camera != frame:
            R, t = compose(*invert(np.asarray(ext["R"], float), np.asarray(ext["t_mm"], float)), R, t)
        P = obj @ R.T + t
        if np.all(P[:, 2] > 0):
            pts.append(project_points(P, model))
    return np.concatenate(pts) if pts else None


def projection_diff(cam_a: Any, cam_b: Any, *, grid: tuple[int, int] = (40, 30),
                    roundtrip_tol_px: float = 0.01, region_px: np.ndarray | None = None) -> dict[str, Any]:
    """Max pixel disagreement of two camera models over the image.

    cam_a, cam_b : CameraModel (or results-file camera dicts) of the same image size.
    A ``grid`` (cols, rows) of pixels spanning the whole image is unprojected through A to
    rays (at infinity: with no transform between the two camera frames the distance does
    not matter) and reprojected through B, and the other way round. Pixels whose
    unprojection does not round-trip through their own model to ``roundtrip_tol_px`` are
    left out (the iterative undistortion did not converge there) and counted. No implied
    rotation is fitted between the models (unlike mrcal's projection_diff), so a principal
    point shift shows in full.

    region_px : optional (K, 2) points; only grid pixels inside their convex hull count (the
    ``proj_cov_px`` gate: the part of the image the calibration data covered).

    Returns {"max_px", "mean_px", "rms_px", "n_points", "n_dropped", "grid"}; InputError
    when the image sizes differ.
    """
    from ..geometry import project_points, rays_from_pixels

    if isinstance(cam_a, dict):
        cam_a = _camera_model(cam_a)
    if isinstance(cam_b, dict):
        cam_b = _camera_model(cam_b)
    if tuple(cam_a.image_size) != tuple(cam_b.image_size):
        raise InputError(f"projection difference needs equal image sizes, got {cam_a.image_size} and "
                         f"{cam_b.image_size}")
    w, h = cam_a.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, grid[0]), np.linspace(0, h - 1, grid[1]))
    px = np.column_stack([u.ravel(), v.ravel()])
    if region_px is not None:
        from matplotlib.path import Path as _MplPath
        from scipy.spatial import ConvexHull, QhullError

        pts = np.asarray(region_px, float).reshape(-1, 2)
        try:
            hull = pts[ConvexHull(pts).vertices]
        except (QhullError, ValueError):
            raise InputError("projection difference: the covered region is degenerate (fewer than 3 "
                             "non-collinear points)") from None
        px = px[_MplPath(hull).contains_points(px)]
        if not len(px):
            raise InputError("projection difference: no grid pixel inside the covered region")
    diffs, dropped = [], 0
    for m1, m2 in ((cam_a, cam_b), (cam_b, cam_a)):
        rays = rays_from_pixels(px, m1)
        back = project_points(rays, m1)
        ok = np.all(np.isfinite(rays), axis=1) & (np.hypot(*(back - px).T) <= roundtrip_tol_px)
        dropped += int((~ok).sum())
        d = np.hypot(*(project_points(rays[ok], m2) - px[ok]).T)
        diffs.append(d[np.isfinite(d)])
    d = np.concatenate(diffs)
    if not len(d):
        return {"max_px": float("nan"), "mean_px": float("nan"), "rms_px": float("nan"),
                "n_points": 0, "n_dropped": dropped, "grid": list(grid)}
    return {"max_px": float(d.max()), "mean_px": float(d.mean()), "rms_px": float(np.sqrt(np.mean(d ** 2))),
            "n_points": int(len(d)), "n_dropped": dropped, "grid": list(grid)}


def _row(quantity: str, ours: Any, base: Any, se_a: Any = None, se_b: Any = None, unit: str = "",
         key: str = "") -> dict[str, Any] | None:
    if ours is None or base is None:
        return None
    ours, base = float(ours), float(base)
    if not (math.isfinite(ours) and math.isfinite(base)):
        return None
    ses = [float(s) for s in (se_a, se_b) if s is not None and math.isfinite(float(s)) and float(s) > 0]
    se = math.sqrt(sum(s * s for s in ses)) if ses else None
    diff = ours - base
    return {"quantity": quantity, "key": key or quantity, "unit": unit, "ours": ours, "baseline": base,
            "se_ours": se_a, "se_baseline": se_b, "diff": diff, "se_combined": se,
            "diff_in_se": diff / se if se else None}


def _rig_rows(ours: dict[str, Any], base: dict[str, Any], pairs: list[tuple[str, str]], notes: list[str]
              ) -> list[dict[str, Any] | None]:
    """Rows of a comparison where either file is a rig: the pooled ``rig`` errors, each matched
    camera's pose to the reference camera (``CAMERA.rx_deg`` .. ``CAMERA.tz_mm`` with SEs,
    ``CAMERA.rotation_deg``, ``CAMERA.t_mm``) and each ToF camera's depth model
    (``CAMERA.depth.scale`` ...). Cameras are matched by name (:func:`match_cameras`)."""
    from ..formats.results import rig_view
    from .stats import rig_errors, rig_extrinsics_params, rotation_diff_deg

    rows: list[dict[str, Any] | None] = []
    ra, rb = rig_errors(ours), rig_errors(base)
    if ra and rb:
        for k in ("rms_px", "mean_px"):
            rows.append(_row(f"rig.{k}", ra.get(k), rb.get(k), unit="px"))
    va, vb = rig_view(ours), rig_view(base)
    same_ref = va["reference"] == vb["reference"]
    if not same_ref:
        notes.append(f"poses not compared: the reference cameras differ ({va['reference']!r} in ours, "
                     f"{vb['reference']!r} in the baseline).")
    for a, b in pairs:
        ca, cb = va["cameras"][a], vb["cameras"][b]
        if same_ref and a == b and a != va["reference"] and ca.get("extrinsics") and cb.get("extrinsics"):
            ea, eb = rig_extrinsics_params(ca["extrinsics"]), rig_extrinsics_params(cb["extrinsics"])
            for p, q in zip(ea["params"], eb["params"]):
                rows.append(_row(f"{a}.{p['name']}", p["value"], q["value"], p["se"], q["se"], p["unit"]))
            rows.append({"quantity": f"{a}.rotation_deg (rotation between the two R)", "key": f"{a}.rotation_deg",
                         "unit": "deg", "ours": None, "baseline": None, "se_combined": None, "diff_in_se": None,
                         "diff": rotation_diff_deg(ea["R"], eb["R"])})
            rows.append({"quantity": f"{a}.t_mm (|t_ours - t_baseline|)", "key": f"{a}.t_mm", "unit": "mm",
                         "ours": None, "baseline": None, "se_combined": None, "diff_in_se": None,
                         "diff": float(np.linalg.norm(np.subtract(ea["t_mm"], eb["t_mm"])))})
        if ca["kind"] == "tof" and cb["kind"] == "tof":
            da, db = depth_summary(ours, a), depth_summary(base, b)
            if da and db:
                pa = {p["name"]: p for p in da["params"]}
                pb = {p["name"]: p for p in db["params"]}
                for n in ("scale", "offset_mm"):
                    if n in pa and n in pb:
                        rows.append(_row(f"{a}.depth.{n}", pa[n]["value"], pb[n]["value"], pa[n]["se"],
                                         pb[n]["se"], pa[n]["unit"]))
                rows.append(_row(f"{a}.depth.residual_rms_mm", da.get("residual_rms_mm"), db.get("residual_rms_mm"),
                                 unit="mm"))
    return rows


def compare(ours: dict[str, Any], base: dict[str, Any], *, label: str = "baseline") -> dict[str, Any]:
    """Compare two results dicts quantity by quantity (see module docstring)."""
    rows: list[dict[str, Any] | None] = []
    pairs, notes = match_cameras(ours, base)
    for a, b in pairs:
        ca, cb = ours["cameras"][a], base["cameras"][b]
        pa = {p["name"]: p for p in camera_params(ca)}
        pb = {p["name"]: p for p in camera_params(cb)}
        for n in ("fx", "fy", "cx", "cy", "skew", *DIST_NAMES):
            if n in pa and n in pb:
                rows.append(_row(f"{a}.{n}", pa[n]["value"], pb[n]["value"], pa[n]["se"], pb[n]["se"],
                                 pa[n]["unit"]))
        ea, eb = camera_errors(ours, a), camera_errors(base, b)
        for k in ("rms_px", "mean_px"):
            rows.append(_row(f"{a}.{k}", ea.get(k), eb.get(k), unit="px"))
        for i, ax in enumerate("xy"):
            rows.append(_row(f"{a}.std_{ax}_px", (ea.get("std_xy_px") or [None, None])[i],
                             (eb.get("std_xy_px") or [None, None])[i], unit="px"))
        try:
            pdiff = projection_diff(ca, cb)
            rows.append({"quantity": f"{a}.proj_px (max over image)", "key": f"{a}.proj_px", "unit": "px",
                         "ours": None, "baseline": None, "diff": pdiff["max_px"], "se_combined": None,
                         "diff_in_se": None})
        except InputError as e:
            notes.append(f"{a}: {e}.")
        region = coverage_points(ours, a)
        if region is not None and tuple(ca.get("image_size", ())) == tuple(cb.get("image_size", ())):
            try:
                pdiff = projection_diff(ca, cb, region_px=region)
                rows.append({"quantity": f"{a}.proj_cov_px", "key": f"{a}.proj_cov_px", "unit": "px",
                             "ours": None, "baseline": None, "diff": pdiff["max_px"], "se_combined": None,
                             "diff_in_se": None})
            except InputError as e:
                notes.append(f"{a}: {e}.")
    sa, sb = stereo_errors(ours), stereo_errors(base)
    if sa and sb:
        for k in ("rms_px", "mean_px"):
            rows.append(_row(f"stereo.{k}", sa.get(k), sb.get(k), unit="px"))
    from ..formats.results import is_rig

    if is_rig(ours) or is_rig(base):
        rows += _rig_rows(ours, base, pairs, notes)
        return {"label": label, "source_format": base.get("source_format", "tofcal"),
                "rows": [r for r in rows if r is not None], "notes": notes,
                "camera_pairs": [list(p) for p in pairs]}
    xa = (ours.get("extrinsics") or {}).get("tof_to_rgb")
    xb = (base.get("extrinsics") or {}).get("tof_to_rgb")
    if xa and xb:
        ea, eb = extrinsics_params(xa), extrinsics_params(xb)
        for p, q in zip(ea["params"], eb["params"]):
            rows.append(_row(p["name"], p["value"], q["value"], p["se"], q["se"], p["unit"]))
        from .stats import rotation_diff_deg

        rows.append({"quantity": "r_deg (rotation between the two R)", "key": "r_deg", "unit": "deg",
                     "ours": None, "baseline": None, "se_combined": None, "diff_in_se": None,
                     "diff": rotation_diff_deg(ea["R"], eb["R"])})
        rows.append({"quantity": "t_mm (|t_ours - t_baseline|)", "key": "t_mm", "unit": "mm",
                     "ours": None, "baseline": None, "se_combined": None, "diff_in_se": None,
                     "diff": float(np.linalg.norm(np.subtract(ea["t_mm"], eb["t_mm"])))})
    da, db = depth_summary(ours), depth_summary(base)
    if da and db:
        pa = {p["name"]: p for p in da["params"]}
        pb = {p["name"]: p for p in db["params"]}
        for n in ("scale", "offset_mm"):
            if n in pa and n in pb:
                rows.append(_row(f"depth.{n}", pa[n]["value"], pb[n]["value"], pa[n]["se"], pb[n]["se"],
                                 pa[n]["unit"]))
        rows.append(_row("depth.residual_rms_mm", da.get("residual_rms_mm"), db.get("residual_rms_mm"), unit="mm"))
    return {"label": label, "source_format": base.get("source_format", "tofcal"),
            "rows": [r for r in rows if r is not None], "notes": notes,
            "camera_pairs": [list(p) for p in pairs]}
