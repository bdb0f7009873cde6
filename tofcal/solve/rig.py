"""Joint calibration of a rig of N named cameras (colour and ToF) in one solve.

One Levenberg-Marquardt over every camera's intrinsics, every camera's pose relative to the
reference camera, one board pose per view (in the reference frame) and each ToF camera's
depth correction, with weighted residual blocks: reprojection per camera (px) and
depth-to-board-plane per ToF camera (mm), each weighted by its estimated noise; standard
errors for everything from the block covariance. ``tofcal calibrate stereo`` is the
two-camera case (tofcal.solve.stereo wraps this).

Initialization: each camera's single calibration (tofcal.solve.single) unless intrinsics
are given; the cameras are joined by a maximum spanning tree over the number of views two
cameras share, each edge's relative pose averaged over the shared views (chordal mean
rotation with outlying views dropped, median translation); a ToF camera without any IR
detection is placed by aligning its depth planes with the board planes (depth-only mode).

Frames, units and depth kinds: docs/conventions.md. The method and what it achieves:
docs/rig.md. Entry point: :func:`calibrate_rig`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..board import Board
from ..camera import LENS_MODELS, CameraModel
from ..errors import InputError, SolveError
from ..geometry import R_from_rvec, rotation_angle_deg, rvec_from_R
from . import _rig_problem as P
from ..depth_model import DepthCorrection, get_model, normalized_pixel
from .depth_samples import DEFAULT_SAMPLES, DepthSamples, extract_depth_samples

INTR_NAMES = ("fx", "fy", "cx", "cy")
DIST_NAMES = {"opencv5": ("k1", "k2", "p1", "p2", "k3"),
              "opencv8": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
              "fisheye": ("k1", "k2", "k3", "k4")}
CAMERA_KINDS = ("color", "tof")
#: relative cost decrease at which a weight-estimation pass stops (the final solve: 1e-12)
PASS_FTOL = 1e-8


# --- inputs ------------------------------------------------------------------------------------
@dataclass
class RigView:
    """Observations of one view (one board pose). Any camera may be missing.

    points : {camera: (ids (N,) int indices into ``Board.object_points()``, px (N, 2) float
    detected px, OpenCV centres)}; depth : {ToF camera: (h, w) float depth in mm (NaN
    invalid) or the path of the depth image, read when the solve needs it}.
    """

    view: str
    points: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    depth: dict[str, Any] = field(default_factory=dict)
    depth_unit_mm: float = 1.0
    confidence: dict[str, Any] = field(default_factory=dict)

    def n(self, camera: str) -> int:
        p = self.points.get(camera)
        return 0 if p is None or p[0] is None else int(len(p[0]))

    def has_depth(self, camera: str) -> bool:
        return self.depth.get(camera) is not None

    def depth_map(self, camera: str) -> np.ndarray | None:
        """(h, w) depth, mm (NaN invalid): the array given, or read from its path."""
        d = self.depth.get(camera)
        if d is None or isinstance(d, np.ndarray):
            return d
        from ..capture import read_depth

        return read_depth(d, unit_mm=self.depth_unit_mm)

    def confidence_map(self, camera: str) -> np.ndarray | None:
        """(h, w) confidence in [0, 1]: the array given, read from its path, or None."""
        c = self.confidence.get(camera)
        if c is None or isinstance(c, np.ndarray):
            return c
        from ..capture import read_confidence

        return read_confidence(c)


@dataclass(frozen=True)
class RigCamera:
    """One camera of the rig and what the solve may assume about it.

    kind : "color" or "tof" (a ToF camera's IR corners go in ``RigView.points``, its depth
    maps in ``RigView.depth``). image_size : (width, height) px.
    init : starting intrinsics (held with ``fix_intrinsics``); None = single calibration.
    depth_kind / depth_model / depth_init / fix_depth_model : the ToF depth correction
    (tofcal.solve.depth_model), ignored for colour cameras.
    extrinsics_init : (R_ref_cam, t_ref_cam_mm) to start from (held with ``fix_extrinsics``).
    label : the name used in messages (default: the camera name).
    """

    name: str
    kind: str
    image_size: tuple[int, int]
    lens_model: str = "opencv5"
    init: CameraModel | None = None
    fix_intrinsics: bool = False
    depth_kind: str = "z"
    depth_model: str = "scale_offset"
    depth_init: tuple[float, ...] | None = None
    fix_depth_model: bool = False
    extrinsics_init: tuple[Any, Any] | None = None
    fix_extrinsics: bool = False
    label: str = ""

    def __post_init__(self) -> None:
        if self.kind not in CAMERA_KINDS:
            raise InputError(f"camera {self.name}: unknown kind {self.kind!r}; known: {', '.join(CAMERA_KINDS)}")
        if self.lens_model not in LENS_MODELS or self.lens_model not in DIST_NAMES:
            raise InputError(f"camera {self.name}: unknown lens model {self.lens_model!r}; known: "
                             f"{', '.join(m for m in DIST_NAMES if m in LENS_MODELS)}")
        if self.depth_kind not in ("z", "radial"):
            raise InputError(f"depth kind must be 'z' or 'radial', got {self.depth_kind!r}")
        if self.image_size is None or len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise InputError(f"camera {self.name}: image size must be (width, height) > 0, got {self.image_size}")

    @property
    def tag(self) -> str:
        return self.label or self.name


@dataclass(frozen=True)
class RigOptions:
    """Options of :func:`calibrate_rig` (see there)."""

    reference: str | None = None
    use_depth: bool = True
    fix_k3: bool = False
    fix_tangential: bool = False
    weights: Mapping[str, float] = field(default_factory=dict)
    depth_samples: int = DEFAULT_SAMPLES
    min_points: int = 6
    min_views: int = 3
    max_iterations: int = 100
    outlier_sigma: float = 5.0
    per_view_weights: bool = True
    noise_cap: float = 10.0
    seed: int = 0


@dataclass
class DepthFit:
    """A ToF camera's estimated depth correction."""

    model: DepthCorrection
    params: np.ndarray
    std: np.ndarray
    depth_kind: str
    estimated: bool
    valid_range_mm: tuple[float, float] | None

    def correct(self, measured_mm: np.ndarray, *, pix_n: np.ndarray | None = None) -> np.ndarray:
        """Corrected depth, mm; ``pix_n`` (tofcal.depth_model.normalized_pixel) for the
        pixel-position models."""
        return self.model.apply(self.params, np.asarray(measured_mm, float), pix_n=pix_n)


@dataclass
class RigResult:
    """What :func:`calibrate_rig` found. Frames: X_ref = R_ref_cam[c] X_c + t_ref_cam_mm[c].

    cameras : {name: CameraModel} in camera order; kinds {name: "color" | "tof"}.
    std : {name: {fx, fy, cx, cy, dist}} intrinsics standard errors (0 where held).
    ext_std : {name: {"rvec" (3,) rad, "rotation_rad" (3,) tangent, "t_mm" (3,)}}.
    depth : {ToF name: DepthFit}.
    views : view stems with a board pose; R_ref_board (V, 3, 3), t_ref_board_mm (V, 3).
    residuals : {block key: {view: observed - predicted}}: a camera's block (N, 2) px,
    ``<tof>.depth`` (N,) mm (measured - predicted); observed : the same keys, the detected
    px and the corrected depth of each depth sample.
    sigmas / weights / view_sigmas : per block key (pooled sigma, 1 / sigma, (V,) per view).
    """

    reference: str
    cameras: dict[str, CameraModel]
    kinds: dict[str, str]
    R_ref_cam: dict[str, np.ndarray]
    t_ref_cam_mm: dict[str, np.ndarray]
    std: dict[str, dict[str, Any]]
    ext_std: dict[str, dict[str, np.ndarray]]
    depth: dict[str, DepthFit]
    views: list[str]
    R_ref_board: np.ndarray
    t_ref_board_mm: np.ndarray
    residuals: dict[str, dict[str, np.ndarray]]
    observed: dict[str, dict[str, np.ndarray]]
    sigmas: dict[str, float]
    weights: dict[str, float]
    view_sigmas: dict[str, np.ndarray]
    covariance: np.ndarray
    param_names: list[str]
    info: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    excluded: dict[str, str] = field(default_factory=dict)
    depth_pixels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # {tof: {view: (N, 2) px}}

    def transform(self, dst: str, src: str) -> tuple[np.ndarray, np.ndarray]:
        """(R_dst_src, t_dst_src_mm): points of camera ``src`` into camera ``dst``."""
        Rd, td = self.R_ref_cam[dst], self.t_ref_cam_mm[dst]
        Rs, ts = self.R_ref_cam[src], self.t_ref_cam_mm[src]
        return Rd.T @ Rs, Rd.T @ (ts - td)


# --- initialization ------------------------------------------------------------------------------
def intr_vector(cam: CameraModel) -> np.ndarray:
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist], float)


def camera_from_vector(intr: np.ndarray, size: tuple[int, int], lens_model: str, name: str) -> CameraModel:
    return CameraModel(image_size=tuple(size), fx=intr[0], fy=intr[1], cx=intr[2], cy=intr[3],
                       dist=tuple(intr[4:]), lens_model=lens_model, name=name)


def init_intrinsics(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], *,
                    lens_model: str, fix_k3: bool, fix_tangential: bool, name: str,
                    return_sigma: bool = False):
    """Intrinsics to start the joint solve from (tofcal.solve.single: Zhang + LM); with
    ``return_sigma`` (camera, its noise sigma px per axis alone)."""
    from .single import calibrate_single

    r = calibrate_single(obj, img, size, lens_model=lens_model, fix_k3=fix_k3,
                         fix_tangential=fix_tangential, reject_outliers=False, name=name)
    return (r.camera, float(r.sigma_px)) if return_sigma else r.camera


def pnp(obj: np.ndarray, img: np.ndarray, cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_board, t_cam_board_mm) of one view (iterative PnP with ``cam``)."""
    import cv2

    from ..geometry import pnp_inputs

    P, pts, K, dist = pnp_inputs(obj, img, cam)
    if len(P) < 4:
        raise SolveError("solvePnP failed (fewer than 4 corners inside the fisheye model's 90 degrees)")
    ok, rvec, tvec = cv2.solvePnP(P, pts.reshape(-1, 1, 2), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise SolveError("solvePnP failed")
    return R_from_rvec(rvec.ravel()), tvec.ravel()


def rough_rotation(obj: np.ndarray, px: np.ndarray, cam: CameraModel) -> np.ndarray | None:
    """R_cam_board of one view from a planar PnP (IPPE) with rough intrinsics, or None."""
    import cv2

    from ..geometry import pnp_inputs

    P, pts, K, dist = pnp_inputs(obj, px, cam)
    if len(P) < 4:
        return None
    try:
        ok, rvec, _ = cv2.solvePnP(P, pts, K, dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None
    return cv2.Rodrigues(rvec)[0] if ok else None


def mean_rotation(Rs: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean of rotation matrices (the nearest rotation to their sum)."""
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def robust_relative_pose(poses_a: Sequence[tuple[np.ndarray, np.ndarray]],
                         poses_b: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, int]:
    """(R_a_b, t_a_b_mm, n_dropped): the pose of camera b in camera a from the board poses
    (R_cam_board, t_cam_board_mm) both cameras saw in the same views.

    The rotation is the chordal mean of the per-view R_a_board R_b_board^T, recomputed
    without the views more than 4x the median angle (and more than 5 deg) from it (a
    flipped or mislabelled PnP pose; a rough start's few-degree scatter is kept); t is the
    median over the kept views of t_a_board - R_a_b t_b_board.
    """
    Rs = [Ra @ Rb.T for (Ra, _), (Rb, _) in zip(poses_a, poses_b)]
    R = mean_rotation(Rs)
    keep = np.ones(len(Rs), bool)
    if len(Rs) >= 3:
        ang = np.array([rotation_angle_deg(Ri, R) for Ri in Rs])
        keep = ang <= max(4.0 * float(np.median(ang)), 5.0)
        if keep.sum() >= 2 and not keep.all():
            R = mean_rotation([Ri for Ri, k in zip(Rs, keep) if k])
        else:
            keep[:] = True
    ts = np.array([ta - R @ tb for (_, ta), (_, tb) in zip(poses_a, poses_b)])
    return R, np.median(ts[keep], axis=0), int((~keep).sum())


def plane_alignment(n_ref: np.ndarray, d_ref: np.ndarray, n_cam: np.ndarray, d_cam: np.ndarray, *,
                    min_spread: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(R_ref_cam, t_ref_cam_mm) from matched planes ``n . X = d`` seen in both frames.

    n_* : (V, 3) unit normals, d_* : (V,) mm. Needs >= 3 planes whose normals span 3-D
    (smallest singular value of the normal matrix over the largest >= ``min_spread``);
    SolveError otherwise (degenerate geometry: all planes parallel).
    """
    n_ref, n_cam = np.asarray(n_ref, float), np.asarray(n_cam, float)
    if len(n_ref) < 3 or len(n_ref) != len(n_cam):
        raise SolveError(f"depth-only ToF mode needs >= 3 board planes, got {len(n_ref)}")
    sv = np.linalg.svd(n_ref, compute_uv=False)
    if sv[0] <= 0 or sv[2] / sv[0] < min_spread:
        raise SolveError(f"degenerate geometry: the {len(n_ref)} board planes are (nearly) parallel or share "
                         f"an axis (normal spread {sv[2] / max(sv[0], 1e-12):.3f} < {min_spread}); tilt the "
                         f"board in two directions")
    H = n_cam.T @ n_ref
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t, *_ = np.linalg.lstsq(n_ref, np.asarray(d_ref) - np.asarray(d_cam), rcond=None)
    return R, t


def normal_spread(normals: np.ndarray) -> float:
    """sigma_2 / sigma_1 of the (V, 3) unit normals: ~ the sine of their angular spread."""
    if len(normals) < 2:
        return 0.0
    sv = np.linalg.svd(normals, compute_uv=False)
    return float(sv[1] / sv[0])


def rotated_ids(ids: np.ndarray, cols: int, rows: int, quarter_turns: int) -> np.ndarray:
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


def reconcile_order(views: list[RigView], board: Board, cam_a: str, model_a: CameraModel, cam_b: str,
                    model_b: CameraModel, *, label_a: str = "", label_b: str = "") -> list[str]:
    """Make camera ``cam_b``'s corner ids of every view name the same physical corners as
    camera ``cam_a``'s.

    Each camera canonicalizes its grid on its own (tofcal.detect.checkerboard.canonical_order);
    a board rolled near 90 deg in the image (or a camera mounted rolled against the other)
    can be canonicalized differently in the two, one grid labelled turned by 180 deg (any
    quarter turn for a square grid). Only the right labelling makes the rotation between the
    cameras, R_a_board R_b_board^T from a rough PnP per view (rough intrinsics are enough),
    the same in every view: a turned labelling adds a half turn about the board normal,
    which points elsewhere in every view. The labelling of each view that agrees best with
    the most consistent reference is kept (a minority or a majority of turned views alike).
    Returns one warning per relabelled view; ``views`` change in place. Coded boards
    (ChArUco, AprilGrid) are left alone: their ids come from the markers, the same physical
    corners in every camera, and any relabelling would break them.
    """
    if board.coded:
        return []
    label_a, label_b = label_a or cam_a, label_b or cam_b
    cols, rows = board.cols, board.rows
    obj = board.object_points()
    turns_all = (0, 1, 2, 3) if cols == rows else (0, 2)
    cand: dict[int, dict[int, np.ndarray]] = {}
    for i, v in enumerate(views):
        if v.n(cam_a) < 4 or v.n(cam_b) < 4:
            continue
        ids_a, px_a = v.points[cam_a]
        ids_b, px_b = v.points[cam_b]
        R_a = rough_rotation(obj[ids_a], px_a, model_a)
        if R_a is None:
            continue
        rel = {}
        for t in turns_all:
            R_b = rough_rotation(obj[rotated_ids(np.asarray(ids_b, int), cols, rows, t)], px_b, model_b)
            if R_b is not None:
                rel[t] = R_a @ R_b.T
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
        return []  # no consistent relative rotation (rough intrinsics too far off?): leave as detected
    out = []
    for i in views_idx:
        cols_i = np.flatnonzero(view_of == i)
        j = cols_i[int(np.argmin(ang[ref, cols_i]))]
        t, a = keys[j][1], float(ang[ref, j])
        if t == 0 or a > 15.0 or rotation_angle_deg(cand[i][0], cand[i][t]) < 30.0:
            continue
        v = views[i]
        ids_b, px_b = v.points[cam_b]
        ids = rotated_ids(np.asarray(ids_b, int), cols, rows, t)
        order = np.argsort(ids, kind="stable")
        v.points[cam_b] = (ids[order], np.asarray(px_b, float)[order])
        out.append(f"view {v.view}: the {label_b} grid was labelled turned by {t * 90} deg against the {label_a} one "
                   f"(board rolled near the canonical-order limit); {label_b} corner ids relabelled to match")
    return out


def spanning_tree(cameras: Sequence[str], reference: str, shared: Mapping[tuple[str, str], int]
                  ) -> list[tuple[str, str]]:
    """Edges (parent, child) of a maximum spanning tree from ``reference`` (Prim), the
    weight of an edge being the number of views both cameras saw (ties: the camera nearer
    the reference in the tree, then the earlier in ``cameras``: deterministic); cameras
    sharing no view with the tree are left out (the caller decides what to do with them)."""
    inside = [reference]
    edges: list[tuple[str, str]] = []
    while True:
        best = None
        for a in inside:  # in tree order, then camera order: ties broken the same way every run
            for b in cameras:
                if b in inside:
                    continue
                n = shared.get((a, b), 0) or shared.get((b, a), 0)
                if n and (best is None or n > best[0]):
                    best = (n, a, b)
        if best is None:
            return edges
        edges.append((best[1], best[2]))
        inside.append(best[2])


# --- the solve -----------------------------------------------------------------------------------
def _single_thread(fn):
    """Run ``fn`` with single-threaded BLAS (its systems are small; see _rig_problem)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with P.single_thread_blas():
            return fn(*args, **kwargs)
    return wrapper


def _check_weights(weights: Mapping[str, float], keys: Sequence[str]) -> dict[str, float]:
    out = dict(weights or {})
    for k, v in out.items():
        if k not in keys:
            raise InputError(f"unknown weight block {k!r}; known: {', '.join(keys)}")
        if not v > 0:
            raise InputError(f"weight {k} must be positive, got {v}")
    return out


@_single_thread
def calibrate_rig(views: Sequence[RigView], board: Board, cameras: Sequence[RigCamera],
                  options: RigOptions = RigOptions()) -> RigResult:
    """Jointly calibrate a rig of named cameras (see the module docstring).

    views : observations per view (RigView); a view is used when some camera has
    >= ``options.min_points`` points in it (a view only a ToF camera's depth map saw has no
    board pose and is not used).
    cameras : the rig, in camera order; the reference is ``options.reference`` or the
    first colour camera (the first camera when there is none).
    options.weights : {block key: 1 / sigma}: block keys are the camera names
    (reprojection, 1/px) and ``<tof>.depth`` (1/mm); missing blocks are estimated from the
    data (pixel noise from leverage-corrected residuals after a first pass, depth noise
    first from the plane fits), per view (``per_view_weights``) shrunk towards the pooled.
    A camera calibrated alone for the start has its pooled pixel sigma capped at
    ``noise_cap`` x that noise alone (0: no cap): a misfit depth model cannot inflate the
    pixel sigmas without bound and so lower their weight.
    The result's ``sigmas`` are what the joint residuals say (``info["residual_sigmas"]``);
    ``weights`` are 1 / the sigmas the solve used. Passes before the last only estimate the
    weights and need not converge. The first pass starts each view down-weighted by its
    cameras' disagreement at the start (:func:`start_disagreement`).
    Raises SolveError for too few usable views, cameras not tied to the rest, degenerate
    geometry or no convergence; InputError for inconsistent inputs.
    """
    t_start = time.perf_counter()
    opt = options
    cams = list(cameras)
    if not cams:
        raise InputError("a rig needs at least one camera")
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise InputError(f"camera names must be unique, got {', '.join(names)}")
    by_name = {c.name: c for c in cams}
    ref = opt.reference or next((c.name for c in cams if c.kind == "color"), names[0])
    if ref not in by_name:
        raise InputError(f"reference camera {ref!r} is not in the rig ({', '.join(names)})")
    models = {c.name: get_model(c.depth_model) for c in cams if c.kind == "tof"}
    block_keys = names + [f"{c}.depth" for c in models]
    weights = _check_weights(opt.weights, block_keys)
    mp = opt.min_points
    obj_all = board.object_points()
    warnings: list[str] = []
    excluded: dict[str, str] = {}

    has_pts = {c: any(v.n(c) >= mp for v in views) for c in names}
    has_depth = {c: any(v.has_depth(c) for v in views) for c in models}
    depth_only = {c for c in models if not has_pts[c]}
    for c in depth_only:
        if not has_depth[c]:
            which = f" {c}" if len(models) > 1 else ""
            raise SolveError(f"no IR detections with >= {mp} points and no depth maps: nothing ties the ToF "
                             f"camera{which} to the {by_name[ref].tag} camera")
        if by_name[c].init is None:
            raise SolveError("depth-only ToF mode (no IR detections) needs the ToF intrinsics: pass a prior "
                             f"(--prior or rig.toml [priors.{c}])")
    use_depth = {c: bool(opt.use_depth and has_depth[c]) for c in models}
    for c in depth_only:
        if not use_depth[c]:
            raise SolveError("depth-only ToF mode needs the depth residuals; --no-depth leaves nothing to solve")

    # --- usable views ---------------------------------------------------------------------------
    used: list[RigView] = []
    for v in views:
        if any(v.n(c) >= mp for c in names):
            used.append(v)
        else:
            excluded[v.view] = " and ".join(f"{by_name[c].tag} {v.n(c)}" for c in names if c not in depth_only) \
                + f" points (< {mp})"

    def too_few(what: str, n: int, need: int) -> None:
        bad = ", ".join(f"{k} ({r})" for k, r in excluded.items())
        raise SolveError(f"only {n} usable views {what} (need >= {need})" + (f"; unusable: {bad}" if bad else ""))

    for c in cams:
        if c.name in depth_only:
            continue
        n_c = sum(v.n(c.name) >= mp for v in used)
        if (not c.fix_intrinsics or c.init is None) and n_c < opt.min_views:
            too_few(f"with {c.tag} detections", n_c, opt.min_views)

    # --- intrinsics to start from ------------------------------------------------------------------
    def obs(v: RigView, cam: str) -> tuple[np.ndarray, np.ndarray]:
        ids, px = v.points[cam]
        return obj_all[np.asarray(ids, int)], np.asarray(px, float).reshape(-1, 2)

    init: dict[str, CameraModel] = {}
    noise_alone: dict[str, float] = {}  # each camera's pixel noise in its own calibration
    for c in cams:
        if c.init is not None:
            init[c.name] = c.init
        else:
            pairs = [obs(v, c.name) for v in used if v.n(c.name) >= mp]
            init[c.name], noise_alone[c.name] = init_intrinsics(
                [p[0] for p in pairs], [p[1] for p in pairs], c.image_size, lens_model=c.lens_model,
                fix_k3=opt.fix_k3, fix_tangential=opt.fix_tangential, name=c.name, return_sigma=True)
        if tuple(init[c.name].image_size) != tuple(c.image_size):
            s = init[c.name].image_size
            raise InputError(f"{c.tag} intrinsics are for {s[0]}x{s[1]} images, the images are "
                             f"{c.image_size[0]}x{c.image_size[1]}")
        if init[c.name].lens_model != c.lens_model:
            init[c.name] = _convert_lens(init[c.name], c.lens_model)

    # --- which cameras share views: the spanning tree, corner order, relative poses ---------------
    seen = {c: {v.view for v in used if v.n(c) >= mp} for c in names}
    shared = {(a, b): len(seen[a] & seen[b]) for a in names for b in names if a < b}
    tree = spanning_tree([c for c in names if c not in depth_only], ref, shared)
    for parent, child in tree:  # the labelling against the parent (single intrinsics do not depend on it)
        warnings += reconcile_order(used, board, parent, init[parent], child, init[child],
                                    label_a=by_name[parent].tag, label_b=by_name[child].tag)
    pose: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {c: {} for c in names}
    for v in used:
        for c in names:
            if v.n(c) >= mp:
                pose[c][v.view] = pnp(*obs(v, c), init[c])
    R_ref = {ref: np.eye(3)}
    t_ref = {ref: np.zeros(3)}
    for c in cams:
        if c.extrinsics_init is not None:
            if c.name == ref:
                continue
            R_ref[c.name] = np.asarray(c.extrinsics_init[0], float).reshape(3, 3)
            t_ref[c.name] = np.asarray(c.extrinsics_init[1], float).reshape(3)
    for parent, child in tree:
        if child in R_ref:
            continue
        common = [k for k in pose[parent] if k in pose[child]]
        R_pc, t_pc, n_drop = robust_relative_pose([pose[parent][k] for k in common],
                                                  [pose[child][k] for k in common])
        if n_drop:
            warnings.append(f"{by_name[child].tag} -> {by_name[parent].tag} start: {n_drop} of {len(common)} shared "
                            f"views disagree on the relative rotation and were left out of it")
        R_ref[child] = R_ref[parent] @ R_pc
        t_ref[child] = R_ref[parent] @ t_pc + t_ref[parent]
    loose = [c for c in names if c not in R_ref and c not in depth_only]
    if loose:
        n_both = 0
        if len(names) == 2:  # the stereo message
            too_few("seen by both cameras", n_both, 1)
        raise SolveError(f"camera {', '.join(by_name[c].tag for c in loose)} shares no view with the "
                         f"{by_name[ref].tag} camera or any camera tied to it: capture views both see")
    for c in depth_only:
        R_ref.setdefault(c, np.eye(3))
        t_ref.setdefault(c, np.zeros(3))

    # board poses in the reference frame: from the reference camera, else from the first camera
    # of the tree (closest to the reference) that saw the view
    order = [ref] + [child for _, child in tree]
    view_names = [v.view for v in used]
    V = len(used)
    R_v = np.zeros((V, 3, 3))
    t_v = np.zeros((V, 3))
    for i, v in enumerate(used):
        c = next(c for c in order if v.view in pose[c])
        Rc, tc = pose[c][v.view]
        R_v[i], t_v[i] = R_ref[c] @ Rc, R_ref[c] @ tc + t_ref[c]
    if not all(c.fix_intrinsics for c in cams) and normal_spread(R_v[:, :, 2]) < 0.05:
        warnings.append("all board views are nearly parallel: focal lengths and the depth scale are "
                        "poorly determined (tilt the board)")

    dm0 = []
    for c in cams:
        if c.kind != "tof":
            dm0.append(np.zeros(0))
            continue
        m = models[c.name]
        d0 = np.asarray(c.depth_init, float) if c.depth_init is not None else np.array(m.identity, float)
        if len(d0) != m.n_params:
            raise InputError(f"depth model {m.name} takes {m.n_params} parameters, got {len(d0)}")
        dm0.append(d0)
    st = P.State([intr_vector(init[c]) for c in names], np.stack([R_ref[c] for c in names]),
                 np.stack([t_ref[c] for c in names]), dm0, R_v, t_v)

    # --- depth samples ----------------------------------------------------------------------------------
    rng = np.random.default_rng(opt.seed)
    samples: dict[str, dict[str, DepthSamples]] = {c: {} for c in models}

    def extract(st: P.State, cam: str, erode_px: float) -> None:
        ci = names.index(cam)
        samples[cam].clear()
        model_c = camera_from_vector(st.intr[ci], by_name[cam].image_size, by_name[cam].lens_model, cam)
        for i, v in enumerate(used):
            if not v.has_depth(cam):
                continue
            R_cb = st.R_ref_cam[ci].T @ st.R_ref_board[i]
            t_cb = st.R_ref_cam[ci].T @ (st.t_ref_board_mm[i] - st.t_ref_cam_mm[ci])
            samples[cam][v.view] = extract_depth_samples(
                v.depth_map(cam), board, model_c, R_cb, t_cb, depth_kind=by_name[cam].depth_kind, view=v.view,
                max_samples=opt.depth_samples, erode_px=erode_px, rng=rng, confidence=v.confidence_map(cam))

    for cam in models:
        if not use_depth[cam]:
            continue
        ci = names.index(cam)
        if cam in depth_only:
            # the board region in the depth image needs the extrinsics: start from the prior (or
            # identity) with a generous erosion, align the planes, re-extract.
            size = by_name[cam].image_size
            erode = max(2.0, 0.04 * max(size))
            for k in range(3):
                extract(st, cam, erode)
                ok = [i for i, v in enumerate(used) if v.view in samples[cam]
                      and samples[cam][v.view].plane is not None and samples[cam][v.view].n > 0]
                if len(ok) < 3:
                    raise SolveError(f"depth-only ToF mode: only {len(ok)} views with a board plane in the "
                                     f"depth map (need >= 3)")
                n_t = np.array([samples[cam][used[i].view].plane.normal for i in ok])
                d_t = np.array([samples[cam][used[i].view].plane.d_mm for i in ok])
                n_r = -st.R_ref_board[ok][:, :, 2]  # board +z points away from the camera
                d_r = np.einsum("mi,mi->m", n_r, st.t_ref_board_mm[ok])
                if by_name[cam].extrinsics_init is None or k > 0:
                    st.R_ref_cam[ci], st.t_ref_cam_mm[ci] = plane_alignment(n_r, d_r, n_t, d_t)
                erode = 2.0
            extract(st, cam, erode)
        else:
            extract(st, cam, 2.0)
        for k, s in samples[cam].items():
            if s.n == 0:
                warnings.append(f"view {k}: no usable depth pixels on the board "
                                f"(region {s.counts['region']}, valid {s.counts['valid']})"
                                + (f" ({by_name[cam].tag})" if len(models) > 1 else ""))

    # --- assemble the observations -------------------------------------------------------------------
    def stack(cam: str) -> P.Reproj:
        X, uv, vi = [], [], []
        for i, v in enumerate(used):
            if v.n(cam) >= mp:
                o, p = obs(v, cam)
                X.append(o)
                uv.append(p)
                vi.append(np.full(len(o), i))
        if not X:
            return P.Reproj.empty()
        return P.Reproj(np.concatenate(X), np.concatenate(uv), np.concatenate(vi))

    depth_obs: list[P.DepthObs | None] = []
    for c in cams:
        if c.kind != "tof" or not use_depth[c.name]:
            depth_obs.append(None)
            continue
        pix, meas, vi, wts = [], [], [], []
        for i, v in enumerate(used):
            s = samples[c.name].get(v.view)
            if s is not None and s.n:
                pix.append(s.pixels_px)
                meas.append(s.measured_mm)
                vi.append(np.full(s.n, i))
                wts.append(np.ones(s.n) if s.confidence is None else s.confidence)
        if not vi:
            raise SolveError("no view has usable depth pixels on the board (check the depth maps, the "
                             "depth unit and the board spec)")
        weighted = any(samples[c.name][k].confidence is not None for k in samples[c.name])
        depth_obs.append(P.DepthObs(np.concatenate(pix), np.concatenate(meas), np.concatenate(vi),
                                    c.depth_kind, models[c.name], np.concatenate(wts) if weighted else None,
                                    normalized_pixel(np.concatenate(pix), c.image_size)))
        if weighted:
            low = sum(s.counts.get("low_confidence", 0) for s in samples[c.name].values())
            warnings.append(f"{by_name[c.name].tag}: depth samples weighted by their confidence maps "
                            f"({low} board pixels below confidence 0.5 left out)")
    data = P.Data(names, [c.lens_model for c in cams], [stack(c) for c in names], depth_obs)

    # --- free parameters -----------------------------------------------------------------------------
    intr_free, intr_names = [], []
    for ci, c in enumerate(cams):
        dn = DIST_NAMES[c.lens_model]
        m = np.full(4 + len(dn), not (c.fix_intrinsics or c.name in depth_only))
        if c.lens_model.startswith("opencv"):
            if opt.fix_k3:
                if m[8]:
                    st.intr[ci][8] = 0.0
                m[4 + 4] = False
            if opt.fix_tangential:
                m[4 + 2:4 + 4] = False
        intr_free.append(m)
        intr_names.append(list(INTR_NAMES) + list(dn))
    ext_free = [c.name != ref and not c.fix_extrinsics for c in cams]
    dm_free = [np.full(models[c.name].n_params, use_depth[c.name] and not c.fix_depth_model)
               if c.kind == "tof" else np.zeros(0, bool) for c in cams]
    dm_names = [list(models[c.name].param_names) if c.kind == "tof" else [] for c in cams]
    lay = P.Layout.build(cameras=names, intr_free=intr_free, intr_names=intr_names, ext_free=ext_free,
                         dm_free=dm_free, dm_names=dm_names, n_views=V)

    # --- weights: start from the initial fits, re-estimate from the residuals -------------------------
    sig0 = {c: 0.2 for c in names}
    for cam in models:
        plane_rms = [s.plane.rms_mm for s in samples[cam].values() if s.plane is not None and s.n]
        sig0[f"{cam}.depth"] = float(np.median(plane_rms)) if plane_rms else 5.0
    for k, wv in weights.items():
        sig0[k] = 1.0 / wv
    sig = {k: np.full(V, v) for k, v in sig0.items()}  # per view
    if opt.per_view_weights:
        # a view whose cameras disagree at the start (unsynchronized shots: kinect2-alberttjc
        # 0003 and 0078, 2-4 px off) starts down-weighted in every camera: at equal weights its
        # residuals dominated the first pass and pulled the solve into a curved valley of the
        # poorly determined principal points (--no-depth: no convergence after 100 iterations;
        # 15 iterations without those views). Later passes estimate each view's sigma anyway.
        f_v = start_disagreement(st, data, [c.image_size for c in cams], [c.lens_model for c in cams])
        for k in names:
            if k not in weights:
                sig[k] = sig[k] * f_v
    pooled = dict(sig0)
    live = [key for key, _, _ in data.blocks()]
    estimated = [k for k in sig0 if k not in weights]
    passes: list[dict[str, Any]] = []
    anchor = {k: v for k, v in noise_alone.items() if opt.noise_cap > 0 and k in estimated and v > 0}
    resid_sigmas: dict[str, float] = {}
    n_outliers = {c: 0 for c in models}
    rejected_pts: dict[str, dict[str, int]] = {c: {} for c in names}
    info_lm = None
    for pass_no in range(5):
        w = {k: 1.0 / sig[k] for k in sig}
        # a pass before the last only estimates the weights (iteratively reweighted): it need
        # not converge (the last solve below must), and a relative cost decrease of PASS_FTOL is
        # converged enough for the residual sigmas (re-estimated to 2 %) and the outlier test;
        # the final solve runs to the full tolerance from there
        st, info_lm = P.solve_lm(st, data, lay, w, max_iterations=opt.max_iterations, ftol=PASS_FTOL)
        if not info_lm.converged and not (opt.per_view_weights and estimated):
            raise SolveError(f"{'stereo' if len(names) == 2 else 'rig'} solve did not converge: {info_lm.message} "
                             f"(last cost {info_lm.cost:.6g}, initial {info_lm.initial_cost:.6g})")
        r, new = _residual_sigmas(st, data, lay, w, per_view=opt.per_view_weights)
        passes.append({"sigmas": dict(pooled), "cost": info_lm.cost, "iterations": info_lm.iterations,
                       "converged": bool(info_lm.converged)})
        if pass_no == 0 and opt.outlier_sigma > 0:
            r, new = _reject_outliers(st, data, lay, w, r, new, opt, used, rejected_pts, n_outliers)
        change = 0.0
        for k in estimated:
            if k in new:
                resid_sigmas[k] = new[k][0]
                nk = new[k]
                if k in anchor and nk[0] > opt.noise_cap * anchor[k]:
                    # a camera's pooled pixel noise may grow to noise_cap x its noise alone (its
                    # single calibration), no further: a misfit model (a wrong depth kind)
                    # otherwise inflates the pixel sigmas, which lowers the pixel weights, which
                    # lets the depth bend the solve further (--depth-kind radial on
                    # kinect2-alberttjc: colour fx ran to 1507, alone 1053). Not the detector
                    # noise itself: the joint residuals also hold what the cameras legitimately
                    # disagree on (kinect2: colour/IR timing jitter, 4x the IR noise alone)
                    f = opt.noise_cap * anchor[k] / nk[0]
                    nk = (nk[0] * f, nk[1] * f)
                change = max(change, float(np.max(np.abs(nk[1] / sig[k] - 1.0))))
                pooled[k], sig[k] = nk
        if change < 0.02 and pass_no > 0:
            break
    for cam, per in rejected_pts.items():
        if per:
            label = by_name[cam].tag
            warnings.append(f"rejected {sum(per.values())} {label} corner observations "
                            f"as outliers (> {opt.outlier_sigma:g} sigma) in {len(per)} view"
                            f"{'s' if len(per) > 1 else ''} ({', '.join(f'{v}: {n}' for v, n in per.items())})")
    w = {k: 1.0 / sig[k] for k in sig}
    st, info_lm = P.solve_lm(st, data, lay, w, max_iterations=opt.max_iterations)
    if not info_lm.converged:
        raise SolveError(f"{'stereo' if len(names) == 2 else 'rig'} solve did not converge: {info_lm.message} "
                         f"(last cost {info_lm.cost:.6g})")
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

    std: dict[str, dict[str, Any]] = {}
    ext_std: dict[str, dict[str, np.ndarray]] = {}
    for ci, c in enumerate(names):
        s = pick_std(lay.intr_cols[ci])
        std[c] = {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3]),
                  "dist": [float(x) for x in s[4:]]}
        ec = lay.ext_cols[ci][:3]
        cov_w = cov_scaled[np.ix_(ec, ec)] if np.all(ec >= 0) else np.zeros((3, 3))
        Jlog = _rvec_tangent_jacobian(st.R_ref_cam[ci])
        ext_std[c] = {"rvec": np.sqrt(np.maximum(np.diag(Jlog @ cov_w @ Jlog.T), 0.0)),
                      "rotation_rad": pick_std(lay.ext_cols[ci][:3]), "t_mm": pick_std(lay.ext_cols[ci][3:])}

    # --- residuals per view and block ------------------------------------------------------------------
    offs = data.offsets()
    residuals: dict[str, dict[str, np.ndarray]] = {k: {} for k in sig0}
    observed: dict[str, dict[str, np.ndarray]] = {k: {} for k in sig0}
    depth_pixels: dict[str, dict[str, np.ndarray]] = {c: {} for c in models}
    for (key, kind, ci), n in zip(data.blocks(), data.n_rows):
        o = data.block_obs(kind, ci)
        a = offs[key]
        if kind == "reproj":
            res = -(r[a:a + n].reshape(-1, 2) / pw_final[key][:, None])
            val = o.uv
        else:
            res = -(r[a:a + n] / pw_final[key])
            val = o.corrected(st.dm[ci]) if len(o.meas) else np.zeros(0)
        for i, vname in enumerate(view_names):
            sel = o.vi == i
            if np.any(sel):
                residuals[key][vname] = res[sel]
                observed[key][vname] = val[sel]
                if kind != "reproj":
                    depth_pixels[names[ci]][vname] = o.pix[sel]

    depth_fits: dict[str, DepthFit] = {}
    for cam in models:
        ci = names.index(cam)
        o = data.depth[ci]
        valid_range = None
        if o is not None and len(o.meas):
            corrected = o.corrected(st.dm[ci])
            valid_range = (float(np.min(corrected)), float(np.max(corrected)))
            if valid_range[1] - valid_range[0] < 300.0:
                warnings.append((f"{by_name[cam].tag}: " if len(models) > 1 else "")
                                + f"depth samples span only {valid_range[0]:.0f}-{valid_range[1]:.0f} mm: the depth "
                                  f"scale is poorly determined; capture the board at more distances")
        depth_fits[cam] = DepthFit(models[cam], st.dm[ci].copy(), pick_std(lay.dm_cols[ci]), by_name[cam].depth_kind,
                                   bool(use_depth[cam]), valid_range)

    rows_of = dict(zip(live, data.n_rows))
    cam_models = {c.name: camera_from_vector(st.intr[ci], c.image_size, c.lens_model, c.name)
                  for ci, c in enumerate(cams)}
    info = {
        "iterations": info_lm.iterations, "cost": info_lm.cost, "message": info_lm.message,
        "passes": passes, "n_params": lay.n, "n_residuals": int(len(r)),
        "n_residuals_per_block": {k: int(rows_of.get(k, 0)) for k in sig0},
        "variance_factor": var_factor, "depth_outliers_dropped": n_outliers,
        "rejected_points": rejected_pts, "depth_only": sorted(depth_only), "use_depth": use_depth,
        "weights_estimated": estimated, "tree": [list(e) for e in tree],
        "noise_alone": dict(noise_alone), "noise_anchored": sorted(anchor),
        "residual_sigmas": {k: float(v) for k, v in resid_sigmas.items()},
        "shared_views": {f"{a}-{b}": n for (a, b), n in shared.items()},
        "depth_samples": {c: {k: s.counts for k, s in samples[c].items()} for c in models},
        "plane_rms_mm": {c: {k: s.plane.rms_mm for k, s in samples[c].items() if s.plane is not None}
                         for c in models},
        "time_s": time.perf_counter() - t_start,
        "fixed": {c.name: {"intrinsics": bool(c.fix_intrinsics or c.name in depth_only),
                           "extrinsics": bool(c.fix_extrinsics or c.name == ref),
                           **({"depth_model": bool(c.fix_depth_model or not use_depth[c.name])}
                              if c.kind == "tof" else {})} for c in cams}
                 | {"k3": bool(opt.fix_k3), "tangential": bool(opt.fix_tangential)},
    }
    return RigResult(
        reference=ref, cameras=cam_models, kinds={c.name: c.kind for c in cams},
        R_ref_cam={c: st.R_ref_cam[ci].copy() for ci, c in enumerate(names)},
        t_ref_cam_mm={c: st.t_ref_cam_mm[ci].copy() for ci, c in enumerate(names)},
        std=std, ext_std=ext_std, depth=depth_fits, views=view_names, R_ref_board=st.R_ref_board,
        t_ref_board_mm=st.t_ref_board_mm, residuals=residuals, observed=observed,
        sigmas={**pooled, **{k: v for k, v in resid_sigmas.items() if k in pooled}},
        weights={k: 1.0 / v for k, v in pooled.items()}, view_sigmas={k: v.copy() for k, v in sig.items()},
        covariance=cov_scaled, param_names=lay.names, info=info, warnings=warnings, excluded=excluded,
        depth_pixels=depth_pixels)


def start_disagreement(st: P.State, data: P.Data, sizes, lens_models, *, k: float = 1.0) -> np.ndarray:
    """(V,) factor >= 1 per view: its worst camera's rms reprojection error at the starting
    state (board pose from the first camera that saw it, moved with the starting extrinsics)
    over ``k`` x the median view's; 1 for views that fit as well as most."""
    from ..geometry import project_points

    V = len(st.R_ref_board)
    e = np.zeros(V)
    for ci, o in enumerate(data.reproj):
        if not len(o.vi):
            continue
        cam = camera_from_vector(st.intr[ci], sizes[ci], lens_models[ci], data.cameras[ci])
        Rc, tc = st.R_ref_cam[ci], st.t_ref_cam_mm[ci]
        for i in np.unique(o.vi):
            sel = o.vi == i
            R_cb = Rc.T @ st.R_ref_board[i]
            t_cb = Rc.T @ (st.t_ref_board_mm[i] - tc)
            X = o.X[sel] @ R_cb.T + t_cb
            if np.any(X[:, 2] <= 0):
                continue
            d = o.uv[sel] - project_points(X, cam)
            e[i] = max(e[i], float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))
    med = float(np.median(e[e > 0])) if np.any(e > 0) else 0.0
    if not med > 0:
        return np.ones(V)
    return np.maximum(1.0, e / (k * med))


def _convert_lens(cam: CameraModel, lens_model: str) -> CameraModel:
    """``cam`` with another lens model: the pinhole part kept, the distortion started at 0
    (or truncated / padded between the OpenCV models)."""
    n = LENS_MODELS[lens_model]
    if cam.lens_model.startswith("opencv") and lens_model.startswith("opencv"):
        d = (tuple(cam.dist) + (0.0,) * n)[:n]
    else:
        d = (0.0,) * n
    return cam.with_(lens_model=lens_model, dist=d)


def _reject_outliers(st, data: P.Data, lay: P.Layout, w, r, new, opt: RigOptions, used, rejected_pts,
                     n_outliers):
    """After the first pass: drop corner observations farther than ``outlier_sigma`` x their
    view's sigma and depth samples beyond ``outlier_sigma`` x the depth sigma (``data``
    changes in place); returns the residuals and sigmas without them."""
    V = len(used)
    offs = data.offsets()
    pw = P.point_weights(w, data, V)
    for ci, cam in enumerate(data.cameras):
        o = data.reproj[ci]
        if cam not in new or not len(o.vi):
            continue
        a = offs[cam]
        px = r[a:a + 2 * len(o.vi)].reshape(-1, 2) / pw[cam][:, None]
        e = np.hypot(px[:, 0], px[:, 1])
        # each view's sigma from its median point distance (Rayleigh: median = 1.1774 sigma):
        # the joint pose of a view is a compromise with the other blocks, which widens all its
        # residuals alike, so a pooled sigma would drop whole noisy views (primesense 0012: 8
        # of 48) (and never below the pooled one: a view's median of ~50 points can be 20 % low)
        med = np.array([np.median(e[o.vi == i]) if np.any(o.vi == i) else np.inf for i in range(V)])
        keep = e <= opt.outlier_sigma * (np.maximum(med, np.median(e)) / 1.1774)[o.vi]
        if keep.all():
            continue
        for i in np.unique(o.vi[~keep]):
            rejected_pts[cam][used[i].view] = int(np.sum(~keep & (o.vi == i)))
        data.reproj[ci] = o.keep(keep)
        # the residual rows go with their points (x, y per point); the sigmas are re-estimated
        r = np.concatenate([r[:a], r[a:a + 2 * len(o.vi)][np.repeat(keep, 2)], r[a + 2 * len(o.vi):]])
        offs = data.offsets()
        pw = P.point_weights(w, data, V)
    dropped = False
    for ci, cam in enumerate(data.cameras):
        o = data.depth[ci]
        key = f"{cam}.depth"
        if o is None or key not in new:
            continue
        a = offs[key]
        rd = r[a:a + len(o.vi)] / P.point_weights(w, data, V, samples=False)[key]  # x the sample's weight
        keep = np.abs(rd) <= opt.outlier_sigma * new[key][1][o.vi]
        if not keep.all():
            n_outliers[cam] += int((~keep).sum())
            data.depth[ci] = o.keep(keep)
            r = np.concatenate([r[:a], r[a:a + len(o.vi)][keep], r[a + len(o.vi):]])
            offs = data.offsets()
            pw = P.point_weights(w, data, V)
            dropped = True
    if dropped:
        r, new = _residual_sigmas(st, data, lay, w, per_view=opt.per_view_weights)
    return r, new


def _residual_sigmas(st: P.State, data: P.Data, lay: P.Layout, w: dict[str, Any], *,
                     per_view: bool = True) -> tuple[np.ndarray, dict[str, tuple[float, np.ndarray]]]:
    """Weighted residuals (m,) at ``st`` and :func:`block_sigmas` from them, with the
    leverages from the block covariance (pseudo-inverse when the normal equations are
    singular); memory O(one view's Jacobian), not O(J)."""
    V = len(st.R_ref_board)
    ne = P.normal_equations(st, data, lay, w)
    try:
        cov = P.covariance(ne)
    except np.linalg.LinAlgError:
        cov = P.Covariance.from_full(np.linalg.pinv(ne.full_matrix()), lay.n_shared, V)
    h = P.leverages(st, data, lay, w, cov)
    return ne.r, block_sigmas(ne.r, h, data, w, V, per_view=per_view)


def block_sigmas(r: np.ndarray, h: np.ndarray, data: P.Data, w: dict[str, Any], n_views: int, *,
                 per_view: bool = True, prior_dof: float = 30.0) -> dict[str, tuple[float, np.ndarray]]:
    """Noise sigma per block from the residuals, corrected by the leverages (hat diagonal).

    r : (m,) weighted residuals, h : (m,) their leverages (evaluate's row order). Depth
    samples with their own weights (a confidence map) count as residual x weight: the sigma
    is that of a sample of weight 1.
    Returns {block key: (pooled sigma, (V,) per-view sigma)}. A view's sigma is shrunk
    towards the pooled one with the weight of ``prior_dof`` degrees of freedom (a view with
    few points keeps about the pooled value); ``per_view=False`` gives every view the pooled.
    """
    pw = P.point_weights(w, data, n_views, samples=False)
    offs = data.offsets()
    out: dict[str, tuple[float, np.ndarray]] = {}
    for (key, kind, ci), n in zip(data.blocks(), data.n_rows):
        if n < 4:
            continue
        a, b = offs[key], offs[key] + n
        per = 2 if kind == "reproj" else 1
        vi = data.block_obs(kind, ci).vi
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


def leverages_dense(J, Ainv: np.ndarray, *, chunk_rows: int = 4096) -> np.ndarray:
    """Hat diagonal h_i = J_i A^-1 J_i^T of a sparse (m, n) J, in row chunks.

    The reference for :func:`_rig_problem.leverages`, which the solve uses: that one never
    forms J (it works view by view from the block covariance)."""
    J = J.tocsr()
    h = np.empty(J.shape[0])
    for a in range(0, J.shape[0], chunk_rows):
        Jc = J[a:a + chunk_rows]
        h[a:a + chunk_rows] = np.asarray(Jc.multiply(Jc @ Ainv).sum(axis=1)).ravel()
    return h
