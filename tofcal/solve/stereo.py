"""Joint RGB-ToF calibration: both intrinsics, the ToF->RGB extrinsics, one board pose per
view and the ToF depth correction, in one Levenberg-Marquardt solve with three weighted
residual blocks (RGB reprojection, ToF IR reprojection, ToF depth to the board plane).

This is the two-camera case of tofcal.solve.rig (reference ``rgb``, ToF ``tof``): this
module maps its views, options and result to and from the rig solve's, and writes the
``stereo`` results file. Frames, units and depth kinds: docs/conventions.md. The method and
what it achieves: docs/stereo.md. Entry point: :func:`calibrate_stereo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..board import Board
from ..camera import LENS_MODELS, CameraModel
from ..errors import InputError, SolveError
from ..geometry import rvec_from_R
from ..rig import DepthModel, Rig
from ..depth_model import DepthCorrection, get_model
from .depth_samples import DEFAULT_SAMPLES
from .results_io import extrinsics_entry
from .rig import RigCamera, RigOptions, RigResult, RigView, calibrate_rig, reconcile_order


@dataclass
class StereoView:
    """Observations of one view. Any part may be missing (None).

    rgb_ids / tof_ids : (N,) int indices into ``Board.object_points()``;
    rgb_px / tof_px : (N, 2) float detected px (OpenCV centres);
    depth_mm : (h, w) float reported ToF depth, mm, NaN where invalid; or
    depth_path (+ depth_unit_mm): the depth image, read when the solve needs it (the
    capture set's views are streamed: no depth map stays in memory, see :meth:`depth`).
    """

    view: str
    rgb_ids: np.ndarray | None = None
    rgb_px: np.ndarray | None = None
    tof_ids: np.ndarray | None = None
    tof_px: np.ndarray | None = None
    depth_mm: np.ndarray | None = None
    depth_path: str | None = None
    depth_unit_mm: float = 1.0
    confidence_path: str | None = None  # the depth map's confidence (tofcal tof-depth), if any

    def n(self, camera: str) -> int:
        ids = self.rgb_ids if camera == "rgb" else self.tof_ids
        return 0 if ids is None else int(len(ids))

    @property
    def has_depth(self) -> bool:
        return self.depth_mm is not None or self.depth_path is not None

    def depth(self) -> np.ndarray | None:
        """(h, w) depth, mm (NaN invalid): the array given, or read from ``depth_path``."""
        if self.depth_mm is not None or self.depth_path is None:
            return self.depth_mm
        from ..capture import read_depth

        return read_depth(self.depth_path, unit_mm=self.depth_unit_mm)


def stereo_views(capture_set, detections, *, use_depth: bool, exclude=()):
    """StereoViews from a capture set (tofcal.capture.CaptureSet) and its detections
    (tofcal.detect.stage.DetectionSet): found RGB and IR corners, and where ``use_depth``
    the depth image's path (read, checked and dropped here; read again when the solve
    extracts its depth samples). Views named in ``exclude`` are left out.

    Returns (views, rgb_size, tof_size, depth_shapes): the image sizes (width, height) the
    detections report (None when no view has one; the ToF size falls back to the depth
    maps'), and {depth path: (h, w)} so the caller can check them against the ToF size.
    """
    from ..capture import confidence_path_for, read_depth

    views: list[StereoView] = []
    rgb_size = tof_size = None
    depth_shapes: dict = {}
    for v in capture_set.views:
        if v.stem in exclude:
            continue
        sv = StereoView(v.stem)
        d = detections.get(v.stem, "rgb")
        if d is not None and d.found:
            sv.rgb_ids, sv.rgb_px = d.ids, d.points_px
            rgb_size = tuple(d.image_size)
        d = detections.get(v.stem, "ir")
        if d is not None and d.found:
            sv.tof_ids, sv.tof_px = d.ids, d.points_px
            tof_size = tuple(d.image_size)
        if use_depth and v.depth is not None:
            shape = read_depth(v.depth, unit_mm=capture_set.config.depth_unit_mm).shape
            sv.depth_path, sv.depth_unit_mm = str(v.depth), float(capture_set.config.depth_unit_mm)
            conf = confidence_path_for(v.depth)
            if conf.is_file():
                sv.confidence_path = str(conf)
            tof_size = tof_size or (shape[1], shape[0])
            depth_shapes[v.depth] = shape
        views.append(sv)
    return views, rgb_size, tof_size, depth_shapes


@dataclass
class StereoResult:
    """What :func:`calibrate_stereo` found.

    rgb, tof : the cameras; R_rgb_tof, t_rgb_tof_mm : extrinsics (X_rgb = R X_tof + t).
    depth_model / depth_params / depth_std : the correction (tofcal.solve.depth_model).
    std : standard errors: ``rgb`` / ``tof`` {fx, fy, cx, cy, dist}, ``rvec`` (3,) rad,
    ``rotation_rad`` (3,) tangent-space, ``t_mm`` (3,), ``depth`` (P,) (0 where fixed).
    views : view stems with a board pose; R_rgb_board (V, 3, 3), t_rgb_board_mm (V, 3).
    residuals : {"rgb"|"tof": {view: (N, 2) observed - projected px},
    "depth": {view: (N,) measured - predicted mm}}.
    sigmas : pooled noise sigma per block (px per axis, mm); weights = 1 / sigma;
    view_sigmas : {block: (V,) per-view sigma actually used}.
    observed : {"rgb"|"tof": {view: (N, 2) detected px}, "depth_distance_mm": {view: (N,)
    corrected depth of each depth sample}} (aligned with ``residuals``).
    valid_range_mm : (lo, hi) corrected depth range the depth samples covered.
    """

    rgb: CameraModel | None
    tof: CameraModel
    R_rgb_tof: np.ndarray
    t_rgb_tof_mm: np.ndarray
    depth_model: DepthCorrection
    depth_params: np.ndarray
    depth_std: np.ndarray
    depth_kind: str
    std: dict[str, Any]
    views: list[str]
    R_rgb_board: np.ndarray
    t_rgb_board_mm: np.ndarray
    residuals: dict[str, dict[str, np.ndarray]]
    sigmas: dict[str, float]
    weights: dict[str, float]
    valid_range_mm: tuple[float, float] | None
    view_sigmas: dict[str, np.ndarray]
    observed: dict[str, dict[str, np.ndarray]]
    covariance: np.ndarray
    param_names: list[str]
    info: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    excluded: dict[str, str] = field(default_factory=dict)
    depth_pixels: dict[str, np.ndarray] = field(default_factory=dict)  # {view: (N, 2) ToF px of the depth samples}

    @property
    def rig(self) -> Rig:
        return Rig(self.rgb, self.tof, self.R_rgb_tof, self.t_rgb_tof_mm,
                   DepthModel(kind=self.depth_model.name, params=self.depth_params), self.depth_kind)

    def correct_depth(self, measured_mm: np.ndarray, *, pix_n: np.ndarray | None = None) -> np.ndarray:
        """Corrected depth (mm) from reported depth (mm) with the estimated model; ``pix_n``
        (tofcal.depth_model.normalized_pixel) for the pixel-position models."""
        return self.depth_model.apply(self.depth_params, np.asarray(measured_mm, float), pix_n=pix_n)


# --- initialization --------------------------------------------------------------------------

def reconcile_ir_order(views: list[StereoView], board: Board, rgb_cam: CameraModel,
                       tof_cam: CameraModel) -> list[str]:
    """Make the IR corner ids of every view name the same physical corners as the RGB ones
    (tofcal.solve.rig.reconcile_order for the pair); ``views`` change in place."""
    rv = [_rig_view(v) for v in views]
    msgs = reconcile_order(rv, board, "rgb", rgb_cam, "tof", tof_cam, label_a="RGB", label_b="IR")
    for v, r in zip(views, rv):
        if "tof" in r.points:
            v.tof_ids, v.tof_px = r.points["tof"]
    return msgs


def _rig_view(v: StereoView) -> RigView:
    pts = {}
    if v.rgb_ids is not None:
        pts["rgb"] = (np.asarray(v.rgb_ids, int), np.asarray(v.rgb_px, float).reshape(-1, 2))
    if v.tof_ids is not None:
        pts["tof"] = (np.asarray(v.tof_ids, int), np.asarray(v.tof_px, float).reshape(-1, 2))
    depth = {}
    if v.depth_mm is not None:
        depth["tof"] = v.depth_mm
    elif v.depth_path is not None:
        depth["tof"] = v.depth_path
    conf = {"tof": v.confidence_path} if v.confidence_path is not None and depth else {}
    return RigView(v.view, pts, depth, v.depth_unit_mm, conf)


#: block keys of the stereo problem -> the rig's
_BLOCKS = {"rgb": "rgb", "tof": "tof", "depth": "tof.depth"}


def calibrate_stereo(views: list[StereoView], board: Board, *, rgb_size: tuple[int, int] | None,
                     tof_size: tuple[int, int], rgb_init: CameraModel | None = None,
                     tof_init: CameraModel | None = None, fix_rgb_intrinsics: bool = False,
                     fix_tof_intrinsics: bool = False, lens_model: str = "opencv5",
                     fix_k3: bool = False, fix_tangential: bool = False, use_depth: bool = True,
                     depth_kind: str = "z", depth_model: str = "scale_offset",
                     depth_init: np.ndarray | None = None, fix_depth_model: bool = False,
                     extrinsics_init: tuple[np.ndarray, np.ndarray] | None = None,
                     fix_extrinsics: bool = False, weights: dict[str, float] | None = None,
                     depth_samples: int = DEFAULT_SAMPLES, min_points: int = 6,
                     min_views: int = 3, max_iterations: int = 100, outlier_sigma: float = 5.0,
                     per_view_weights: bool = True, seed: int = 0) -> StereoResult:
    """Jointly calibrate an RGB camera and a ToF camera: the two-camera case of
    :func:`tofcal.solve.rig.calibrate_rig` (reference ``rgb``, ToF ``tof``).

    views : observations per view (StereoView). A view is used when the RGB or the IR
    detection has >= ``min_points`` points, or (depth-only ToF mode: no IR detection in any
    view) an RGB detection and a depth map.
    rgb_size / tof_size : (width, height) px; ``rgb_size=None`` for a ToF-only solve is not
    supported (use tofcal.solve.single).
    rgb_init / tof_init : starting (or, with ``fix_*_intrinsics``, fixed) intrinsics; without
    them a single-camera calibration of the detections starts the solve. Depth-only ToF mode
    needs ``tof_init`` (a prior: IR corners are what determine ToF intrinsics).
    use_depth : include the depth block (``False`` = ``--no-depth``; automatic when no depth maps).
    depth_kind : ``"z"`` or ``"radial"``, what the sensor reports; never guessed.
    weights : {"rgb", "tof", "depth"} -> 1 / sigma (1/px, 1/mm) for every view; missing
    blocks are estimated from the data (see calibrate_rig).
    Raises SolveError for too few usable views, degenerate geometry or no convergence.
    """
    if depth_kind not in ("z", "radial"):
        raise InputError(f"depth kind must be 'z' or 'radial', got {depth_kind!r}")
    if lens_model not in LENS_MODELS:
        raise InputError(f"unknown lens model {lens_model!r}; known: {', '.join(LENS_MODELS)}")
    if rgb_size is None:
        raise InputError("stereo calibration needs the RGB image size")
    get_model(depth_model)
    weights = dict(weights or {})
    for k in weights:
        if k not in _BLOCKS:
            raise InputError(f"unknown weight block {k!r}; known: rgb, tof, depth")
        if not weights[k] > 0:
            raise InputError(f"weight {k} must be positive, got {weights[k]}")
    depth_only = not any(v.n("tof") >= min_points for v in views)
    has_depth = any(v.has_depth for v in views)
    excluded: dict[str, str] = {}
    if depth_only and has_depth:
        # depth-only ToF mode: a view needs its depth map and an RGB detection
        kept = []
        for v in views:
            if v.n("rgb") < min_points and v.n("tof") < min_points:
                continue  # (the rig names it)
            if not v.has_depth:
                excluded[v.view] = "depth-only mode: no depth map"
            elif v.n("rgb") < min_points:
                excluded[v.view] = f"depth-only mode: RGB detection has {v.n('rgb')} < {min_points} points"
            else:
                kept.append(v)
        views_in = kept + [v for v in views if v.n("rgb") < min_points and v.n("tof") < min_points]
    else:
        views_in = list(views)
    cameras = [
        RigCamera("rgb", "color", tuple(rgb_size), lens_model, rgb_init, fix_rgb_intrinsics, label="RGB"),
        RigCamera("tof", "tof", tuple(tof_size), lens_model, tof_init, fix_tof_intrinsics, depth_kind=depth_kind,
                  depth_model=depth_model, depth_init=None if depth_init is None else tuple(depth_init),
                  fix_depth_model=fix_depth_model, extrinsics_init=extrinsics_init, fix_extrinsics=fix_extrinsics,
                  label="IR"),
    ]
    opts = RigOptions(reference="rgb", use_depth=use_depth, fix_k3=fix_k3, fix_tangential=fix_tangential,
                      weights={_BLOCKS[k]: v for k, v in weights.items()}, depth_samples=depth_samples,
                      min_points=min_points, min_views=min_views, max_iterations=max_iterations,
                      outlier_sigma=outlier_sigma, per_view_weights=per_view_weights, seed=seed)
    rig_views = [_rig_view(v) for v in views_in]
    try:
        res = calibrate_rig(rig_views, board, cameras, opts)
    except SolveError as e:
        if excluded and "usable views" in str(e) and "unusable:" not in str(e):
            bad = ", ".join(f"{k} ({r})" for k, r in excluded.items())
            raise SolveError(f"{e}; unusable: {bad}") from None
        raise
    for v, r in zip(views_in, rig_views):  # the relabelled IR ids, as before
        if "tof" in r.points and v.tof_ids is not None:
            v.tof_ids, v.tof_px = r.points["tof"]
    return stereo_result(res, excluded)


def stereo_result(res: RigResult, excluded: dict[str, str] | None = None) -> StereoResult:
    """The StereoResult view of a two-camera rig solve (cameras ``rgb`` and ``tof``)."""
    dfit = res.depth["tof"]
    info = dict(res.info)
    info["n_residuals_per_block"] = {k: res.info["n_residuals_per_block"].get(b, 0) for k, b in _BLOCKS.items()}
    info["depth_outliers_dropped"] = res.info["depth_outliers_dropped"].get("tof", 0)
    info["rejected_points"] = {k: res.info["rejected_points"].get(k, {}) for k in ("rgb", "tof")}
    info["depth_only_tof"] = "tof" in res.info["depth_only"]
    info["use_depth"] = bool(res.info["use_depth"].get("tof"))
    info["weights_estimated"] = [k for k, b in _BLOCKS.items() if b in res.info["weights_estimated"]]
    info["depth_samples"] = res.info["depth_samples"].get("tof", {})
    info["plane_rms_mm"] = res.info["plane_rms_mm"].get("tof", {})
    info["passes"] = [dict(p, sigmas={k: p["sigmas"][b] for k, b in _BLOCKS.items()}) for p in res.info["passes"]]
    fx = res.info["fixed"]
    info["fixed"] = {"rgb_intrinsics": fx["rgb"]["intrinsics"], "tof_intrinsics": fx["tof"]["intrinsics"],
                     "extrinsics": fx["tof"]["extrinsics"], "depth_model": fx["tof"]["depth_model"],
                     "k3": fx["k3"], "tangential": fx["tangential"]}
    names = [n.replace("tof.ext.", "ext.").replace("tof.depth.", "depth.") for n in res.param_names]
    es = res.ext_std["tof"]
    std = {"rgb": res.std["rgb"], "tof": res.std["tof"], "rvec": es["rvec"], "rotation_rad": es["rotation_rad"],
           "t_mm": es["t_mm"], "depth": dfit.std}
    residuals = {k: res.residuals[b] for k, b in _BLOCKS.items()}
    observed = {"rgb": res.observed["rgb"], "tof": res.observed["tof"], "depth_distance_mm": res.observed["tof.depth"]}
    return StereoResult(
        rgb=res.cameras["rgb"], tof=res.cameras["tof"], R_rgb_tof=res.R_ref_cam["tof"], t_rgb_tof_mm=res.t_ref_cam_mm["tof"],
        depth_model=dfit.model, depth_params=dfit.params, depth_std=dfit.std, depth_kind=dfit.depth_kind, std=std,
        views=res.views, R_rgb_board=res.R_ref_board, t_rgb_board_mm=res.t_ref_board_mm, residuals=residuals,
        sigmas={k: res.sigmas[b] for k, b in _BLOCKS.items()}, weights={k: res.weights[b] for k, b in _BLOCKS.items()},
        valid_range_mm=dfit.valid_range_mm, view_sigmas={k: res.view_sigmas[b] for k, b in _BLOCKS.items()},
        observed=observed, covariance=res.covariance, param_names=names, info=info, warnings=res.warnings,
        excluded={**res.excluded, **(excluded or {})}, depth_pixels=dict(res.depth_pixels.get("tof", {})))


# --- results file ------------------------------------------------------------------------------
def results_dict(res: StereoResult, board: Board, *, provenance: dict[str, Any] | None = None,
                 all_views: list[str] | None = None) -> dict[str, Any]:
    """The results-schema dict (kind "stereo", docs/results-format.md) of a stereo solve."""
    from ..formats.results import new_results
    from ..report.stats import depth_residuals_section, error_stats, per_view_entry, residuals_section

    d = new_results("stereo")
    d["board"] = board.to_dict()
    order = list(all_views) if all_views else list(res.views)
    for key, cam in (("rgb", res.rgb), ("tof", res.tof)):
        if cam is None:
            continue
        block = cam.to_dict()
        block["std"] = res.std[key]
        per = res.residuals[key]
        allr = np.concatenate(list(per.values())) if per else np.zeros((0, 2))
        s = error_stats(allr)
        block["rms_px"], block["mean_px"] = s["rms_px"], s["mean_px"]
        block["sigma_px"] = res.sigmas[key] if per else None
        rows = []
        for v in order:
            if v in per:
                rows.append(per_view_entry(v, per[v], n_rejected=res.info.get("rejected_points", {})
                                           .get(key, {}).get(v, 0)))
            else:
                reason = res.excluded.get(v, "no detection" if v in res.views else "not used")
                rows.append(per_view_entry(v, np.zeros((0, 2)), excluded=True, reason=reason))
        block["per_view"] = rows
        d["cameras"][key] = block
    # schema v2: the rig block and each camera's kind and extrinsics (X_rgb = R X_cam + t)
    d["rig"] = {"reference": "rgb", "cameras": [k for k in ("rgb", "tof") if k in d["cameras"]]}
    for key in d["rig"]["cameras"]:
        block = d["cameras"][key]
        block["kind"] = "color" if key == "rgb" else "tof"
        if key == "rgb":
            block["extrinsics"] = extrinsics_entry("rgb", np.eye(3), np.zeros(3), std_rvec=np.zeros(3),
                                                   std_t_mm=np.zeros(3), std_rotation_rad=np.zeros(3))
        else:
            block["extrinsics"] = extrinsics_entry("rgb", res.R_rgb_tof, res.t_rgb_tof_mm, std_rvec=res.std["rvec"],
                                                   std_t_mm=res.std["t_mm"], std_rotation_rad=res.std["rotation_rad"])
    d["extrinsics"] = {"tof_to_rgb": {
        "R": res.R_rgb_tof.tolist(), "t_mm": res.t_rgb_tof_mm.tolist(),
        "rvec": rvec_from_R(res.R_rgb_tof).tolist(),
        "std": {"rvec": list(map(float, res.std["rvec"])), "t_mm": list(map(float, res.std["t_mm"])),
                "rotation_deg": float(np.degrees(np.linalg.norm(res.std["rotation_rad"])))}}}
    estimated = bool(res.info.get("use_depth"))
    # without depth residuals the model is the identity the solve assumed: no std, no range
    dm = res.depth_model.to_dict(res.depth_params, res.depth_std if estimated else None)
    if estimated and res.valid_range_mm:
        dm["valid_range_mm"] = list(res.valid_range_mm)
    dm["estimated"] = estimated
    d["depth_model"] = dm
    d["depth_kind"] = res.depth_kind
    d["cameras"]["tof"]["depth_model"] = dict(dm)
    d["cameras"]["tof"]["depth_kind"] = res.depth_kind
    pooled = [r for k in ("rgb", "tof") for r in res.residuals[k].values()]
    s = error_stats(np.concatenate(pooled) if pooled else np.zeros((0, 2)))
    dres = [r for r in res.residuals["depth"].values()]
    dall = np.concatenate(dres) if dres else np.zeros(0)
    d["stereo"] = {"rms_px": s["rms_px"], "mean_px": s["mean_px"]}
    if len(dall):
        d["stereo"]["depth_residual_mm"] = float(np.sqrt(np.mean(dall ** 2)))
    views = []
    for i, v in enumerate(res.views):
        e: dict[str, Any] = {"view": v, "R_rgb_board": res.R_rgb_board[i].tolist(),
                             "t_rgb_board_mm": res.t_rgb_board_mm[i].tolist()}
        if v in res.residuals["depth"]:
            r = res.residuals["depth"][v]
            e["depth_rms_mm"] = float(np.sqrt(np.mean(r ** 2)))
            e["depth_mean_mm"] = float(np.mean(r))
            e["depth_samples"] = int(len(r))
        if v in res.info.get("plane_rms_mm", {}):
            e["plane_rms_mm"] = res.info["plane_rms_mm"][v]
        e["sigma"] = {"rgb_px": float(res.view_sigmas["rgb"][i]), "tof_px": float(res.view_sigmas["tof"][i]),
                      "depth_mm": float(res.view_sigmas["depth"][i])}
        views.append(e)
    d["views"] = views
    d["residuals"] = residuals_section({k: res.observed[k] for k in ("rgb", "tof")},
                                       {k: res.residuals[k] for k in ("rgb", "tof") if res.residuals[k]})
    if res.residuals["depth"]:
        d["depth_residuals"] = depth_residuals_section(res.observed["depth_distance_mm"], res.residuals["depth"])
    d["solve"] = {
        "method": "joint LM (exact normal equations), blocks rgb/tof/depth",
        "weights": res.weights, "sigmas": res.sigmas,
        "weights_estimated": res.info.get("weights_estimated", []),
        "iterations": res.info.get("iterations"), "final_cost": res.info.get("cost"),
        "variance_factor": res.info.get("variance_factor"), "n_params": res.info.get("n_params"),
        "n_residuals": res.info.get("n_residuals_per_block"), "passes": res.info.get("passes"),
        "depth_outliers_dropped": res.info.get("depth_outliers_dropped"),
        "depth_only_tof": res.info.get("depth_only_tof"), "use_depth": res.info.get("use_depth"),
        "fixed": res.info.get("fixed"), "excluded": res.excluded, "warnings": res.warnings,
        "time_s": res.info.get("time_s"),
    }
    if provenance is not None:
        d["provenance"] = provenance
    return d

