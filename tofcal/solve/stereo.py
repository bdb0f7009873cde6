"""Joint RGB-ToF calibration: both intrinsics, the ToF->RGB extrinsics, one board pose per
view and the ToF depth correction, in one Levenberg-Marquardt solve with three weighted
residual blocks (RGB reprojection, ToF IR reprojection, ToF depth to the board plane).

Frames, units and depth kinds: docs/conventions.md. The method and what it achieves:
docs/stereo.md. Entry point: :func:`calibrate_stereo`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..board import Board
from ..camera import LENS_MODELS, CameraModel
from ..errors import InputError, SolveError
from ..geometry import R_from_rvec, rvec_from_R
from ..rig import DepthModel, Rig
from . import _stereo_problem as P
from .depth_model import DepthCorrection, get_model
from .depth_samples import DEFAULT_SAMPLES, DepthSamples, extract_depth_samples

INTR_NAMES = ("fx", "fy", "cx", "cy")
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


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
    from ..capture import read_depth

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
            tof_size = tof_size or (shape[1], shape[0])
            depth_shapes[v.depth] = shape
        views.append(sv)
    return views, rgb_size, tof_size, depth_shapes


def _rotated_ids(ids: np.ndarray, cols: int, rows: int, quarter_turns: int) -> np.ndarray:
    """Grid ids of the same points labelled from the board turned by ``quarter_turns`` x 90 deg
    (a half turn for any grid; quarter turns for square grids only)."""
    c, r = ids % cols, ids // cols
    q = quarter_turns % 4
    if q == 2:
        c, r = cols - 1 - c, rows - 1 - r
    elif q:
        if cols != rows:
            raise ValueError("a quarter turn needs a square grid")
        for _ in range(q):
            c, r = r, cols - 1 - c
    return (r * cols + c).astype(int)


def _rough_rotation(obj: np.ndarray, px: np.ndarray, cam: CameraModel) -> np.ndarray | None:
    """R_cam_board of one view from a planar PnP (IPPE) with rough intrinsics, or None."""
    import cv2

    if len(px) < 4:
        return None
    try:
        ok, rvec, _ = cv2.solvePnP(np.asarray(obj, np.float64), np.asarray(px, np.float64), cam.K,
                                   np.asarray(cam.dist, np.float64), flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None
    return cv2.Rodrigues(rvec)[0] if ok else None


def reconcile_ir_order(views: list[StereoView], board: Board, rgb_cam: CameraModel,
                       tof_cam: CameraModel) -> list[str]:
    """Make the IR corner ids of every view name the same physical corners as the RGB ones.

    Each camera canonicalizes its grid on its own (tofcal.detect.checkerboard.canonical_order);
    a board rolled near 90 deg in the image (or a ToF mounted rolled against the RGB) can be
    canonicalized differently in the two, the IR grid labelled turned by 180 deg (any quarter
    turn for a square grid). Only the right labelling makes the rotation between the cameras,
    R_rgb_board R_tof_board^T from a rough PnP per view (``rgb_cam`` / ``tof_cam``: rough
    intrinsics are enough), the same in every view: a turned labelling adds a half turn about
    the board normal, which points elsewhere in every view. The labelling of each view that
    agrees best with the most consistent reference is kept (a minority or a majority of
    turned views alike). Returns one warning per relabelled view; ``views`` change in place.
    """
    from ..geometry import rotation_angle_deg

    cols, rows = board.cols, board.rows
    obj = board.object_points()
    turns_all = (0, 1, 2, 3) if cols == rows else (0, 2)
    cand: dict[int, dict[int, np.ndarray]] = {}
    for i, v in enumerate(views):
        if v.rgb_ids is None or v.tof_ids is None or len(v.rgb_ids) < 4 or len(v.tof_ids) < 4:
            continue
        R_rgb = _rough_rotation(obj[v.rgb_ids], v.rgb_px, rgb_cam)
        if R_rgb is None:
            continue
        rel = {}
        for t in turns_all:
            R_tof = _rough_rotation(obj[_rotated_ids(np.asarray(v.tof_ids, int), cols, rows, t)], v.tof_px, tof_cam)
            if R_tof is not None:
                rel[t] = R_rgb @ R_tof.T
        if 0 in rel:
            cand[i] = rel
    if len(cand) < 3:
        return []

    # every candidate rotation against every other one at once: angle from the trace
    keys = [(i, t) for i, rel in cand.items() for t in rel]
    Rs = np.array([cand[i][t] for i, t in keys])
    cosang = (np.einsum("aji,bji->ab", Rs, Rs) - 1.0) / 2.0
    ang = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))  # (M, M)
    view_of = np.array([i for i, _ in keys])
    views_idx = list(cand)
    # for a reference candidate: each view's best labelling and its angle; score = median
    per_view = np.stack([np.where(view_of[None, :] == i, ang, np.inf).min(axis=1) for i in views_idx], axis=1)
    ref = int(np.argmin(np.median(per_view, axis=1)))
    if float(np.median(per_view[ref])) > 10.0:
        return []  # no consistent rig rotation (rough intrinsics too far off?): leave as detected
    best = {}
    for i in views_idx:
        cols_i = np.flatnonzero(view_of == i)
        j = cols_i[int(np.argmin(ang[ref, cols_i]))]
        best[i] = (keys[j][1], float(ang[ref, j]))
    out = []
    for i, (t, a) in best.items():
        if t == 0 or a > 15.0 or rotation_angle_deg(cand[i][0], cand[i][t]) < 30.0:
            continue
        v = views[i]
        ids = _rotated_ids(np.asarray(v.tof_ids, int), cols, rows, t)
        order = np.argsort(ids, kind="stable")
        v.tof_ids, v.tof_px = ids[order], np.asarray(v.tof_px, float)[order]
        out.append(f"view {v.view}: the IR grid was labelled turned by {t * 90} deg against the RGB one "
                   f"(board rolled near the canonical-order limit); IR corner ids relabelled to match")
    return out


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

    @property
    def rig(self) -> Rig:
        dm = DepthModel()
        if self.depth_model.name == "scale_offset":
            dm = DepthModel(scale=float(self.depth_params[0]), offset_mm=float(self.depth_params[1]))
        elif self.depth_model.name == "offset":
            dm = DepthModel(scale=1.0, offset_mm=float(self.depth_params[0]))
        return Rig(self.rgb, self.tof, self.R_rgb_tof, self.t_rgb_tof_mm, dm, self.depth_kind)

    def correct_depth(self, measured_mm: np.ndarray) -> np.ndarray:
        """Corrected depth (mm) from reported depth (mm) with the estimated model."""
        return self.depth_model.apply(self.depth_params, np.asarray(measured_mm, float))


# --- initialization --------------------------------------------------------------------------
def _intr_vector(cam: CameraModel) -> np.ndarray:
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist], float)


def _camera(intr: np.ndarray, size: tuple[int, int], lens_model: str, name: str) -> CameraModel:
    return CameraModel(image_size=size, fx=intr[0], fy=intr[1], cx=intr[2], cy=intr[3],
                       dist=tuple(intr[4:]), lens_model=lens_model, name=name)


def _init_intrinsics(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], *,
                     lens_model: str, fix_k3: bool, fix_tangential: bool, name: str) -> CameraModel:
    """Intrinsics to start the joint solve from (tofcal.solve.single: Zhang + LM)."""
    from .single import calibrate_single

    r = calibrate_single(obj, img, size, lens_model=lens_model, fix_k3=fix_k3,
                         fix_tangential=fix_tangential, reject_outliers=False, name=name)
    return r.camera


def _pnp(obj: np.ndarray, img: np.ndarray, cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    ok, rvec, tvec = cv2.solvePnP(obj.astype(np.float64), img.astype(np.float64).reshape(-1, 1, 2),
                                  cam.K, cam.dist_array, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise SolveError("solvePnP failed")
    return R_from_rvec(rvec.ravel()), tvec.ravel()


def _mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def plane_alignment(n_rgb: np.ndarray, d_rgb: np.ndarray, n_tof: np.ndarray, d_tof: np.ndarray, *,
                    min_spread: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(R_rgb_tof, t_rgb_tof_mm) from matched planes ``n . X = d`` seen in both frames.

    n_* : (V, 3) unit normals, d_* : (V,) mm. Needs >= 3 planes whose normals span 3-D
    (smallest singular value of the normal matrix over the largest >= ``min_spread``);
    SolveError otherwise (degenerate geometry: all planes parallel).
    """
    n_rgb, n_tof = np.asarray(n_rgb, float), np.asarray(n_tof, float)
    if len(n_rgb) < 3 or len(n_rgb) != len(n_tof):
        raise SolveError(f"depth-only ToF mode needs >= 3 board planes, got {len(n_rgb)}")
    sv = np.linalg.svd(n_rgb, compute_uv=False)
    if sv[0] <= 0 or sv[2] / sv[0] < min_spread:
        raise SolveError(f"degenerate geometry: the {len(n_rgb)} board planes are (nearly) parallel or share "
                         f"an axis (normal spread {sv[2] / max(sv[0], 1e-12):.3f} < {min_spread}); tilt the "
                         f"board in two directions")
    H = n_tof.T @ n_rgb
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t, *_ = np.linalg.lstsq(n_rgb, np.asarray(d_rgb) - np.asarray(d_tof), rcond=None)
    return R, t


def _normal_spread(normals: np.ndarray) -> float:
    """sigma_2 / sigma_1 of the (V, 3) unit normals: ~ the sine of their angular spread."""
    if len(normals) < 2:
        return 0.0
    sv = np.linalg.svd(normals, compute_uv=False)
    return float(sv[1] / sv[0])


# --- the solve -----------------------------------------------------------------------------------
def _single_thread(fn):
    """Run ``fn`` with single-threaded BLAS (its systems are small; see _stereo_problem)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with P.single_thread_blas():
            return fn(*args, **kwargs)
    return wrapper


@_single_thread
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
    """Jointly calibrate an RGB camera and a ToF camera (see the module docstring).

    views : observations per view (StereoView). A view is used when the RGB or the IR
    detection has >= ``min_points`` points, or (depth-only ToF mode: no IR detection in any
    view) an RGB detection and a depth map.
    rgb_size / tof_size : (width, height) px; ``rgb_size=None`` for a ToF-only solve is not
    supported (use tofcal.solve.single).
    rgb_init / tof_init : starting (or, with ``fix_*_intrinsics``, fixed) intrinsics; without
    them cv2.calibrateCamera on the detections starts the solve. Depth-only ToF mode needs
    ``tof_init`` (a prior: IR corners are what determine ToF intrinsics).
    use_depth : include block 3 (``False`` = ``--no-depth``; automatic when no depth maps).
    depth_kind : ``"z"`` or ``"radial"``, what the sensor reports; never guessed.
    weights : {"rgb", "tof", "depth"} -> 1 / sigma (1/px, 1/mm) for every view; missing
    blocks are estimated from the data (pixel noise from leverage-corrected residuals after
    a first pass, depth noise first from the plane fits, then from the residuals), per view
    (``per_view_weights``: detection quality varies a lot between views) shrunk towards the
    block's pooled value.
    Raises SolveError for too few usable views, degenerate geometry or no convergence.
    """
    t_start = time.perf_counter()
    if depth_kind not in ("z", "radial"):
        raise InputError(f"depth kind must be 'z' or 'radial', got {depth_kind!r}")
    if lens_model not in LENS_MODELS:
        raise InputError(f"unknown lens model {lens_model!r}; known: {', '.join(LENS_MODELS)}")
    if rgb_size is None:
        raise InputError("stereo calibration needs the RGB image size")
    model = get_model(depth_model)
    weights = dict(weights or {})
    for k in weights:
        if k not in ("rgb", "tof", "depth"):
            raise InputError(f"unknown weight block {k!r}; known: rgb, tof, depth")
        if not weights[k] > 0:
            raise InputError(f"weight {k} must be positive, got {weights[k]}")
    obj_all = board.object_points()
    warnings: list[str] = []
    excluded: dict[str, str] = {}

    has_ir = any(v.n("tof") >= min_points for v in views)
    has_depth = any(v.has_depth for v in views)
    depth_only = not has_ir
    if depth_only and not has_depth:
        raise SolveError("no IR detections with >= %d points and no depth maps: nothing ties the ToF "
                         "camera to the RGB camera" % min_points)
    if depth_only and tof_init is None:
        raise SolveError("depth-only ToF mode (no IR detections) needs the ToF intrinsics: pass a prior "
                         "(--prior or rig.toml [priors.tof])")
    use_depth = bool(use_depth and has_depth)
    if depth_only and not use_depth:
        raise SolveError("depth-only ToF mode needs the depth residuals; --no-depth leaves nothing to solve")

    # --- usable views ---------------------------------------------------------------------
    used: list[StereoView] = []
    for v in views:
        n_rgb, n_tof = v.n("rgb"), v.n("tof")
        if n_rgb >= min_points or n_tof >= min_points:
            if depth_only and not v.has_depth:
                excluded[v.view] = "depth-only mode: no depth map"
                continue
            if depth_only and n_rgb < min_points:
                excluded[v.view] = f"depth-only mode: RGB detection has {n_rgb} < {min_points} points"
                continue
            used.append(v)
        else:
            excluded[v.view] = f"RGB {n_rgb} and IR {n_tof} points (< {min_points})"
    n_rgb_views = sum(v.n("rgb") >= min_points for v in used)
    n_tof_views = sum(v.n("tof") >= min_points for v in used)
    n_both = sum(v.n("rgb") >= min_points and v.n("tof") >= min_points for v in used)

    def too_few(what: str, n: int, need: int) -> None:
        bad = ", ".join(f"{k} ({r})" for k, r in excluded.items())
        raise SolveError(f"only {n} usable views {what} (need >= {need})"
                         + (f"; unusable: {bad}" if bad else ""))

    if not fix_rgb_intrinsics or rgb_init is None:
        if n_rgb_views < min_views:
            too_few("with RGB detections", n_rgb_views, min_views)
    if not depth_only and (not fix_tof_intrinsics or tof_init is None) and n_tof_views < min_views:
        too_few("with IR detections", n_tof_views, min_views)
    if not depth_only and n_both < 1 and extrinsics_init is None:
        too_few("seen by both cameras", n_both, 1)

    # --- intrinsics to start from --------------------------------------------------------------
    def obs(v: StereoView, cam: str) -> tuple[np.ndarray, np.ndarray]:
        ids, px = (v.rgb_ids, v.rgb_px) if cam == "rgb" else (v.tof_ids, v.tof_px)
        return obj_all[np.asarray(ids, int)], np.asarray(px, float).reshape(-1, 2)

    if rgb_init is None:
        pairs = [obs(v, "rgb") for v in used if v.n("rgb") >= min_points]
        rgb_init = _init_intrinsics([p[0] for p in pairs], [p[1] for p in pairs], rgb_size,
                                    lens_model=lens_model, fix_k3=fix_k3, fix_tangential=fix_tangential,
                                    name="rgb")
    if tof_init is None:
        pairs = [obs(v, "tof") for v in used if v.n("tof") >= min_points]
        tof_init = _init_intrinsics([p[0] for p in pairs], [p[1] for p in pairs], tof_size,
                                    lens_model=lens_model, fix_k3=fix_k3, fix_tangential=fix_tangential,
                                    name="tof")
    for cam, size, nm in ((rgb_init, rgb_size, "rgb"), (tof_init, tof_size, "tof")):
        if tuple(cam.image_size) != tuple(size):
            raise InputError(f"{nm} intrinsics are for {cam.image_size[0]}x{cam.image_size[1]} images, "
                             f"the images are {size[0]}x{size[1]}")
    # the IR labelling against the RGB one (single-camera intrinsics do not depend on it)
    warnings += reconcile_ir_order(used, board, rgb_init, tof_init)

    # --- per-view poses and the extrinsics to start from -----------------------------------------
    pose_rgb: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    pose_tof: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for v in used:
        if v.n("rgb") >= min_points:
            pose_rgb[v.view] = _pnp(*obs(v, "rgb"), rgb_init)
        if v.n("tof") >= min_points:
            pose_tof[v.view] = _pnp(*obs(v, "tof"), tof_init)
    both = [v.view for v in used if v.view in pose_rgb and v.view in pose_tof]
    if extrinsics_init is not None:
        R_e, t_e = (np.asarray(extrinsics_init[0], float).reshape(3, 3),
                    np.asarray(extrinsics_init[1], float).reshape(3))
    elif both:
        Rs = [pose_rgb[k][0] @ pose_tof[k][0].T for k in both]
        R_e = _mean_rotation(Rs)
        t_e = np.median([pose_rgb[k][1] - R_e @ pose_tof[k][1] for k in both], axis=0)
    else:
        R_e, t_e = np.eye(3), np.zeros(3)
    names = [v.view for v in used]
    R_v = np.zeros((len(used), 3, 3))
    t_v = np.zeros((len(used), 3))
    for i, v in enumerate(used):
        if v.view in pose_rgb:
            R_v[i], t_v[i] = pose_rgb[v.view]
        else:
            Rt, tt = pose_tof[v.view]
            R_v[i], t_v[i] = R_e @ Rt, R_e @ tt + t_e
    normals = R_v[:, :, 2]
    if not (fix_rgb_intrinsics and fix_tof_intrinsics) and _normal_spread(normals) < 0.05:
        warnings.append("all board views are nearly parallel: focal lengths and the depth scale are "
                        "poorly determined (tilt the board)")

    dm0 = np.asarray(depth_init, float) if depth_init is not None else np.array(model.identity, float)
    if len(dm0) != model.n_params:
        raise InputError(f"depth model {model.name} takes {model.n_params} parameters, got {len(dm0)}")
    st = P.State(_intr_vector(rgb_init), _intr_vector(tof_init), R_e, t_e, dm0, R_v, t_v)

    # --- depth samples -----------------------------------------------------------------------------
    rng = np.random.default_rng(seed)
    samples: dict[str, DepthSamples] = {}

    def extract(st: P.State, erode_px: float) -> None:
        samples.clear()
        tof_cam = _camera(st.tof, tof_size, lens_model, "tof")
        for i, v in enumerate(used):
            if not v.has_depth:
                continue
            R_tb = st.R_e.T @ st.R_v[i]
            t_tb = st.R_e.T @ (st.t_v[i] - st.t_e)
            s = extract_depth_samples(v.depth(), board, tof_cam, R_tb, t_tb, depth_kind=depth_kind,
                                      view=v.view, max_samples=depth_samples, erode_px=erode_px,
                                      rng=rng)
            samples[v.view] = s

    if use_depth:
        if depth_only:
            # the board region in the depth image needs the extrinsics: start from the prior
            # (or identity) with a generous erosion, align the planes, re-extract.
            erode = max(2.0, 0.04 * max(tof_size))
            for _ in range(3):
                extract(st, erode)
                ok = [i for i, v in enumerate(used) if v.view in samples and samples[v.view].plane is not None
                      and samples[v.view].n > 0]
                if len(ok) < 3:
                    raise SolveError(f"depth-only ToF mode: only {len(ok)} views with a board plane in the "
                                     f"depth map (need >= 3)")
                n_t = np.array([samples[used[i].view].plane.normal for i in ok])
                d_t = np.array([samples[used[i].view].plane.d_mm for i in ok])
                n_r = -st.R_v[ok][:, :, 2]  # board +z points away from the camera
                d_r = np.einsum("mi,mi->m", n_r, st.t_v[ok])
                if extrinsics_init is None or _ > 0:
                    st.R_e, st.t_e = plane_alignment(n_r, d_r, n_t, d_t)
                erode = 2.0
            extract(st, erode)
        else:
            extract(st, 2.0)
        for k, s in samples.items():
            if s.n == 0:
                warnings.append(f"view {k}: no usable depth pixels on the board "
                                f"(region {s.counts['region']}, valid {s.counts['valid']})")

    # --- assemble the observations --------------------------------------------------------------
    def stack(cam: str):
        X, uv, vi = [], [], []
        for i, v in enumerate(used):
            if v.n(cam) >= min_points:
                o, p = obs(v, cam)
                X.append(o)
                uv.append(p)
                vi.append(np.full(len(o), i))
        if not X:
            return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int)
        return np.concatenate(X), np.concatenate(uv), np.concatenate(vi)

    rgb_X, rgb_uv, rgb_vi = stack("rgb")
    tof_X, tof_uv, tof_vi = stack("tof")
    d_pix, d_meas, d_vi = [], [], []
    for i, v in enumerate(used):
        s = samples.get(v.view)
        if use_depth and s is not None and s.n:
            d_pix.append(s.pixels_px)
            d_meas.append(s.measured_mm)
            d_vi.append(np.full(s.n, i))
    if use_depth and not d_vi:
        raise SolveError("no view has usable depth pixels on the board (check the depth maps, the "
                         "depth unit and the board spec)")
    data = P.Data(rgb_X, rgb_uv, rgb_vi, tof_X, tof_uv, tof_vi,
                  np.concatenate(d_pix) if d_vi else np.zeros((0, 2)),
                  np.concatenate(d_meas) if d_vi else np.zeros(0),
                  np.concatenate(d_vi) if d_vi else np.zeros(0, int),
                  depth_kind, model, use_depth)

    # --- free parameters ----------------------------------------------------------------------------
    n_d = LENS_MODELS[lens_model]
    intr_names = list(INTR_NAMES) + list(DIST_NAMES[:n_d])

    def free_mask(fixed: bool) -> np.ndarray:
        m = np.full(4 + n_d, not fixed)
        if fix_k3:
            m[4 + 4] = False
        if fix_tangential:
            m[4 + 2:4 + 4] = False
        return m

    rgb_free = free_mask(fix_rgb_intrinsics)
    tof_free = free_mask(fix_tof_intrinsics or depth_only)
    if fix_k3:
        st.rgb[8] = 0.0 if not fix_rgb_intrinsics else st.rgb[8]
        st.tof[8] = 0.0 if not (fix_tof_intrinsics or depth_only) else st.tof[8]
    dm_free = np.full(model.n_params, use_depth and not fix_depth_model)
    lay = P.Layout.build(rgb_free=rgb_free, tof_free=tof_free, ext_free=not fix_extrinsics,
                         dm_free=dm_free, n_views=len(used), rgb_names=intr_names,
                         tof_names=intr_names, dm_names=list(model.param_names))

    # --- weights: start from the initial fits, re-estimate from the residuals -------------------------
    V = len(used)
    sig0 = {"rgb": 0.2, "tof": 0.2, "depth": 5.0}
    plane_rms = [s.plane.rms_mm for s in samples.values() if s.plane is not None and s.n]
    if plane_rms:
        sig0["depth"] = float(np.median(plane_rms))
    for k, wv in weights.items():
        sig0[k] = 1.0 / wv
    sig = {k: np.full(V, v) for k, v in sig0.items()}  # per view
    pooled = dict(sig0)
    estimated = [k for k in ("rgb", "tof", "depth") if k not in weights]
    passes: list[dict[str, Any]] = []
    n_outliers = 0
    rejected_pts: dict[str, dict[str, int]] = {"rgb": {}, "tof": {}}
    info_lm = None
    for pass_no in range(5):
        w = {k: 1.0 / sig[k] for k in sig}
        st, info_lm = P.solve_lm(st, data, lay, w, max_iterations=max_iterations)
        if not info_lm.converged:
            raise SolveError(f"stereo solve did not converge: {info_lm.message} (last cost "
                             f"{info_lm.cost:.6g}, initial {info_lm.initial_cost:.6g})")
        r, new = _residual_sigmas(st, data, lay, w, per_view=per_view_weights)
        passes.append({"sigmas": dict(pooled), "cost": info_lm.cost, "iterations": info_lm.iterations})
        if pass_no == 0 and outlier_sigma > 0:
            # corner observations farther than outlier_sigma x sigma (the point distance; 5
            # sigma: 4e-6 of Gaussian points), as the single-camera solve drops them (it had no
            # corner rejection: the corners a single solve rejected came back in the joint one)
            pw = P.point_weights(w, data, V)
            for cam in ("rgb", "tof"):
                a = 0 if cam == "rgb" else data.n_rows[0]  # after any RGB rows just dropped
                vi = getattr(data, f"{cam}_vi")
                if cam not in new or not len(vi):
                    continue
                px = r[a:a + 2 * len(vi)].reshape(-1, 2) / pw[cam][:, None]
                e = np.hypot(px[:, 0], px[:, 1])
                # each view's sigma from its median point distance (Rayleigh: median = 1.1774
                # sigma): the joint pose of a view is a compromise with the depth residuals,
                # which widens all its RGB residuals alike, so a pooled sigma (the rule of the
                # single-camera solve) would drop whole noisy views (primesense 0012: 8 of 48)
                # (and never below the pooled one: a view's median of ~50 points can be 20 % low)
                med = np.array([np.median(e[vi == i]) if np.any(vi == i) else np.inf for i in range(V)])
                keep = e <= outlier_sigma * (np.maximum(med, np.median(e)) / 1.1774)[vi]
                if keep.all():
                    continue
                for i in np.unique(vi[~keep]):
                    rejected_pts[cam][used[i].view] = int(np.sum(~keep & (vi == i)))
                for f in ("X", "uv", "vi"):
                    setattr(data, f"{cam}_{f}", getattr(data, f"{cam}_{f}")[keep])
                # the residual rows go with their points (x, y per point, in data order); the
                # sigmas are re-estimated by the next pass
                r = np.concatenate([r[:a], r[a:a + 2 * len(vi)][np.repeat(keep, 2)], r[a + 2 * len(vi):]])
                pw = P.point_weights(w, data, V)
        if pass_no == 0 and use_depth and outlier_sigma > 0 and "depth" in new:
            nr = sum(data.n_rows[:2])
            pw = P.point_weights(w, data, V)["depth"]
            rd = r[nr:] / pw
            keep = np.abs(rd) <= outlier_sigma * new["depth"][1][data.d_vi]
            if not keep.all():
                n_outliers = int((~keep).sum())
                data.d_pix, data.d_meas, data.d_vi = data.d_pix[keep], data.d_meas[keep], data.d_vi[keep]
                r, new = _residual_sigmas(st, data, lay, w, per_view=per_view_weights)
        change = 0.0
        for k in estimated:
            if k in new:
                change = max(change, float(np.max(np.abs(new[k][1] / sig[k] - 1.0))))
                pooled[k], sig[k] = new[k]
        if change < 0.02 and pass_no > 0:
            break
    for cam, per in rejected_pts.items():
        if per:
            warnings.append(f"rejected {sum(per.values())} {'RGB' if cam == 'rgb' else 'IR'} corner observations "
                            f"as outliers (> {outlier_sigma:g} sigma) in {len(per)} view"
                            f"{'s' if len(per) > 1 else ''} ({', '.join(f'{v}: {n}' for v, n in per.items())})")
    w = {k: 1.0 / sig[k] for k in sig}
    st, info_lm = P.solve_lm(st, data, lay, w, max_iterations=max_iterations)
    if not info_lm.converged:
        raise SolveError(f"stereo solve did not converge: {info_lm.message} (last cost {info_lm.cost:.6g})")
    ne = P.normal_equations(st, data, lay, w)
    r = ne.r
    pw_final = P.point_weights(w, data, V)

    # --- covariance (Schur complement over the poses: the whole J is never formed) -------------------
    dof = max(len(r) - lay.n, 1)
    var_factor = float(r @ r) / dof
    try:
        cov = P.covariance(ne).full()
    except np.linalg.LinAlgError:
        raise SolveError("degenerate geometry: the normal equations are singular (a parameter is not "
                         "determined by these views; fix it or add tilted views)") from None
    cov_scaled = cov * max(var_factor, 1e-300)
    sd = np.sqrt(np.maximum(np.diag(cov_scaled), 0.0))
    if np.any(np.diag(cov) < 0) or np.linalg.cond(ne.full_matrix()) > 1e15:
        warnings.append("the normal equations are nearly singular: some standard errors are meaningless")

    def pick_std(cols: np.ndarray) -> np.ndarray:
        return np.where(cols >= 0, sd[np.maximum(cols, 0)], 0.0)

    def cam_std(cols: np.ndarray) -> dict[str, Any]:
        s = pick_std(cols)
        return {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3]),
                "dist": [float(x) for x in s[4:]]}

    rvec = rvec_from_R(st.R_e)
    cov_w = np.zeros((3, 3))
    ec = lay.ext_cols[:3]
    if np.all(ec >= 0):
        cov_w = cov_scaled[np.ix_(ec, ec)]
    Jlog = _rvec_tangent_jacobian(st.R_e)
    rvec_std = np.sqrt(np.maximum(np.diag(Jlog @ cov_w @ Jlog.T), 0.0))
    std = {"rgb": cam_std(lay.rgb_cols), "tof": cam_std(lay.tof_cols), "rvec": rvec_std,
           "rotation_rad": pick_std(lay.ext_cols[:3]), "t_mm": pick_std(lay.ext_cols[3:]),
           "depth": pick_std(lay.dm_cols)}

    # --- residuals per view and block ------------------------------------------------------------------
    n_rgb_rows, n_tof_rows, _ = data.n_rows
    res_rgb = -(r[:n_rgb_rows].reshape(-1, 2) / pw_final["rgb"][:, None])
    res_tof = -(r[n_rgb_rows:n_rgb_rows + n_tof_rows].reshape(-1, 2) / pw_final["tof"][:, None])
    res_d = -(r[n_rgb_rows + n_tof_rows:] / pw_final["depth"])
    residuals = {"rgb": {}, "tof": {}, "depth": {}}
    observed = {"rgb": {}, "tof": {}, "depth_distance_mm": {}}
    d_dist = model.apply(st.dm, data.d_meas) if len(data.d_meas) else np.zeros(0)
    for i, name in enumerate(names):
        if np.any(data.rgb_vi == i):
            residuals["rgb"][name] = res_rgb[data.rgb_vi == i]
            observed["rgb"][name] = data.rgb_uv[data.rgb_vi == i]
        if np.any(data.tof_vi == i):
            residuals["tof"][name] = res_tof[data.tof_vi == i]
            observed["tof"][name] = data.tof_uv[data.tof_vi == i]
        if use_depth and np.any(data.d_vi == i):
            residuals["depth"][name] = res_d[data.d_vi == i]
            observed["depth_distance_mm"][name] = d_dist[data.d_vi == i]

    valid_range = None
    if use_depth and len(data.d_meas):
        corrected = model.apply(st.dm, data.d_meas)
        valid_range = (float(np.min(corrected)), float(np.max(corrected)))
        if valid_range[1] - valid_range[0] < 300.0:
            warnings.append(f"depth samples span only {valid_range[0]:.0f}-{valid_range[1]:.0f} mm: the depth "
                            f"scale is poorly determined; capture the board at more distances")

    rgb_cam = _camera(st.rgb, rgb_size, lens_model, "rgb")
    tof_cam = _camera(st.tof, tof_size, lens_model, "tof")
    info = {
        "iterations": info_lm.iterations, "cost": info_lm.cost, "message": info_lm.message,
        "passes": passes, "n_params": lay.n, "n_residuals": int(len(r)),
        "n_residuals_per_block": {"rgb": n_rgb_rows, "tof": n_tof_rows, "depth": int(len(res_d))},
        "variance_factor": var_factor, "depth_outliers_dropped": n_outliers,
        "rejected_points": rejected_pts,
        "depth_only_tof": depth_only, "use_depth": use_depth, "weights_estimated": estimated,
        "depth_samples": {k: s.counts for k, s in samples.items()},
        "plane_rms_mm": {k: s.plane.rms_mm for k, s in samples.items() if s.plane is not None},
        "time_s": time.perf_counter() - t_start,
        "fixed": {"rgb_intrinsics": bool(fix_rgb_intrinsics), "tof_intrinsics": bool(fix_tof_intrinsics or depth_only),
                  "extrinsics": bool(fix_extrinsics), "depth_model": bool(fix_depth_model or not use_depth),
                  "k3": bool(fix_k3), "tangential": bool(fix_tangential)},
    }
    return StereoResult(
        rgb=rgb_cam, tof=tof_cam, R_rgb_tof=st.R_e, t_rgb_tof_mm=st.t_e, depth_model=model,
        depth_params=st.dm, depth_std=std["depth"], depth_kind=depth_kind, std=std, views=names,
        R_rgb_board=st.R_v, t_rgb_board_mm=st.t_v, residuals=residuals, sigmas=dict(pooled),
        weights={k: 1.0 / v for k, v in pooled.items()}, view_sigmas={k: v.copy() for k, v in sig.items()},
        valid_range_mm=valid_range, observed=observed, covariance=cov_scaled, param_names=lay.names, info=info,
        warnings=warnings, excluded=excluded)


def _leverages(J, Ainv: np.ndarray, *, chunk_rows: int = 4096) -> np.ndarray:
    """Hat diagonal h_i = J_i A^-1 J_i^T of a sparse (m, n) J, in row chunks.

    The reference for :func:`_stereo_problem.leverages`, which the solve uses: that one
    never forms J (it works view by view from the block covariance)."""
    J = J.tocsr()
    h = np.empty(J.shape[0])
    for a in range(0, J.shape[0], chunk_rows):
        Jc = J[a:a + chunk_rows]
        h[a:a + chunk_rows] = np.asarray(Jc.multiply(Jc @ Ainv).sum(axis=1)).ravel()
    return h


def _residual_sigmas(st: P.State, data: P.Data, lay: P.Layout, w: dict[str, Any], *,
                     per_view: bool = True) -> tuple[np.ndarray, dict[str, tuple[float, np.ndarray]]]:
    """Weighted residuals (m,) at ``st`` and :func:`_block_sigmas` from them, with the
    leverages from the block covariance (pseudo-inverse when the normal equations are
    singular); memory O(one view's Jacobian), not O(J)."""
    V = len(st.R_v)
    ne = P.normal_equations(st, data, lay, w)
    try:
        cov = P.covariance(ne)
    except np.linalg.LinAlgError:
        cov = P.Covariance.from_full(np.linalg.pinv(ne.full_matrix()), lay.n_shared, V)
    h = P.leverages(st, data, lay, w, cov)
    return ne.r, _block_sigmas(ne.r, h, data, w, V, per_view=per_view)


def _block_sigmas(r: np.ndarray, h: np.ndarray, data: P.Data, w: dict[str, Any], n_views: int, *,
                  per_view: bool = True, prior_dof: float = 30.0) -> dict[str, tuple[float, np.ndarray]]:
    """Noise sigma per block from the residuals, corrected by the leverages (hat diagonal).

    r : (m,) weighted residuals, h : (m,) their leverages (evaluate's row order).
    Returns {block: (pooled sigma, (V,) per-view sigma)}. A view's sigma is shrunk towards
    the pooled one with the weight of ``prior_dof`` degrees of freedom (a view with few
    points keeps about the pooled value); ``per_view=False`` gives every view the pooled one.
    """
    pw = P.point_weights(w, data, n_views)
    n_rgb, n_tof, n_d = data.n_rows
    out: dict[str, tuple[float, np.ndarray]] = {}
    blocks = (("rgb", 0, n_rgb, data.rgb_vi, 2), ("tof", n_rgb, n_rgb + n_tof, data.tof_vi, 2),
              ("depth", n_rgb + n_tof, n_rgb + n_tof + n_d, data.d_vi, 1))
    for key, a, b, vi, per in blocks:
        if b - a < 4:
            continue
        ru2 = ((r[a:b].reshape(-1, per) / pw[key][:, None]) ** 2).sum(axis=1)
        dof = (1.0 - h[a:b]).reshape(-1, per).sum(axis=1)
        tot = float(dof.sum())
        if tot <= 1:
            continue
        pooled_var = float(ru2.sum() / tot)
        ss = np.bincount(vi, weights=ru2, minlength=n_views)
        dd = np.bincount(vi, weights=dof, minlength=n_views)
        var = (ss + prior_dof * pooled_var) / (dd + prior_dof) if per_view else np.full(n_views, pooled_var)
        out[key] = (float(np.sqrt(pooled_var)), np.sqrt(var))
    return out


def _rvec_tangent_jacobian(R: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """d rvec(exp([w]x) R) / d w at w = 0 (3, 3), by central differences."""
    out = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        out[:, j] = (rvec_from_R(R_from_rvec(e) @ R) - rvec_from_R(R_from_rvec(-e) @ R)) / (2 * eps)
    return out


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
