"""Issue 18: coded boards (ChArUco, AprilGrid) and partial views.

Two parts, on synthetic renders with known truth (tofcal.synth):

- **Detection** per board kind, in RGB and in ToF IR at each planned size: the fraction of
  views found (enough points for a pose) and the corner error against the renderer's truth,
  for tofcal (tofcal.detect.charuco.detect_coded) and for OpenCV's detector alone
  (``detect_opencv_only``: cv2.aruco.CharucoDetector / ArucoDetector on the image as it is,
  16-bit scaled min-max). A view counts as found by OpenCV with >= 6 points, as tofcal's.
- **What partial views buy**: two pair sets of the same seed and size, the first
  ``n_views - n_partial`` views identical; the rest are whole-board views in one set and
  views with the board a quarter to a half outside the RGB image in the other. Each is
  calibrated jointly (tofcal.calibrate.calibrate_pair, depth residuals on) and compared with
  the truth (tofcal.report.truth.compare_to_truth: extrinsics, depth correction, intrinsics;
  the goals of the checkerboard rig apply to the partial-view sets, mean over the plan's
  seeds like the checkerboard rows) and each camera's
  estimate: the projection difference of the true rays through the
  image corners (the outer 15 % x 15 % of each corner) and over the whole image (the
  distortion error: intrinsics + distortion against the truth), px RMS.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .common import log


def _errors(ids: np.ndarray, px: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(px - truth[ids], axis=1) if len(ids) else np.zeros(0)


def detection_config(spec: str, camera: str, size: tuple[int, int], n_views: int, seed: int, *,
                     distance_mm: tuple[float, float] | None = None, margin_px: float = 10.0) -> dict[str, Any]:
    """Detection rate and corner error of tofcal and of OpenCV alone on ``n_views`` renders
    (``distance_mm``: the board-centre distance range, default synth's for the board)."""
    from tofcal.detect.charuco import MIN_POINTS, detect_coded, detect_opencv_only
    from tofcal.geometry import compose, invert, project_points
    from tofcal.synth import SynthConfig, render_rgb, render_tof, sample_poses, true_rig

    kw = {"rgb_size": size, "tof_size": (320, 240)} if camera == "rgb" else {"rgb_size": (320, 240), "tof_size": size}
    cfg = SynthConfig(board=spec, n_views=n_views, seed=seed, distance_mm=distance_mm, border_margin_px=margin_px, **kw)
    rig = true_rig(cfg)
    poses = sample_poses(cfg, rig)
    b = cfg.board_obj
    obj = b.object_points()
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    found = {"tofcal": 0, "opencv": 0}
    errs: dict[str, list[np.ndarray]] = {"tofcal": [], "opencv": []}
    common: dict[str, list[np.ndarray]] = {"tofcal": [], "opencv": []}
    n_pts = {"tofcal": 0, "opencv": 0}
    times = []
    for i, p in enumerate(poses):
        if camera == "rgb":
            img = render_rgb(p, rig, cfg, np.random.default_rng([seed, 100, i]))
            truth = project_points(obj @ p.R_rgb_board.T + p.t_rgb_board_mm, rig.rgb)
        else:
            img, _ = render_tof(p, rig, cfg, np.random.default_rng([seed, 200, i]))
            R, t = compose(R_tof_rgb, t_tof_rgb, p.R_rgb_board, p.t_rgb_board_mm)
            truth = project_points(obj @ R.T + t, rig.tof)
        t0 = time.perf_counter()
        d = detect_coded(img, b, camera=camera)
        times.append(time.perf_counter() - t0)
        ids_cv, px_cv = detect_opencv_only(img, b)
        if d.found:
            found["tofcal"] += 1
            errs["tofcal"].append(_errors(d.ids, d.points_px, truth))
            n_pts["tofcal"] += d.n_points
        if len(ids_cv) >= MIN_POINTS:
            found["opencv"] += 1
            errs["opencv"].append(_errors(ids_cv, px_cv, truth))
            n_pts["opencv"] += len(ids_cv)
        both = np.intersect1d(d.ids, ids_cv) if d.found and len(ids_cv) >= MIN_POINTS else np.zeros(0, int)
        if len(both):
            pos = {int(k): j for j, k in enumerate(ids_cv)}
            common["tofcal"].append(_errors(both, d.points_px[np.searchsorted(d.ids, both)], truth))
            common["opencv"].append(np.linalg.norm(px_cv[[pos[int(k)] for k in both]] - truth[both], axis=1))

    def stats(e: list[np.ndarray]) -> dict[str, Any]:
        a = np.concatenate(e) if e else np.zeros(0)
        return {"n": int(len(a)), "median_px": float(np.median(a)) if len(a) else None,
                "p95_px": float(np.percentile(a, 95)) if len(a) else None}

    return {"board": spec, "kind": b.kind, "camera": camera, "size": list(size), "n_views": n_views, "seed": seed,
            "distance_mm": list(distance_mm) if distance_mm else None,
            "methods": {m: {"found": found[m], "rate": found[m] / n_views, "points": n_pts[m],
                            "error": stats(errs[m]), "error_common": stats(common[m])} for m in found},
            "time_s": {"median": float(np.median(times)), "max": float(np.max(times))}}


def _projection_errors(est, truth, *, step: int = 8, corner: float = 0.15) -> dict[str, float]:
    """RMS px difference of the true rays projected by ``est`` against the truth pixels,
    over the image corners and over the whole image."""
    from tofcal.geometry import project_points, undistort_pixels

    w, h = truth.image_size
    u, v = np.meshgrid(np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float))
    px = np.column_stack([u.ravel(), v.ravel()])
    xy = undistort_pixels(px, truth)
    ok = np.all(np.isfinite(xy), axis=1)
    P = np.column_stack([xy, np.ones(len(xy))])[ok]
    d = np.linalg.norm(project_points(P, est) - px[ok], axis=1)
    fu, fv = px[ok, 0] / (w - 1), px[ok, 1] / (h - 1)
    corners = (np.minimum(fu, 1 - fu) <= corner) & (np.minimum(fv, 1 - fv) <= corner)
    return {"corner_rms_px": float(np.sqrt(np.mean(d[corners] ** 2))),
            "image_rms_px": float(np.sqrt(np.mean(d ** 2))), "max_px": float(d.max())}


def _calibrated_set(base: dict[str, Any], name: str, n_partial: int, *, work: Path, jobs: int | None) -> dict[str, Any]:
    """Render (cached) and calibrate one pair set; its errors against the truth."""
    from tofcal.calibrate import PairJobOptions, calibrate_pair
    from tofcal.camera import CameraModel
    from tofcal.report.truth import compare_to_truth
    from tofcal.synth import SynthConfig, synthesize

    folder = work / f"{name}-{base['board'].replace(':', '_')}-{base['n_views']}v-s{base['seed']}"
    cfg = SynthConfig(**base, partial_views=n_partial)
    t0 = time.perf_counter()
    if not (folder / "truth.json").is_file():
        synthesize(cfg, folder, force=folder.exists())
    truth = __import__("json").loads((folder / "truth.json").read_text())
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        cal = calibrate_pair(folder, cfg.board_obj, PairJobOptions(jobs=jobs))
    except Exception as e:  # a failed solve is a result, reported as such
        return {"ok": False, "seed": base["seed"], "error": f"{type(e).__name__}: {e}"}
    t_cal = time.perf_counter() - t0
    cams = {}
    for cam in ("rgb", "tof"):
        est = CameraModel.from_dict(cal.results["cameras"][cam])
        tr = CameraModel.from_dict(truth["cameras"][cam])
        det_cam = "rgb" if cam == "rgb" else "ir"
        found = [d for d in cal.detections.of(det_cam) if d.found]
        cams[cam] = {**_projection_errors(est, tr), "views_found": len(found),
                     "points": int(sum(d.n_points for d in found)),
                     "k1_err": float(est.dist[0] - tr.dist[0])}
    cmp = compare_to_truth(cal.results, truth)
    for cam in ("rgb", "tof"):
        cams[cam].update({k: float(cmp["cameras"][cam][k]) for k in ("fx_pct", "fy_pct", "cx_px", "cy_px")})
    out = {"ok": True, "seed": base["seed"], "n_views": base["n_views"], "n_partial": n_partial, "cameras": cams,
           "t_err_mm": float(cmp["t_err_mm"]), "r_err_deg": float(cmp["r_err_deg"]),
           "depth_err_mm": float(cmp["depth_err_mm"]),
           "times_s": {"render": t_render, "calibrate": t_cal}}
    log(f"coded: {name} set, seed {base['seed']}: t {out['t_err_mm']:.3f} mm, depth {out['depth_err_mm']:.3f} mm, "
        f"rgb corners {cams['rgb']['corner_rms_px']:.3f} px, tof corners {cams['tof']['corner_rms_px']:.3f} px")
    return out


#: the accuracy figures averaged over the seeds of the partial-view sets (the checkerboard
#: rig's goals are means over seeds too)
MEAN_KEYS = ("t_err_mm", "r_err_deg", "depth_err_mm")


def partial_value(spec: dict[str, Any], *, work: Path, jobs: int | None) -> dict[str, Any]:
    """Calibrate the whole-board-only and the partial-view set of the first seed (per camera,
    the projection difference to the truth: corners, whole image), and the partial-view set
    of every seed in ``spec["seeds"]`` (default: ``spec["seed"]``); ``mean``: their mean
    errors (extrinsics, depth correction, the worse of fx / fy per camera)."""
    seeds = [int(x) for x in spec.get("seeds", [spec.get("seed", 0)])]
    out: dict[str, Any] = {"spec": dict(spec), "sets": {}, "partial_seeds": []}
    base = dict(board=spec["board"], n_views=spec["n_views"], seed=seeds[0],
                rgb_size=tuple(spec.get("rgb_size", (1280, 960))), tof_size=tuple(spec.get("tof_size", (320, 240))))
    for name, n_partial in (("whole", 0), ("partial", spec["n_partial"])):
        out["sets"][name] = _calibrated_set(base, name, n_partial, work=work, jobs=jobs)
    out["partial_seeds"].append(out["sets"]["partial"])
    for seed in seeds[1:]:
        out["partial_seeds"].append(_calibrated_set({**base, "seed": seed}, "partial", spec["n_partial"],
                                                    work=work, jobs=jobs))
    ok = [s for s in out["partial_seeds"] if s.get("ok")]
    if ok and len(ok) == len(out["partial_seeds"]):
        mean = {k: float(np.mean([s[k] for s in ok])) for k in MEAN_KEYS}
        for cam in ("rgb", "tof"):
            mean[f"{cam}_f_pct"] = float(np.mean([max(abs(s["cameras"][cam]["fx_pct"]), abs(s["cameras"][cam]["fy_pct"]))
                                                  for s in ok]))
        out["mean"] = {**mean, "seeds": [s["seed"] for s in ok]}
    return out


def run_coded(plan: dict[str, Any], *, work: Path, jobs: int | None = None) -> dict[str, Any]:
    """The section: ``plan`` = {"boards": [spec], "rgb_sizes": [(w, h)], "ir_sizes": [(w, h)],
    "n_views": n, "seed": s, "near": {"WxH": (near, far)} (IR sizes also run with the board
    at this distance range, 3 px border margin), "partial": {"board", "n_views", "n_partial",
    "seeds", "rgb_size", "tof_size"} or None}."""
    from tofcal.errors import InputError

    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in plan["boards"]:
        for cam, sizes in (("rgb", plan.get("rgb_sizes", [(1280, 960)])), ("ir", plan.get("ir_sizes", [(320, 240)]))):
            for size in sizes:
                near = (plan.get("near") or {}).get(f"{size[0]}x{size[1]}") if cam == "ir" else None
                for dist in (None, near) if near else (None,):
                    try:
                        r = detection_config(spec, cam, tuple(size), plan["n_views"], plan.get("seed", 0),
                                             distance_mm=tuple(dist) if dist else None,
                                             margin_px=3.0 if dist else 10.0)
                    except InputError as e:  # synth could not place the views: no row, said so
                        log(f"coded: {spec} {cam} {size[0]}x{size[1]}: not run ({e})")
                        continue
                    m = r["methods"]
                    log(f"coded: {spec} {cam} {size[0]}x{size[1]}{' near' if dist else ''}: tofcal "
                        f"{m['tofcal']['found']}/{r['n_views']} median {m['tofcal']['error']['median_px']}, OpenCV "
                        f"{m['opencv']['found']}/{r['n_views']} median {m['opencv']['error']['median_px']}")
                    rows.append(r)
    out: dict[str, Any] = {"detection": rows}
    if plan.get("partial"):
        out["partial"] = partial_value(plan["partial"], work=work / "partial", jobs=jobs)
    return out
