"""The N-camera benchmark (issue 12): tofcal's rig solve against cv2.calibrateMultiview and
mrcal's one multi-camera optimization, on the same detections of the same rendered sets.

Sets: ``tofcal.synth_rigs`` rigs (``robot``: left / right colour 1280x960 ~60 mm apart and a
176x144 ToF; ``phone``: main colour camera, a ~120 deg Kannala-Brandt ultra-wide and a ToF,
every image size times the plan's ``scale``), rendered once and cached under
``bench/out/sets/`` (:func:`ensure_rig_sets`). Per set the board is detected once
(``tofcal.detect.stage.detect_set``, saved as detections.json) and every method solves from
those detections:

- ``tofcal_depth`` / ``tofcal_nodepth``: ``tofcal.calibrate.calibrate_rig`` with default
  options (depth residuals on) and with ``use_depth=False``, given the detections file;
- ``opencv_multiview``: ``cv2.calibrateMultiview`` (OpenCV 5) on every camera's full-board
  corners per view, the detection mask for views a camera missed, board in metres
  (CALIBRATION-NOTES.md: in mm it fails with "Pattern points are collinear"), its own
  intrinsics initialization; results back in mm;
- ``mrcal``: one ``mrcal.optimize`` over all cameras on the same full-board corners, seeded
  by ``mrcal.seed_stereographic`` and refined in stages (intrinsics core, then the lens
  model), no outlier rejection or regularization.

Each result becomes a v2-like results dict (``cameras.<name>``: K, dist, lens_model,
image_size, extrinsics {to, R, t_mm} with X_ref = R X_cam + t) scored by
``tofcal.report.truth_rig.compare_rig_to_truth``. A method that cannot run on a set is a
row with its error string, never an exception.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .common import log, sets_root, summarize

#: the methods, in table order: key -> label
RIG_METHODS = {
    "tofcal_depth": "tofcal calibrate_rig (depth residuals)",
    "tofcal_nodepth": "tofcal calibrate_rig, use_depth=False",
    "tofcal_pinhole": "tofcal calibrate_rig, opencv5 for the fisheye cameras",
    "opencv_multiview": "cv2.calibrateMultiview",
    "mrcal": "mrcal.optimize (all cameras)",
}
#: the per-camera error metrics of the table (compare_rig_to_truth keys, as |value|)
RIG_METRICS = ("t_err_mm", "r_err_deg", "f_err_pct", "pp_px", "proj_max_px", "depth_err_mm")


# --- configurations and the set cache ----------------------------------------------------------

def rig_config(rig: str, *, seed: int, n_views: int, scale: float = 1.0, synth: dict[str, Any] | None = None):
    """A tofcal.synth_rigs.RigSynthConfig (board checkerboard 9x6 / 40 mm unless ``synth`` says)."""
    from tofcal.synth import SynthConfig
    from tofcal.synth_rigs import RigSynthConfig

    return RigSynthConfig(rig=rig, scale=float(scale), synth=SynthConfig(n_views=int(n_views), seed=int(seed),
                                                                      **(synth or {})))


def plan_rig_configs(plan_rig: list[dict[str, Any]] | None) -> list:
    """The RigSynthConfigs of a plan's ``rig`` entries ({rig, scale, seeds, n_views, synth})."""
    out = []
    for e in plan_rig or []:
        for s in e["seeds"]:
            out.append(rig_config(e["rig"], seed=s, n_views=e["n_views"], scale=e.get("scale", 1.0),
                                  synth=e.get("synth")))
    return out


def rig_set_name(cfg) -> str:
    """Cache folder name. The view plan of a rig depends on the number of views (its special
    views are spread over the set), so unlike the pair's sets n_views is part of the key."""
    key = hashlib.sha1(json.dumps(cfg.to_dict(), sort_keys=True, default=str).encode()).hexdigest()[:10]
    return f"rig-{cfg.rig}-x{cfg.scale:g}-seed{cfg.synth.seed}-{cfg.synth.n_views}v-{key}"


_MARKER = ".rendered-by"


def rig_render_code_hash() -> str:
    """The code a rendered rig set depends on: common's render sources plus the rig presets."""
    from .common import _RENDER_SOURCES, render_code_hash

    return render_code_hash(_RENDER_SOURCES + ("synth_rigs.py",))


def _complete(folder: Path) -> bool:
    t = folder / "truth.json"
    if not t.is_file():
        return False
    try:
        truth = json.loads(t.read_text())
    except (OSError, ValueError):
        return False
    files = truth.get("files") or {}
    return bool(files) and all((folder / f).is_file() for f in files)


def _camera_folders(cameras) -> dict[str, tuple[str, ...]]:
    """Capture folders per camera in the SCHEMA-V2 layout: a colour camera's images in the
    folder named like it; the first ToF camera's in ir/ and depth/, another's <name>.ir/..."""
    out: dict[str, tuple[str, ...]] = {}
    first_tof = next((n for n, c in cameras.items() if c.kind == "tof"), None)
    for name, cam in cameras.items():
        if cam.kind == "color":
            out[name] = (name,)
        else:
            out[name] = ("ir", "depth") if name == first_tof else (f"{name}.ir", f"{name}.depth")
    return out


def spot_check_rig(folder: Path) -> tuple[bool, str]:
    """Does the current code still render this cached rig set? (when the code hash changed)

    Recomputes the truth (cameras, poses, true projections) of every view and renders view
    0 of every camera again, comparing with the cached truth.json and pixels.
    """
    import cv2

    from tofcal.rig import DepthModel
    from tofcal.synth import sample_rig_poses
    from tofcal.synth_rigs import RigSynthConfig, plan_views, render_rig_view, rig_truth_dict

    try:
        truth = json.loads((folder / "truth.json").read_text())
        synth = {k: v for k, v in truth["synth"].items() if k != "resolved"}
        cfg = RigSynthConfig.from_dict(synth)
        if rig_set_name(cfg) != folder.parent.name:
            return False, "configuration changed"
        cameras, reference = cfg.cameras()
        scfg = cfg.synth
        poses = sample_rig_poses(scfg, cameras, plan_views(cfg.rig, cameras, reference, scfg.n_views))
        new = json.loads(json.dumps(rig_truth_dict(cfg, cameras, reference, poses), default=lambda o: o.tolist()))
        for k in ("cameras", "views", "rig"):
            if new.get(k) != truth.get(k):
                return False, f"truth.json {k} differs"
        images = render_rig_view(poses[0], cameras, scfg, view=0,
                                 depth_model=DepthModel(scale=scfg.depth_scale, offset_mm=scfg.depth_offset_mm))
        folders = _camera_folders(cameras)
        for name, img in images.items():
            for sub, a in zip(folders[name], img if cameras[name].kind == "tof" else (img,)):
                old = cv2.imread(str(folder / sub / "0000.png"), cv2.IMREAD_UNCHANGED)
                if old is None or old.shape != a.shape or not np.array_equal(old, a):
                    return False, f"{sub}/0000.png differs"
    except Exception as e:  # noqa: BLE001 - anything unexpected: render again
        return False, f"{type(e).__name__}: {e}"
    return True, "same truth and view 0 pixels"


def _render(cfg_dict: dict[str, Any], dest: str) -> str:
    """Render one rig set into ``dest`` (a temporary folder renamed). A pool task."""
    from tofcal.synth_rigs import RigSynthConfig, synthesize_rig

    cfg = RigSynthConfig.from_dict(cfg_dict)
    dest_p = Path(dest)
    tmp = dest_p.with_name(dest_p.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    synthesize_rig(cfg, tmp, argv=["bench/rig.py", "render", rig_set_name(cfg)])
    (tmp / _MARKER).write_text(rig_render_code_hash() + "\n")
    shutil.rmtree(dest_p, ignore_errors=True)
    tmp.rename(dest_p)
    return dest


def rig_set_dir(cfg, *, root: Path | None = None) -> Path:
    """Folder of the rendered set of ``cfg`` (whether or not it is rendered yet)."""
    return (root or sets_root()) / rig_set_name(cfg) / "set"


def ensure_rig_sets(cfgs: Iterable, *, root: Path | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Render the rig sets of ``cfgs`` not cached yet (one process per set, up to ``jobs``).

    A cached set whose rendering code changed is kept when :func:`spot_check_rig` passes.
    Returns {"rendered": {set name: views}, "revalidated": {set name: reason}, "seconds"}.
    """
    t0 = time.perf_counter()
    want = {rig_set_name(c): c for c in cfgs}
    checked: dict[str, str] = {}
    todo = []
    for k, c in want.items():
        folder = rig_set_dir(c, root=root)
        marker = folder / _MARKER
        if _complete(folder) and marker.is_file() and marker.read_text().strip() != rig_render_code_hash():
            ok, why = spot_check_rig(folder)
            checked[k] = ("kept: " if ok else "rendered again: ") + why
            log(f"cached rig set {k}: rendering code changed; {checked[k]}")
            if ok:
                marker.write_text(rig_render_code_hash() + "\n")
        if not (_complete(folder) and marker.is_file() and marker.read_text().strip() == rig_render_code_hash()):
            todo.append((k, c))
    if todo:
        log(f"rendering {len(todo)} rig set(s) ({sum(c.synth.n_views for _, c in todo)} views); cached for re-runs")
        for k, c in todo:
            rig_set_dir(c, root=root).parent.mkdir(parents=True, exist_ok=True)
        n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
        if n_jobs == 1:
            for k, c in todo:
                _render(c.to_dict(), str(rig_set_dir(c, root=root)))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as ex:
                futs = [ex.submit(_render, c.to_dict(), str(rig_set_dir(c, root=root))) for _, c in todo]
                for f in futs:
                    f.result()
    return {"rendered": {k: c.synth.n_views for k, c in todo}, "revalidated": checked,
            "seconds": time.perf_counter() - t0}


# --- the observations every method gets ----------------------------------------------------------

@dataclass
class RigObservations:
    """The full-board corners of every camera of a capture set, as the baselines take them.

    cameras : names with the reference first (then rig order); kinds / lens_models / streams
    / sizes ({camera: (width, height) px}) per camera; views : stems seen whole by at least
    one camera, in set order; points : {camera: {view: (N, 2) px in board-point order (ids
    0..N-1)}}. Partial grids are left out (the checkerboard detector reports whole grids).
    """

    reference: str
    cameras: list[str]
    kinds: dict[str, str]
    lens_models: dict[str, str]
    sizes: dict[str, tuple[int, int]]
    views: list[str]
    points: dict[str, dict[str, np.ndarray]]
    streams: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_detections(cls, cs, ds, board) -> "RigObservations":
        """From a CaptureSet with named cameras and its DetectionSet."""
        rig = list(cs.rig)
        ref = next((c.name for c in rig if c.kind == "color"), rig[0].name)
        rig.sort(key=lambda c: c.name != ref)
        sizes: dict[str, tuple[int, int]] = {}
        points: dict[str, dict[str, np.ndarray]] = {}
        for c in rig:
            pts = {}
            for d in ds.found(c.image_stream):
                sizes.setdefault(c.name, tuple(int(x) for x in d.image_size))
                if len(d.ids) == board.n_points:
                    order = np.argsort(d.ids)
                    pts[d.view] = np.asarray(d.points_px, float).reshape(-1, 2)[order]
            points[c.name] = pts
        stems = [v.stem for v in cs.views]
        return cls(reference=ref, cameras=[c.name for c in rig], kinds={c.name: c.kind for c in rig},
                   lens_models={c.name: c.lens_model or "opencv5" for c in rig}, sizes=sizes,
                   views=[v for v in stems if any(v in points[c.name] for c in rig)], points=points,
                   streams={c.name: c.image_stream for c in rig})

    def counts(self) -> dict[str, int]:
        return {c: len(self.points[c]) for c in self.cameras}


def _fail(e: Exception | str, t0: float) -> dict[str, Any]:
    msg = e if isinstance(e, str) else f"{type(e).__name__}: {' '.join(str(e).split())[:400]}"
    return {"ok": False, "error": msg, "time_s": time.perf_counter() - t0}


def rig_results_dict(obs: RigObservations, models: dict[str, Any], poses: dict[str, tuple[np.ndarray, np.ndarray]],
                     *, method: str) -> dict[str, Any]:
    """A v2-like results dict (kind rig) of one baseline: cameras.<name> with kind, K, dist,
    lens_model, image_size and extrinsics {to: reference, R, t_mm} (X_ref = R X_cam + t, mm)."""
    from tofcal.formats.results import SCHEMA

    cams = {}
    for name in obs.cameras:
        R, t = poses[name]
        cams[name] = {"kind": obs.kinds[name], **models[name].to_dict(),
                      "extrinsics": {"to": obs.reference, "R": np.asarray(R, float).tolist(),
                                     "t_mm": np.asarray(t, float).ravel().tolist()}}
    return {"schema": SCHEMA, "schema_version": 2, "kind": "rig", "method": method,
            "rig": {"reference": obs.reference, "cameras": list(obs.cameras)}, "cameras": cams}


# --- the methods --------------------------------------------------------------------------------------

def solve_tofcal(folder: Path, detections: Path, *, use_depth: bool,
                 lens_models: dict[str, str] | None = None) -> dict[str, Any]:
    """tofcal.calibrate.calibrate_rig on the saved detections (default options otherwise;
    ``lens_models`` overrides rig.toml's per camera)."""
    from tofcal.calibrate import RigJobOptions, calibrate_rig

    t0 = time.perf_counter()
    try:
        rc = calibrate_rig(folder, options=RigJobOptions(use_depth=use_depth, detections=str(detections),
                                                         lens_models=dict(lens_models or {})))
    except Exception as e:  # noqa: BLE001 - a failed method is a benchmark result
        return _fail(e, t0)
    dt = time.perf_counter() - t0
    res = rc.result
    return {"ok": True, "time_s": dt, "calib": rc.results, "n_views": len(res.views),
            "views_per_camera": {c: len(res.residuals.get(c, {})) for c in res.cameras},
            "rms_px": rc.results.get("rig_stats", {}).get("rms_px"), "iterations": res.info.get("iterations"),
            "warnings": list(rc.warnings)}


def _cv_flags(lens_model: str) -> int:
    """calibrateMultiview's intrinsics flags per camera: the model's coefficients free (for a
    fisheye camera the flags of OpenCV's multiview sample)."""
    import cv2

    if lens_model == "fisheye":
        return cv2.CALIB_RECOMPUTE_EXTRINSIC | cv2.CALIB_FIX_SKEW
    if lens_model == "opencv8":
        return cv2.CALIB_RATIONAL_MODEL
    return 0  # k1 k2 p1 p2 k3: the opencv5 model


def solve_opencv_multiview(obs: RigObservations, board) -> dict[str, Any]:
    """cv2.calibrateMultiview on the full-board corners: board in metres, camera 0 = the
    reference, detection mask for the views a camera missed (their points set to -1), its
    own per-camera intrinsics initialization; results back in mm and to X_ref = R X_cam + t."""
    import cv2

    from tofcal.camera import CameraModel
    from tofcal.geometry import R_from_rvec

    t0 = time.perf_counter()
    try:
        n = board.n_points
        obj = (board.object_points() / 1000.0).astype(np.float32)  # metres: in mm OpenCV 5.1 fails
        missing = np.full((n, 2), -1.0, np.float32)
        img = [[obs.points[c][v].astype(np.float32) if v in obs.points[c] else missing for v in obs.views]
               for c in obs.cameras]
        mask = np.array([[v in obs.points[c] for v in obs.views] for c in obs.cameras], np.uint8)
        models = np.array([cv2.CALIB_MODEL_FISHEYE if obs.lens_models[c] == "fisheye" else cv2.CALIB_MODEL_PINHOLE
                           for c in obs.cameras], np.uint8)
        flags_i = np.array([_cv_flags(obs.lens_models[c]) for c in obs.cameras], np.int32)
        sizes = [tuple(obs.sizes[c]) for c in obs.cameras]
        rms, Ks, dists, Rs, Ts = cv2.calibrateMultiview(
            objPoints=[obj] * len(obs.views), imagePoints=img, imageSize=sizes, detectionMask=mask,
            models=models, Ks=None, distortions=None, Rs=None, Ts=None, flagsForIntrinsics=flags_i, flags=0)
    except Exception as e:  # noqa: BLE001
        return _fail(e, t0)
    dt = time.perf_counter() - t0
    cams, poses = {}, {}
    for i, c in enumerate(obs.cameras):
        lm = obs.lens_models[c]
        nd = 4 if lm == "fisheye" else (8 if lm == "opencv8" else 5)
        cams[c] = CameraModel.from_K(np.asarray(Ks[i], float), np.asarray(dists[i], float).ravel()[:nd],
                                     obs.sizes[c], lm, name=c)
        R = np.asarray(Rs[i], float)
        R = R_from_rvec(R.ravel()) if R.size == 3 else R.reshape(3, 3)
        T = np.asarray(Ts[i], float).ravel() * 1000.0  # X_c = R X_ref + T (metres)
        poses[c] = (R.T, -R.T @ T)
    return {"ok": True, "time_s": dt, "calib": rig_results_dict(obs, cams, poses, method="cv2.calibrateMultiview"),
            "rms_px": float(rms), "views_per_camera": obs.counts()}


def mrcal_lensmodel(obs: RigObservations) -> str:
    """mrcal.optimize takes one lens model for all cameras: OPENCV5 when every camera is
    opencv5 (the pinhole rigs), else OPENCV8 (a rational model that can follow a ~120 deg
    fisheye; mrcal has no Kannala-Brandt model)."""
    return "LENSMODEL_OPENCV5" if all(m == "opencv5" for m in obs.lens_models.values()) else "LENSMODEL_OPENCV8"


def _focal_estimates(obs: RigObservations, board) -> list[float]:
    """fx of each camera's own OpenCV calibration (cv2.calibrateCamera, cv2.fisheye.calibrate
    for fisheye lenses): the focal estimate mrcal.seed_stereographic asks for."""
    import cv2

    obj = board.object_points().astype(np.float32)
    out = []
    for c in obs.cameras:
        pts = [obs.points[c][v].astype(np.float32) for v in obs.views if v in obs.points[c]]
        if obs.lens_models[c] == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, _, _, _ = cv2.fisheye.calibrate([obj.reshape(-1, 1, 3)] * len(pts),
                                                  [p.reshape(-1, 1, 2) for p in pts], tuple(obs.sizes[c]),
                                                  np.zeros((3, 3)), np.zeros(4), flags=flags)
        else:
            _, K, _, _, _ = cv2.calibrateCamera([obj] * len(pts), [p.reshape(-1, 1, 2) for p in pts],
                                                tuple(obs.sizes[c]), None, None)
        out.append(float(K[0, 0]))
    return out


def solve_mrcal(obs: RigObservations, board) -> dict[str, Any]:
    """mrcal's one optimization over every camera on the full-board corners.

    Camera 0 (the reference) sits at the reference frame; observations (frame, camera) in
    frame order, weight 1; seeded by ``mrcal.seed_stereographic`` (focal estimates from
    each camera's own OpenCV calibration), then three ``mrcal.optimize`` calls as
    mrcal-calibrate-cameras stages them: LENSMODEL_STEREOGRAPHIC core + poses, the target
    lens model with its distortions held at 0, then everything. No outlier rejection and
    no regularization (the same least-squares problem as the others)."""
    import mrcal

    from tofcal.camera import CameraModel
    from tofcal.geometry import R_from_rvec

    t0 = time.perf_counter()
    lensmodel = mrcal_lensmodel(obs)
    try:
        idx_fc, o = [], []
        for f, v in enumerate(obs.views):
            for i, c in enumerate(obs.cameras):
                p = obs.points[c].get(v)
                if p is not None:
                    idx_fc.append((f, i))
                    w = np.ones((board.rows, board.cols, 3))
                    w[..., :2] = p.reshape(board.rows, board.cols, 2)
                    o.append(w)
        idx_fc = np.array(idx_fc, np.int32)
        observations = np.array(o, float)
        sizes = np.array([obs.sizes[c] for c in obs.cameras], np.int32)
        focal = _focal_estimates(obs, board)
        intr0, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
            imagersizes=sizes, focal_estimate=focal, indices_frame_camera=idx_fc, observations=observations,
            object_spacing=float(board.pitch_mm))
        idx = np.column_stack([idx_fc, idx_fc[:, 1] - 1]).astype(np.int32)
        common = dict(points=None, observations_board=observations, indices_frame_camintrinsics_camextrinsics=idx,
                      observations_point=None, indices_point_camintrinsics_camextrinsics=None, imagersizes=sizes,
                      calibration_object_spacing=float(board.pitch_mm), do_optimize_calobject_warp=False,
                      do_apply_outlier_rejection=False, do_apply_regularization=False, verbose=False)
        rt_cam_ref = np.ascontiguousarray(rt_cam_ref, float)
        rt_ref_frame = np.ascontiguousarray(rt_ref_frame, float)

        def stage(intr: np.ndarray, model: str, distortions: bool) -> Any:
            # mrcal.optimize updates intr, rt_cam_ref and rt_ref_frame in place
            return mrcal.optimize(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame, lensmodel=model,
                                  do_optimize_intrinsics_core=True, do_optimize_intrinsics_distortions=distortions,
                                  do_optimize_extrinsics=True, do_optimize_frames=True, **common)

        intr = np.ascontiguousarray(intr0, float)
        stage(intr, "LENSMODEL_STEREOGRAPHIC", False)
        nd = mrcal.lensmodel_num_params(lensmodel) - 4
        intr = np.ascontiguousarray(np.hstack([intr, np.zeros((len(intr), nd))]), float)
        stage(intr, lensmodel, False)
        stats = stage(intr, lensmodel, True)
    except Exception as e:  # noqa: BLE001
        return _fail(e, t0)
    dt = time.perf_counter() - t0
    lm = "opencv5" if lensmodel == "LENSMODEL_OPENCV5" else "opencv8"
    cams, poses = {}, {}
    for i, c in enumerate(obs.cameras):
        k = intr[i]
        cams[c] = CameraModel(image_size=tuple(obs.sizes[c]), fx=k[0], fy=k[1], cx=k[2], cy=k[3],
                              dist=tuple(float(x) for x in k[4:]), lens_model=lm, name=c)
        if i == 0:
            poses[c] = (np.eye(3), np.zeros(3))
        else:  # rt_cam_ref: X_cam = R X_ref + t
            R, t = R_from_rvec(rt_cam_ref[i - 1, :3]), rt_cam_ref[i - 1, 3:]
            poses[c] = (R.T, -R.T @ t)
    rms = stats.get("rms_reproj_error__pixels") if isinstance(stats, dict) else None
    return {"ok": True, "time_s": dt, "calib": rig_results_dict(obs, cams, poses, method=f"mrcal.optimize {lensmodel}"),
            "lensmodel": lensmodel, "rms_per_coordinate_px": None if rms is None else float(rms),
            "views_per_camera": obs.counts()}


# --- one set: detect once, every method, errors against the truth ----------------------------------

def set_label(cfg_or_dict) -> str:
    """``robot x1 20v``: rig, scale and number of views (the seeds are aggregated over)."""
    d = cfg_or_dict if isinstance(cfg_or_dict, dict) else {"rig": cfg_or_dict.rig, "scale": cfg_or_dict.scale,
                                                            "n_views": cfg_or_dict.synth.n_views}
    return f"{d['rig']} x{float(d['scale']):g} {d['n_views']}v"


def camera_errors(cmp_cam: dict[str, Any], calib_cam: dict[str, Any]) -> dict[str, float]:
    """compare_rig_to_truth's errors of one camera -> the table's |values| (f_err_pct = the
    worse of fx, fy); ``depth_err_mm`` only when the method estimated a depth model."""
    out: dict[str, float] = {}
    for k in ("t_err_mm", "r_err_deg", "pp_px", "proj_max_px", "proj_mean_px"):
        if cmp_cam.get(k) is not None:
            out[k] = abs(float(cmp_cam[k]))
    for k in ("fx_pct", "fy_pct", "cx_px", "cy_px"):
        out[k] = abs(float(cmp_cam[k]))
    out["f_err_pct"] = max(out["fx_pct"], out["fy_pct"])
    dm = calib_cam.get("depth_model") or {}
    if cmp_cam.get("depth_err_mm") is not None and dm.get("estimated"):
        out["depth_err_mm"] = float(cmp_cam["depth_err_mm"])
    return out


def detection_summary(obs: RigObservations, ds, truth: dict[str, Any]) -> dict[str, Any]:
    """Per camera: full boards found / images, views the truth says it saw whole, and the
    detections against the true projections (median error; wrong grids = median > 1 px)."""
    tv = {v["view"]: v for v in truth["views"]}
    out: dict[str, Any] = {}
    for c in obs.cameras:
        errs, wrong = [], []
        for v, p in obs.points[c].items():
            tp = (tv.get(v, {}).get("points_px") or {}).get(c)
            if tp is None:
                continue
            e = np.linalg.norm(p - np.asarray(tp, float), axis=1)
            if np.median(e) > 1.0:
                wrong.append(v)
            else:
                errs.append(e)
        allerr = np.concatenate(errs) if errs else np.zeros(0)
        out[c] = {"found": len(obs.points[c]), "images": len(ds.of(obs.streams[c])),
                  "truth_visible": sum(c in (v.get("points_px") or {}) for v in truth["views"]),
                  "wrong": wrong, "median_err_px": float(np.median(allerr)) if len(allerr) else None}
    return out


def evaluate_rig_set(cfg, *, work: Path, jobs: int | None = None) -> dict[str, Any]:
    """Detect once on the set of ``cfg``, run every method of RIG_METHODS on those detections,
    score each with compare_rig_to_truth. A method that fails is a row with its error."""
    from tofcal.board import Board
    from tofcal.capture import load_capture_set
    from tofcal.detect.stage import detect_set
    from tofcal.report.truth_rig import compare_rig_to_truth

    from .common import read_truth

    folder = rig_set_dir(cfg)
    if not _complete(folder):
        ensure_rig_sets([cfg], jobs=1)
    truth = read_truth(folder)
    cs = load_capture_set(folder)
    board = Board.parse(truth["board"]["spec"])
    row: dict[str, Any] = {"config": {"rig": cfg.rig, "scale": cfg.scale, "seed": cfg.synth.seed,
                                      "n_views": cfg.synth.n_views, "board": board.spec},
                           "label": set_label(cfg), "set": str(folder), "times_s": {}, "methods": {}}
    streams = [c.image_stream for c in cs.rig if c.image_stream in cs.folders]
    log(f"rig set {folder.parent.name}: detecting ({cfg.synth.n_views} views, {', '.join(streams)})")
    t0 = time.perf_counter()
    ds = detect_set(cs, board, cameras=streams, jobs=jobs, progress=False)
    row["times_s"]["detect"] = time.perf_counter() - t0
    det_path = Path(work) / f"{folder.parent.name}-detections.json"
    det_path.parent.mkdir(parents=True, exist_ok=True)
    ds.save(det_path)
    obs = RigObservations.from_detections(cs, ds, board)
    row["cameras"] = list(obs.cameras)
    row["reference"] = obs.reference
    row["kinds"] = dict(obs.kinds)
    row["lens_models"] = dict(obs.lens_models)
    row["image_sizes"] = {c: list(s) for c, s in obs.sizes.items()}
    row["detection"] = detection_summary(obs, ds, truth)

    results = {"tofcal_depth": solve_tofcal(folder, det_path, use_depth=True),
               "tofcal_nodepth": solve_tofcal(folder, det_path, use_depth=False),
               "opencv_multiview": solve_opencv_multiview(obs, board),
               "mrcal": solve_mrcal(obs, board)}
    fisheye = [c for c, lm in obs.lens_models.items() if lm == "fisheye"]
    if fisheye:  # the same solve with a pinhole model for the wide lens: what the fisheye model buys
        results["tofcal_pinhole"] = solve_tofcal(folder, det_path, use_depth=True,
                                                 lens_models={c: "opencv5" for c in fisheye})
    t_cv = results["opencv_multiview"]["time_s"] if results["opencv_multiview"].get("ok") else None
    for m, r in results.items():
        entry = {k: v for k, v in r.items() if k != "calib"}
        if r.get("ok"):
            try:
                cmp = compare_rig_to_truth(r["calib"], truth)
                entry["errors"] = {c: camera_errors(e, r["calib"]["cameras"][c]) for c, e in cmp["cameras"].items()}
                entry["missing_cameras"] = cmp["missing"]
                entry["lens_models"] = {c: r["calib"]["cameras"][c].get("lens_model") for c in cmp["cameras"]}
            except Exception as e:  # noqa: BLE001 - a result the comparison cannot read is a failure
                entry.update(ok=False, error=f"compare_rig_to_truth: {type(e).__name__}: {e}"[:400])
        entry["time_ratio_to_opencv"] = r["time_s"] / t_cv if t_cv and entry.get("ok") else None
        row["methods"][m] = entry
        row["times_s"][f"solve_{m}"] = r.get("time_s")
    ok = {m: (e.get("ok") or e.get("error", "")[:60]) for m, e in row["methods"].items()}
    log(f"  detect {row['times_s']['detect']:.1f} s; methods: {ok}")
    return row


def aggregate_rig(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """{set label: {seeds, cameras, methods: {method: {n_ok, n_failed, errors_failed,
    cameras: {camera: {metric: summary}}, time_s, time_ratio_to_opencv}}, detection}}."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["label"], []).append(r)
    out: dict[str, Any] = {}
    for label, rs in groups.items():
        cams = rs[0].get("cameras", [])
        g: dict[str, Any] = {"config": {k: v for k, v in rs[0]["config"].items() if k != "seed"},
                             "seeds": [r["config"]["seed"] for r in rs], "cameras": cams,
                             "reference": rs[0].get("reference"), "kinds": rs[0].get("kinds", {}),
                             "lens_models": rs[0].get("lens_models", {}), "image_sizes": rs[0].get("image_sizes", {}),
                             "methods": {}}
        for m in RIG_METHODS:
            es = [r["methods"][m] for r in rs if m in r["methods"]]
            ok = [e for e in es if e.get("ok")]
            metrics = {c: {k: summarize(e["errors"].get(c, {}).get(k) for e in ok)
                           for k in sorted({k for e in ok for k in e["errors"].get(c, {})})} for c in cams}
            g["methods"][m] = {"n_ok": len(ok), "n_failed": len(es) - len(ok),
                               "errors_failed": [e.get("error") for e in es if not e.get("ok")],
                               "cameras": metrics, "time_s": summarize(e.get("time_s") for e in ok),
                               "time_ratio_to_opencv": summarize(e.get("time_ratio_to_opencv") for e in ok),
                               "lens_models": ok[0].get("lens_models") if ok else None}
        det: dict[str, Any] = {}
        for c in cams:
            ds = [r["detection"][c] for r in rs if c in r.get("detection", {})]
            det[c] = {"found": sum(d["found"] for d in ds), "images": sum(d["images"] for d in ds),
                      "truth_visible": sum(d["truth_visible"] for d in ds), "n_wrong": sum(len(d["wrong"]) for d in ds),
                      "median_err_px": summarize(d["median_err_px"] for d in ds)["mean"]}
        g["detection"] = det
        g["detect_time_s"] = summarize(r["times_s"].get("detect") for r in rs)
        out[label] = g
    return out


def rig_metric(agg: dict[str, Any], label: str | None, method: str, camera: str, name: str,
               stat: str = "mean") -> float | None:
    """A per-camera metric's summary over seeds; None when not measured or when the method
    failed on any seed (a mean over the seeds that worked would flatter it)."""
    try:
        e = agg[label]["methods"][method]
        if e["n_failed"] or not e["n_ok"]:
            return None
        return e["cameras"][camera][name][stat]
    except (KeyError, TypeError):
        return None


def run_rig(plan_rig: list[dict[str, Any]], *, work: Path, jobs: int | None = None) -> dict[str, Any]:
    """The rig section of a bench run: render (cached), then :func:`evaluate_rig_set` per set."""
    cfgs = plan_rig_configs(plan_rig)
    synth = ensure_rig_sets(cfgs, jobs=jobs)
    rows = [evaluate_rig_set(c, work=work, jobs=jobs) for c in cfgs]
    return {"synth": synth, "rows": rows, "aggregate": aggregate_rig(rows),
            "methods": dict(RIG_METHODS)}
