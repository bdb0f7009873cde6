"""The floating-camera benchmark (issue 14): ``tofcal.refine.refine_shot`` on ``tofcal synth --scene
--rig phone --ois`` sets against the per-shot truth, side by side with the two things a user would
do instead on the same shot:

- **offline**: keep the offline calibration (the error of ignoring OIS);
- **pnp**: ``cv2.solvePnPRansac`` with the offline intrinsics (pose only) on the same point pairs
  (refine_shot's own first step, refined on its inliers with cv2.solvePnPRefineLM).

Per shot: principal point, focal length and rotation errors against the truth, and the
projection error of true 3-D points over the image (the main camera's pixel grid back-projected
with its true depth through the true shot camera, reprojected with each method's camera) as RMS,
99th percentile and maximum; time per shot. A 12 MP shot (the phone at scale 1, rendered with
less supersampling: only its time and numbers, no goal but the time) gives the time per 12 MP
shot. Sets are cached under ``bench/out/sets/`` like the depth sets (bench/depth.py).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from .common import log, sets_root, summarize

_MARKER = ".rendered-by"


def _cfg(scale: float, seed: int, n_views: int, synth: dict[str, Any] | None = None):
    from tofcal.synth import SynthConfig
    from tofcal.synth_rigs import RigSynthConfig

    return RigSynthConfig(rig="phone", scale=float(scale), synth=SynthConfig(n_views=int(n_views), seed=int(seed),
                                                                          **(synth or {})))


def _code_hash() -> str:
    from .common import _RENDER_SOURCES, render_code_hash

    return render_code_hash(_RENDER_SOURCES + ("synth_rigs.py", "synth_scene.py"))


def set_dir(cfg) -> Path:
    from .depth import _key

    return sets_root() / f"ois-phone-x{cfg.scale:g}-seed{cfg.synth.seed}-{cfg.synth.n_views}v-{_key(cfg.to_dict())}" / "set"


def ensure_set(cfg) -> tuple[Path, bool]:
    """The rendered OIS set of ``cfg`` (rendered now unless cached with the same rendering code)."""
    from tofcal.synth_scene import OisSpec, synthesize_scene

    folder = set_dir(cfg)
    m = folder / _MARKER
    if (folder / "calib.json").is_file() and m.is_file() and m.read_text().strip() == _code_hash():
        return folder, False
    log(f"refine: rendering {folder.parent.name}")
    tmp = folder.with_name(folder.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    synthesize_scene(cfg, tmp, ois=OisSpec(), argv=["bench/refine.py", "render", folder.parent.name])
    (tmp / _MARKER).write_text(_code_hash() + "\n")
    shutil.rmtree(folder, ignore_errors=True)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(folder)
    return folder, True


def projection_errors(res, shot: dict[str, Any], z_true: np.ndarray, *, step: int = 7) -> dict[str, np.ndarray]:
    """|method - truth| projection (px) of true 3-D points over the image, per method."""
    from tofcal.camera import CameraModel
    from tofcal.geometry import pixel_grid, undistort_pixels

    m = CameraModel.from_dict(shot, name="main")
    R, t = np.array(shot["extrinsics"]["R"]), np.array(shot["extrinsics"]["t_mm"])
    px = pixel_grid(m.width, m.height)[::step]
    xy = undistort_pixels(px, m)
    X_ref = (np.column_stack([xy, np.ones(len(xy))]) * z_true.ravel()[::step][:, None]) @ R.T + t

    def err(model, R_ref_cam, t_ref_cam):
        return np.linalg.norm(model.project((X_ref - t_ref_cam) @ R_ref_cam) - px, axis=1)

    return {"refined": err(res.model, res.R_ref_cam, res.t_ref_cam_mm),
            "offline": err(res.offline, res.R_ref_cam_offline, res.t_ref_cam_offline_mm),
            "pnp": err(res.offline, res.pnp_R_ref_cam, res.pnp_t_ref_cam_mm)}


def z_scores(res, shot) -> dict[str, list[float]]:
    """The refined camera's errors in units of its reported standard errors: cx, cy and the
    rotation error's rotation vector (x, y: the tilt axes) against res.std (calibrated
    uncertainty: RMS about 1 over shots)."""
    from tofcal.camera import CameraModel
    from tofcal.geometry import rvec_from_R

    m = CameraModel.from_dict(shot, name="main")
    d = rvec_from_R(res.R_ref_cam.T @ np.array(shot["extrinsics"]["R"]))  # in the camera frame, rad
    s_r = np.radians(res.std["rvec_deg"])
    return {"pp": [(res.model.cx - m.cx) / res.std["cx"], (res.model.cy - m.cy) / res.std["cy"]],
            "rot": [float(d[i] / s_r[i]) for i in (0, 1)]}


def _camera_errors(model, R_ref_cam, shot) -> dict[str, float]:
    from tofcal.camera import CameraModel
    from tofcal.geometry import rotation_angle_deg

    m = CameraModel.from_dict(shot, name="main")
    return {"pp_err_px": float(max(abs(model.cx - m.cx), abs(model.cy - m.cy))),
            "f_err_rel": float(max(abs(model.fx / m.fx - 1), abs(model.fy / m.fy - 1))),
            "rot_err_deg": rotation_angle_deg(R_ref_cam, np.array(shot["extrinsics"]["R"]))}


def evaluate_set(folder: Path, *, flow_methods=("dis", "farneback")) -> list[dict[str, Any]]:
    """Per shot of one OIS set: each method's errors and the time of refine_shot."""
    from tofcal.capture import read_depth, read_image
    from tofcal.formats.results import read_results
    from tofcal.refine.shot import RefineError, RefineOptions, refine_shot

    calib = read_results(folder / "calib.json")
    truth = json.loads((folder / "truth.json").read_text())
    rows = []
    for v in truth["views"]:
        stem, shot = v["view"], v["ois"]
        imgs = [read_image(folder / c / f"{stem}.png") for c in ("main", "wide")]
        depth = read_depth(folder / "depth" / f"{stem}.png")
        amp = read_image(folder / "ir" / f"{stem}.png")
        z = np.load(folder / "truth" / "main" / f"{stem}.npy").astype(float)
        row: dict[str, Any] = {"set": folder.parent.name, "view": stem, "size": shot["image_size"], "moved": shot["moved"]}
        for fm in flow_methods:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                res = refine_shot(calib, *imgs, depth, amplitude=amp, options=RefineOptions(flow_method=fm))
            except RefineError as e:
                row[fm] = {"refused": str(e)}
                continue
            t, c = time.perf_counter() - t0, time.process_time() - c0
            e = projection_errors(res, shot, z)
            methods = {"refined": _camera_errors(res.model, res.R_ref_cam, shot),
                       "offline": _camera_errors(res.offline, res.R_ref_cam_offline, shot),
                       "pnp": _camera_errors(res.offline, res.pnp_R_ref_cam, shot)}
            for k, a in e.items():
                methods[k].update({"proj_rms_px": float(np.sqrt(np.mean(a ** 2))), "proj_p99_px": float(np.percentile(a, 99)),
                                   "proj_max_px": float(a.max())})
            row[fm] = {"methods": methods, "time_s": t, "cpu_s": c, "inliers": res.inliers, "pairs": res.n_pairs,
                       "residual_px": res.residual_px, "flow_noise_px": res.stats.get("flow_noise_px"),
                       "std": {k: res.std[k] for k in ("fx", "cx", "cy")} | {"rot_deg": float(np.linalg.norm(res.std["rvec_deg"]))},
                       "held": list(res.held), "warnings": res.warnings, "z": z_scores(res, shot),
                       "ratio_offline": methods["offline"]["proj_rms_px"] / methods["refined"]["proj_rms_px"],
                       "ratio_pnp": methods["pnp"]["proj_rms_px"] / methods["refined"]["proj_rms_px"]}
            r = row[fm]["methods"]["refined"]
            log(f"  refine {folder.parent.name} {stem} {fm}: pp {r['pp_err_px']:.3f} px, f {100 * r['f_err_rel']:.4f} %, "
                f"rot {r['rot_err_deg']:.4f} deg, proj rms {r['proj_rms_px']:.3f} / p99 {r['proj_p99_px']:.3f} px "
                f"(offline {row[fm]['methods']['offline']['proj_rms_px']:.2f}, pnp "
                f"{row[fm]['methods']['pnp']['proj_rms_px']:.2f}) in {t:.1f} s")
        rows.append(row)
    return rows


def aggregate(rows: list[dict[str, Any]], fm: str = "dis") -> dict[str, Any]:
    ok = [r[fm] for r in rows if "methods" in r.get(fm, {})]
    out: dict[str, Any] = {"n_shots": len(rows), "n_refined": len(ok)}
    if not ok:
        return out
    out["methods"] = {m: {k: summarize(o["methods"][m][k] for o in ok) for k in ok[0]["methods"][m]}
                      for m in ("refined", "offline", "pnp")}
    for k in ("time_s", "cpu_s", "ratio_offline", "ratio_pnp", "flow_noise_px", "inliers"):
        out[k] = summarize(o[k] for o in ok)
    out["std_rot_deg"] = summarize(o["std"]["rot_deg"] for o in ok)
    out["std_pp_px"] = summarize(max(o["std"]["cx"], o["std"]["cy"]) for o in ok)
    # calibrated uncertainty: RMS over shots and axes of error / reported standard error
    for k in ("pp", "rot"):
        z = [v for o in ok for v in o["z"][k]]
        out[f"z_rms_{k}"] = float(np.sqrt(np.mean(np.square(z))))
        out[f"z_n_{k}"] = len(z)
    return out


def run_refine(plan: dict[str, Any]) -> dict[str, Any]:
    """The refine section: each plan entry {scale, seeds, n_views[, synth]} rendered (cached) and
    evaluated with DIS and Farneback; ``speed``: ``n_views`` (default 1) shots at ``scale``, timed (dis only)."""
    out: dict[str, Any] = {"entries": []}
    for e in plan.get("sets", []):
        rows = []
        for seed in e["seeds"]:
            folder, _ = ensure_set(_cfg(e["scale"], seed, e["n_views"], e.get("synth")))
            rows += evaluate_set(folder, flow_methods=tuple(e.get("flow", ("dis", "farneback"))))
        out["entries"].append({"scale": e["scale"], "rows": rows, "dis": aggregate(rows, "dis"),
                               "farneback": aggregate(rows, "farneback") if "farneback" in e.get("flow", ("dis", "farneback")) else None})
    sp = plan.get("speed")
    if sp:
        folder, _ = ensure_set(_cfg(sp["scale"], sp.get("seed", 0), sp.get("n_views", 1), sp.get("synth")))
        rows = evaluate_set(folder, flow_methods=("dis",))
        out["speed"] = {"scale": sp["scale"], "synth": sp.get("synth"), "rows": rows, "dis": aggregate(rows, "dis")}
    return out
