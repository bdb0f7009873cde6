"""Single-camera calibration: Zhang initialization, then our own Levenberg-Marquardt.

The model is OpenCV's pinhole camera with ``opencv5`` (k1 k2 p1 p2 k3) or ``opencv8``
(rational, + k4 k5 k6) distortion, or cv2.fisheye's equidistant ``fisheye`` (k1 k2 k3 k4,
for wide lenses: 120 degrees and more); every model projects through the one kernel,
tofcal.projection. Poses are ``R_cam_board, t_cam_board`` (board points to camera frame,
mm). Conventions: docs/conventions.md. Standard errors are
``sigma^2 (J^T J)^-1`` with ``sigma^2 = SSR / (2N - n_params)`` (what MATLAB reports; MATLAB
and Bouguet's toolbox quote about 3x these as "uncertainty").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..camera import DIST_NAMES, LENS_MODELS, CameraModel
from ..errors import InputError, SolveError
from ..report.stats import error_stats, per_view_entry
from ..projection import project_board
from .lm import block_covariance, solve_block_lm

MIN_POINTS_PER_VIEW = 6
#: relative standard error of a focal length above which a warning is raised
F_REL_STD_WARN = 0.01
#: standard error of the principal point, relative to the image size, above which a warning
C_REL_STD_WARN = 0.01
#: all views closer than this to fronto-parallel: focal length is unobservable
FRONTO_PARALLEL_DEG = 10.0
#: all board planes parallel within this: degenerate (Zhang needs differently tilted planes)
PARALLEL_DEG = 1.0
#: a view is never rejected for its RMS below this (noise-free synthetic data)
VIEW_RMS_FLOOR_PX = 0.05


@dataclass
class SingleResult:
    """A single-camera calibration.

    Lists are aligned with ``view_names`` (every input view, used or not).
    camera : the calibrated CameraModel.
    std : standard errors {fx, fy, cx, cy, dist: [...]} (0 for fixed parameters).
    rvecs, tvecs : per view (3,) pose R_cam_board (Rodrigues) / t_cam_board (mm); for an
        excluded view, a PnP pose with the final camera (None when it has < 4 points).
    residuals : per view (N_i, 2) observed - projected, px (all points, rejected too).
    inliers : per view (N_i,) bool, the points used in the final solve.
    used : per view bool.
    per_view : per-view rows (tofcal.report.stats.per_view_entry), residuals over inliers.
    rms_px, mean_px : over every inlier of the used views (OpenCV RMS, MATLAB mean).
    sigma_px : the per-axis noise estimate sqrt(SSR / (2N - n_params)).
    excluded : {view: reason} for every view not used.
    rejected_points : {view: count} corner observations rejected as outliers.
    covariance : (n_free, n_free) sigma^2 (J^T J)^-1 over ``param_names``.
    """

    camera: CameraModel
    std: dict[str, Any]
    view_names: list[str]
    rvecs: list[np.ndarray | None]
    tvecs: list[np.ndarray | None]
    residuals: list[np.ndarray]
    inliers: list[np.ndarray]
    used: list[bool]
    per_view: list[dict[str, Any]]
    rms_px: float
    mean_px: float
    sigma_px: float
    n_points: int
    n_params: int
    excluded: dict[str, str]
    rejected_points: dict[str, int]
    warnings: list[str]
    n_iterations: int
    cost: float
    covariance: np.ndarray
    param_names: list[str]
    condition: float
    options: dict[str, Any] = field(default_factory=dict)
    solve_time_s: float = 0.0
    pose_std: list[np.ndarray | None] = field(default_factory=list)

    def R_cam_board(self, i: int) -> np.ndarray | None:
        from ..geometry import R_from_rvec

        return None if self.rvecs[i] is None else R_from_rvec(self.rvecs[i])


# --- intrinsics parameterization --------------------------------------------------------

class _Intrinsics:
    """Map between the free intrinsic parameters and (fx, fy, cx, cy, dist).

    fix_k3 holds the highest-order radial terms: k3 of ``opencv5`` / ``opencv8``, and both
    k3 and k4 of ``fisheye`` (leaving theta (1 + k1 theta^2 + k2 theta^4)). fix_tangential
    holds p1, p2; ``fisheye`` has no tangential terms, so it changes nothing there.
    """

    def __init__(self, camera: CameraModel, *, fix_k3: bool, fix_tangential: bool,
                 fix_aspect: bool, fix_principal_point: bool, aspect: float):
        self.lens_model = camera.lens_model
        self.nd = LENS_MODELS[camera.lens_model]
        self.fix_aspect = fix_aspect
        self.aspect = float(aspect)
        names = DIST_NAMES[camera.lens_model]
        full = ["fx", "fy", "cx", "cy", *names]
        free = np.ones(len(full), bool)
        if fix_aspect:
            free[1] = False
        if fix_principal_point:
            free[2:4] = False
        held = []
        if fix_tangential:
            held += ["p1", "p2"]
        if fix_k3:
            held += ["k3", "k4"] if camera.lens_model == "fisheye" else ["k3"]
        for n in held:
            if n in names:
                free[4 + names.index(n)] = False
        self.full_names = full
        self.free = free

    def vector(self, camera: CameraModel) -> np.ndarray:
        return np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist], float)

    def split(self, x: np.ndarray):
        fy = self.aspect * x[0] if self.fix_aspect else x[1]
        return x[0], fy, x[2], x[3], x[4:]

    def kernel_vector(self, x: np.ndarray) -> np.ndarray:
        """(4 + nd,) intrinsics ``[fx, fy, cx, cy, dist]`` for the projection kernel."""
        fx, fy, cx, cy, d = self.split(x)
        return np.concatenate([[fx, fy, cx, cy], d])

    def jacobian(self, J_intr: np.ndarray) -> np.ndarray:
        """(m, 4 + nd) d(px)/d(fx, fy, cx, cy, dist) -> d(px)/d(x) with the aspect tie."""
        if not self.fix_aspect:
            return J_intr
        J = J_intr.copy()
        J[:, 0] += self.aspect * J_intr[:, 1]
        J[:, 1] = 0.0
        return J

    def camera(self, x: np.ndarray, image_size, lens_model: str, name: str = "") -> CameraModel:
        fx, fy, cx, cy, d = self.split(x)
        return CameraModel(image_size=tuple(image_size), fx=fx, fy=fy, cx=cx, cy=cy,
                           dist=tuple(d), lens_model=lens_model, name=name)

    @property
    def names(self) -> list[str]:
        names = [n for n, f in zip(self.full_names, self.free) if f]
        return ["f" if (n == "fx" and self.fix_aspect) else n for n in names]


# --- Zhang initialization -----------------------------------------------------------------

def _homographies(obj: Sequence[np.ndarray], img: Sequence[np.ndarray]) -> list[np.ndarray]:
    import cv2

    Hs = []
    for P, p in zip(obj, img):
        H, _ = cv2.findHomography(P[:, :2].astype(np.float64), p.astype(np.float64), 0)
        if H is None or not np.all(np.isfinite(H)):
            raise SolveError("could not compute a homography for a view (collinear points?)")
        Hs.append(H / np.linalg.norm(H[:, :2]))
    return Hs


def _v(H: np.ndarray, i: int, j: int) -> np.ndarray:
    a, b = H[:, i], H[:, j]
    return np.array([a[0] * b[0], a[0] * b[1] + a[1] * b[0], a[1] * b[1],
                     a[2] * b[0] + a[0] * b[2], a[2] * b[1] + a[1] * b[2], a[2] * b[2]])


def zhang_intrinsics(homographies: Sequence[np.ndarray], image_size: tuple[int, int]
                     ) -> tuple[np.ndarray, str]:
    """Closed-form K (3, 3) from plane homographies (Zhang 2000), zero skew.

    homographies : board (x, y, mm) -> image px, one per view. With >= 2 views the image
    of the absolute conic is solved (zero skew imposed as an extra equation); when that
    fails (too few or degenerate views) the principal point is put at the image centre
    and a common f solved from the orthogonality constraints. Returns (K, method).
    """
    w, h = image_size
    s = 2.0 / (w + h)
    T = np.array([[s, 0, -s * (w - 1) / 2], [0, s, -s * (h - 1) / 2], [0, 0, 1.0]])
    Hn = [T @ H for H in homographies]
    Hn = [H / np.linalg.norm(H[:, :2]) for H in Hn]
    if len(Hn) >= 2:
        rows = []
        for H in Hn:
            rows.append(_v(H, 0, 1))
            rows.append(_v(H, 0, 0) - _v(H, 1, 1))
        rows.append(np.array([0, 1.0, 0, 0, 0, 0]) * np.sqrt(len(Hn)))
        _, sv, Vt = np.linalg.svd(np.array(rows))
        b = Vt[-1]
        B11, B12, B22, B13, B23, B33 = b
        den = B11 * B22 - B12 ** 2
        ok = den != 0 and B11 != 0
        if ok:
            v0 = (B12 * B13 - B11 * B23) / den
            lam = B33 - (B13 ** 2 + v0 * (B12 * B13 - B11 * B23)) / B11
            a2, b2 = lam / B11, lam * B11 / den
            ok = a2 > 0 and b2 > 0
        if ok:
            alpha, beta = np.sqrt(a2), np.sqrt(b2)
            u0 = -B13 * alpha ** 2 / lam
            Kn = np.array([[alpha, 0, u0], [0, beta, v0], [0, 0, 1.0]])
            K = np.linalg.inv(T) @ Kn
            fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
            sane = (0.2 < fy / fx < 5 and -0.25 * w < cx < 1.25 * w and -0.25 * h < cy < 1.25 * h
                    and fx > 0.05 * w)
            if sane:
                return K, "zhang"
    # Fallback: principal point at the centre, fx = fy = f.
    a_rows, b_rows = [], []
    for H in Hn:
        h1, h2 = H[:, 0], H[:, 1]
        a_rows += [h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2]
        b_rows += [-h1[2] * h2[2], -(h1[2] ** 2 - h2[2] ** 2)]
    a_, b_ = np.array(a_rows), np.array(b_rows)
    u = float(a_ @ b_ / (a_ @ a_)) if a_ @ a_ > 0 else -1.0  # u = 1 / f_normalized^2
    fn = 1.0 / np.sqrt(u) if u > 0 else None
    f = fn / s if fn is not None and 0.05 * w < fn / s < 50 * w else float(w)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    return K, "centre+f" if fn is not None else "guess"


def fisheye_zhang_intrinsics(obj: Sequence[np.ndarray], img: Sequence[np.ndarray],
                             image_size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """Closed-form K (3, 3) for a fisheye lens: Zhang's method on equidistant-undistorted points.

    A wide lens bends the board's image too much for a plane homography of the raw pixels
    (Zhang on them can fail outright). The equidistant lens (fisheye with k = 0) with the
    principal point at the image centre is tried for focal lengths from 0.1 to 2 image
    widths (a log scan, then a finer one around the best): each undistorts the corners, fits
    one homography per view and scores the pixel residual of those homographies seen through
    it; a focal length that puts a corner beyond 90 degrees is out. Zhang's closed form on
    the best one's homographies then gives K (method ``"zhang"``), or, failing that, that
    focal length with the principal point at the image centre (``"centre+f"``).
    """
    import cv2

    from ..geometry import project_points, undistort_pixels

    w, h = image_size

    def fit(f: float):
        cam = CameraModel(image_size, f, f, (w - 1) / 2, (h - 1) / 2, (0.0,) * 4, "fisheye")
        Hs, cost = [], 0.0
        for P, p in zip(obj, img):
            xy = undistort_pixels(p, cam)
            if not np.all(np.isfinite(xy)):
                return np.inf, []
            H, _ = cv2.findHomography(P[:, :2].astype(np.float64), xy, 0)
            if H is None or not np.all(np.isfinite(H)):
                return np.inf, []
            q = np.column_stack([P[:, :2], np.ones(len(P))]) @ H.T
            if not (np.all(q[:, 2] > 0) or np.all(q[:, 2] < 0)):  # the plane through the camera
                return np.inf, []
            cost += float(np.sum((project_points(q, cam) - p) ** 2))
            Hs.append(cam.K @ H)
        return cost, Hs

    scan = np.geomspace(0.1 * w, 2.0 * w, 15)
    costs = [fit(f)[0] for f in scan]
    k = int(np.argmin(costs))
    if not np.isfinite(costs[k]):
        return zhang_intrinsics(_homographies(obj, img), image_size)
    fine = np.geomspace(scan[max(k - 1, 0)], scan[min(k + 1, len(scan) - 1)], 11)
    fits = [fit(f) for f in fine]
    j = int(np.argmin([c for c, _ in fits]))
    f, Hs = fine[j], fits[j][1]
    K, how = zhang_intrinsics(Hs, image_size)
    if how == "zhang":
        return K, how
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]]), "centre+f"


def _pnp(P: np.ndarray, p: np.ndarray, camera: CameraModel):
    import cv2

    from ..geometry import pnp_inputs

    P, p, K, dist = pnp_inputs(P, p, camera)
    if len(P) < 4:
        raise SolveError("solvePnP failed for a view (fewer than 4 corners inside the "
                         "fisheye model's 90 degrees)")
    ok, rvec, tvec = cv2.solvePnP(P, p, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise SolveError("solvePnP failed for a view")
    rvec, tvec = rvec.ravel(), tvec.ravel()
    if tvec[2] < 0:  # planar ambiguity put the board behind the camera: flip
        ok, rvec, tvec = cv2.solvePnP(P, p, K, dist, flags=cv2.SOLVEPNP_IPPE)
        rvec, tvec = rvec.ravel(), tvec.ravel()
    return rvec, tvec


# --- residuals ----------------------------------------------------------------------------

def _project_views(obj: list[np.ndarray], poses: list[np.ndarray], x: np.ndarray,
                   intr: _Intrinsics, *, jac: bool = True):
    """Project every view's board points in one kernel call.

    Returns per view (px (N_i, 2), d px / d pose (2 N_i, 6), d px / d x (2 N_i, len(x))),
    rows x0, y0, x1, y1, ... (the Jacobians None when ``jac`` is False).
    """
    sizes = [len(P) for P in obj]
    view = np.repeat(np.arange(len(obj)), sizes)
    pose = np.asarray(poses, float).reshape(-1, 6)
    uv, J_pose, J_intr = project_board(np.concatenate(obj), pose[:, :3], pose[:, 3:],
                                       intr.kernel_vector(x), view=view, jac=jac,
                                       lens_model=intr.lens_model)
    ends = np.cumsum(sizes)[:-1]
    if not jac:
        return [(px, None, None) for px in np.split(uv, ends)]
    J_pose = np.split(J_pose.reshape(-1, 6), 2 * ends)
    J_intr = np.split(intr.jacobian(J_intr.reshape(-1, J_intr.shape[2])), 2 * ends)
    return list(zip(np.split(uv, ends), J_pose, J_intr))


def _make_fun(obj: list[np.ndarray], img: list[np.ndarray], intr: _Intrinsics):
    def fun(xg: np.ndarray, xl: list[np.ndarray]):
        return [((px - p).ravel(), J_intr, J_pose)
                for p, (px, J_pose, J_intr) in zip(img, _project_views(obj, xl, xg, intr))]
    return fun


def _robust_sigma(residuals: list[np.ndarray]) -> float:
    """Per-axis noise from the median squared point error (chi^2 with 2 dof: median 2 ln 2)."""
    e2 = np.concatenate([np.sum(r * r, axis=1) for r in residuals]) if residuals else np.zeros(0)
    if len(e2) == 0:
        return float("nan")
    return float(np.sqrt(np.median(e2) / (2.0 * np.log(2.0))))


def _check_inputs(object_points, image_points, image_size, view_names):
    if len(object_points) != len(image_points):
        raise InputError(f"{len(object_points)} object point sets but {len(image_points)} image point sets")
    n = len(object_points)
    names = [f"{i:04d}" for i in range(n)] if view_names is None else [str(v) for v in view_names]
    if len(names) != n:
        raise InputError(f"{len(names)} view names for {n} views")
    obj, img = [], []
    for name, P, p in zip(names, object_points, image_points):
        P = np.asarray(P, float)
        p = np.asarray(p, float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise InputError(f"view {name}: object points must have shape (N, 3), got {P.shape}")
        if p.ndim != 2 or p.shape[1] != 2 or len(p) != len(P):
            raise InputError(f"view {name}: image points must have shape ({len(P)}, 2), got {p.shape}")
        good = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(p), axis=1)
        obj.append(P[good])
        img.append(p[good])
    w, h = (int(v) for v in image_size)
    if w <= 0 or h <= 0:
        raise InputError(f"image size must be positive (width, height), got {image_size}")
    return obj, img, names, (w, h)


def calibrate_single(object_points: Sequence[np.ndarray], image_points: Sequence[np.ndarray],
                     image_size: tuple[int, int], *, view_names: Sequence[str] | None = None,
                     lens_model: str = "opencv5", fix_k3: bool = False,
                     fix_tangential: bool = False, fix_aspect: bool = False,
                     fix_principal_point: bool = False, init: CameraModel | None = None,
                     robust: str | None = None, robust_scale_px: float | None = None,
                     reject_outliers: bool = True, outlier_k: float = 5.0,
                     view_rms_factor: float = 3.0, exclude: Sequence[str] = (),
                     min_views: int = 3, max_iterations: int = 100,
                     max_rounds: int = 6, name: str = "") -> SingleResult:
    """Calibrate one camera from board observations.

    object_points : per view (N_i, 3) float, mm, board frame (planar z = 0 unless ``init``).
    image_points : per view (N_i, 2) float, px (OpenCV centre convention); rows with NaN
        are ignored.
    image_size : (width, height) px.
    view_names : per view name (default 0000, 0001, ...); ``exclude`` names views to drop.
    lens_model : ``opencv5`` | ``opencv8`` | ``fisheye``; fix_k3 / fix_tangential / fix_aspect /
        fix_principal_point hold those parameters at their initial values (0 for
        distortion; fy/fx of ``init``, else fx = fy; the initial principal point). For
        ``fisheye`` fix_k3 holds k3 and k4, and fix_tangential does nothing (no p1, p2).
        Distortion starts at 0 after Zhang's closed form; for ``fisheye`` that is the
        equidistant lens, already close to a wide one, and Zhang runs on the corners that
        lens undistorts (:func:`fisheye_zhang_intrinsics`).
    init : a CameraModel to start from instead of Zhang's closed form (its distortion is
        used when its lens model is of the same family, OpenCV or fisheye, else zeros).
    robust : None | ``huber`` | ``soft_l1`` loss on the point error, scale
        ``robust_scale_px`` (default 3x the noise estimated from a first plain solve).
    reject_outliers : iteratively drop corner observations farther than ``outlier_k``
        sigma and whole views whose RMS exceeds ``view_rms_factor`` x the median view RMS;
        everything dropped is reported in the result (``excluded``, ``rejected_points``).
    Raises SolveError when fewer than ``min_views`` usable views remain, for degenerate
    geometry (all board planes parallel), or when LM does not converge (with its last cost).
    """
    t0 = time.perf_counter()
    if lens_model not in LENS_MODELS:
        raise InputError(f"unknown lens model {lens_model!r}; known: {', '.join(LENS_MODELS)}")
    if robust not in (None, "huber", "soft_l1"):
        raise InputError(f"unknown robust loss {robust!r}; known: huber, soft_l1")
    obj, img, names, size = _check_inputs(object_points, image_points, image_size, view_names)
    unknown = [v for v in exclude if v not in names]
    if unknown:
        raise InputError(f"--exclude names unknown views: {', '.join(unknown)}")
    excluded: dict[str, str] = {}
    for v in exclude:
        excluded[v] = "excluded by hand"
    for i, v in enumerate(names):
        if v not in excluded and len(obj[i]) < MIN_POINTS_PER_VIEW:
            excluded[v] = ("board not detected" if len(obj[i]) == 0
                           else f"only {len(obj[i])} points (need {MIN_POINTS_PER_VIEW})")
    active = [i for i, v in enumerate(names) if v not in excluded]
    _require_views(active, names, min_views)
    warnings: list[str] = []

    # --- initialization
    if init is None:
        for i in active:
            if np.any(np.abs(obj[i][:, 2]) > 1e-9):
                raise InputError(f"view {names[i]}: object points are not on the z = 0 plane; "
                                 f"pass init= for non-planar targets")
        if lens_model == "fisheye":
            K, how = fisheye_zhang_intrinsics([obj[i] for i in active], [img[i] for i in active],
                                              size)
        else:
            K, how = zhang_intrinsics(_homographies([obj[i] for i in active],
                                                    [img[i] for i in active]), size)
        if how != "zhang":
            warnings.append(f"Zhang's closed form failed; initialized with the principal point "
                            f"at the image centre ({how})")
        cam0 = CameraModel.from_K(K, (0.0,) * LENS_MODELS[lens_model], size, lens_model, name)
    else:
        same_family = (init.lens_model == "fisheye") == (lens_model == "fisheye")
        d0 = tuple(init.dist) if same_family else ()
        d = d0 + (0.0,) * max(0, LENS_MODELS[lens_model] - len(d0))
        cam0 = CameraModel(size, init.fx, init.fy, init.cx, init.cy,
                           d[: LENS_MODELS[lens_model]], lens_model, name)
    aspect = init.fy / init.fx if init is not None else 1.0
    if fix_aspect:
        cam0 = cam0.with_(fy=aspect * cam0.fx)
    intr = _Intrinsics(cam0, fix_k3=fix_k3, fix_tangential=fix_tangential,
                       fix_aspect=fix_aspect, fix_principal_point=fix_principal_point,
                       aspect=aspect)
    poses = {i: np.concatenate(_pnp(obj[i], img[i], cam0)) for i in active}
    if not (fix_aspect and fix_principal_point):
        _check_parallel([poses[i][:3] for i in active])
    xg = intr.vector(cam0)
    inl = {i: np.ones(len(obj[i]), bool) for i in active}
    rejected: dict[str, int] = {}
    loss, f_scale = "linear", 1.0
    n_iter_total = 0
    lm = None

    def run(xg, active):
        fun = _make_fun([obj[i][inl[i]] for i in active], [img[i][inl[i]] for i in active], intr)
        res = solve_block_lm(fun, xg, [poses[i] for i in active], free_global=intr.free,
                             loss=loss, f_scale=f_scale, residual_group=2,
                             max_iterations=max_iterations)
        if not res.converged:
            raise SolveError(f"calibration did not converge after {res.n_iterations} iterations "
                             f"(last cost {res.cost:.6g}): the views may not determine every "
                             "parameter (near-parallel boards, few corners); tilt the board more "
                             "or hold parameters (--fix-k3, --fix-tangential, --fix-aspect)")
        for i, x in zip(active, res.x_locals):
            poses[i] = x
        return res

    def all_residuals(xg, active):
        proj = _project_views([obj[i] for i in active], [poses[i] for i in active], xg, intr,
                              jac=False)
        return {i: img[i] - px for i, (px, _, _) in zip(active, proj)}

    lm = run(xg, active)
    xg = lm.x_global
    n_iter_total += lm.n_iterations
    if robust:
        res0 = all_residuals(xg, active)
        loss = robust
        f_scale = robust_scale_px or 3.0 * max(_robust_sigma(list(res0.values())), 1e-6)
        lm = run(xg, active)
        xg = lm.x_global
        n_iter_total += lm.n_iterations

    for _ in range(max_rounds if reject_outliers else 0):
        res = all_residuals(xg, active)
        changed = False
        before = (list(active), {i: m.copy() for i, m in inl.items()}, dict(excluded))
        # whole views first: the worst view if its robust RMS (from the median point error,
        # so that a few bad corners do not condemn a view) is far above the median view's
        vrms = {i: np.sqrt(2.0) * _robust_sigma([res[i]]) for i in active}
        med = float(np.median(list(vrms.values())))
        worst = max(active, key=lambda i: vrms[i])
        if (len(active) > min_views and vrms[worst] > view_rms_factor * med
                and vrms[worst] > VIEW_RMS_FLOOR_PX):
            excluded[names[worst]] = (f"view RMS {vrms[worst]:.3f} px (robust) > "
                                      f"{view_rms_factor:g} x median {med:.3f} px")
            active = [j for j in active if j != worst]
            changed = True
        # then corner observations beyond outlier_k sigma, and views that are mostly outliers
        sigma = _robust_sigma([res[i] for i in active])
        thr = outlier_k * max(sigma, 1e-9)
        for i in list(active):
            new = np.hypot(res[i][:, 0], res[i][:, 1]) <= thr
            if not np.array_equal(new, inl[i]):
                inl[i] = new
                changed = True
            if new.sum() < max(MIN_POINTS_PER_VIEW, 0.5 * len(obj[i])):
                excluded[names[i]] = (f"{int((~new).sum())} of {len(obj[i])} points are "
                                      f"outliers (> {outlier_k:g} sigma = {thr:.3f} px)")
                active = [j for j in active if j != i]
        _require_views(active, names, min_views, "usable views")
        if not changed:
            break
        try:
            lm_new = run(xg, active)
        except SolveError as e:
            # the data without these points or views no longer determine the model: keep the
            # solve before this round (it converged) and say so
            what = sorted(set(excluded) - set(before[2]))
            n_pts = sum(int((before[1][i] & ~inl[i]).sum()) for i in inl if i in before[0])
            active, inl, excluded = before
            warnings.append(f"outlier rejection stopped: without {n_pts} more corner(s)"
                            + (f" and view(s) {', '.join(what)}" if what else "")
                            + f" the solve does not converge ({str(e).split(':')[0]}); kept the "
                            "solution with them")
            break
        lm = lm_new
        xg = lm.x_global
        n_iter_total += lm.n_iterations
    for i in active:
        if (~inl[i]).any():
            rejected[names[i]] = int((~inl[i]).sum())

    # --- final statistics
    camera = intr.camera(xg, size, lens_model, name)
    blocks = lm.blocks
    cov = block_covariance(blocks, free_global=intr.free)
    r_all = np.concatenate([b[0] for b in blocks])
    n_obs = len(r_all)
    n_params = int(intr.free.sum()) + 6 * len(active)
    dof = n_obs - n_params
    if dof <= 0:
        raise SolveError(f"{n_obs} residuals for {n_params} parameters: too few points")
    sigma2 = float(r_all @ r_all) / dof
    cov_g = sigma2 * cov.global_cov
    std_free = np.sqrt(np.maximum(np.diag(cov_g), 0.0))
    std_full = np.zeros(len(intr.full_names))
    std_full[intr.free] = std_free
    if fix_aspect:
        std_full[1] = intr.aspect * std_full[0]
    std = {"fx": float(std_full[0]), "fy": float(std_full[1]), "cx": float(std_full[2]),
           "cy": float(std_full[3]), "dist": [float(s) for s in std_full[4:]]}
    pose_std_active = {i: np.sqrt(np.maximum(np.diag(sigma2 * c), 0.0))
                       for i, c in zip(active, cov.local_covs)}

    # per view: residuals for every view (PnP with the final camera for excluded views)
    rvecs, tvecs, residuals, inliers, used, per_view, pose_std = [], [], [], [], [], [], []
    final_res = all_residuals(xg, active)
    for i, v in enumerate(names):
        if i in final_res:
            rvecs.append(poses[i][:3].copy())
            tvecs.append(poses[i][3:].copy())
            residuals.append(final_res[i])
            inliers.append(inl[i])
            used.append(True)
            pose_std.append(pose_std_active[i])
            per_view.append(per_view_entry(v, final_res[i][inl[i]], n_rejected=int((~inl[i]).sum())))
        else:
            used.append(False)
            pose_std.append(None)
            if len(obj[i]) >= 4:
                rv, tv = _pnp(obj[i], img[i], camera)
                px = camera.project((obj[i] @ _R(rv).T) + tv)
                r = img[i] - px
            else:
                rv = tv = None
                r = np.zeros((0, 2)) if len(obj[i]) == 0 else np.full((len(obj[i]), 2), np.nan)
            rvecs.append(rv)
            tvecs.append(tv)
            residuals.append(r)
            inliers.append(np.zeros(len(obj[i]), bool))
            per_view.append(per_view_entry(v, r[np.all(np.isfinite(r), axis=1)], excluded=True,
                                           reason=excluded[v]))
    e_all = np.concatenate([final_res[i][inl[i]] for i in active])
    stats = error_stats(e_all)

    # --- warnings: poorly determined parameters, degenerate geometry, rejections
    normals = np.array([_R(poses[i][:3])[:, 2] for i in active])
    tilt = np.degrees(np.arccos(np.clip(np.abs(normals[:, 2]), 0.0, 1.0)))
    if not (fix_aspect and fix_principal_point):
        _check_parallel([poses[i][:3] for i in active])
    if tilt.max() < FRONTO_PARALLEL_DEG:
        warnings.append(f"all views are within {FRONTO_PARALLEL_DEG:g} deg of fronto-parallel "
                        f"(max tilt {tilt.max():.1f} deg): the focal length is poorly observable")
    for k in ("fx", "fy"):
        rel = std[k] / getattr(camera, k)
        if rel > F_REL_STD_WARN:
            warnings.append(f"{k} is poorly determined: standard error {std[k]:.3g} px "
                            f"({100 * rel:.2g} % of {getattr(camera, k):.1f})")
    for k, extent in (("cx", size[0]), ("cy", size[1])):
        if std[k] > C_REL_STD_WARN * extent:
            warnings.append(f"{k} is poorly determined: standard error {std[k]:.3g} px "
                            f"({100 * std[k] / extent:.2g} % of the image {'width' if k == 'cx' else 'height'})")
    if cov.singular or cov.condition > 1e12:
        warnings.append(f"J^T J is near singular (condition {cov.condition:.2g}): some parameter "
                        f"combination is not determined by these views")
    if rejected:
        warnings.append(f"rejected {sum(rejected.values())} corner observations as outliers in "
                        f"{len(rejected)} view{'s' if len(rejected) > 1 else ''} ({', '.join(f'{v}: {n}' for v, n in rejected.items())})")
    auto_excl = {v: r for v, r in excluded.items() if r != "excluded by hand"}
    for v, r in auto_excl.items():
        warnings.append(f"view {v} not used: {r}")

    options = {"lens_model": lens_model, "fix_k3": fix_k3, "fix_tangential": fix_tangential,
               "fix_aspect": fix_aspect, "fix_principal_point": fix_principal_point,
               "robust": robust, "robust_scale_px": f_scale if robust else None,
               "reject_outliers": reject_outliers, "outlier_k": outlier_k,
               "view_rms_factor": view_rms_factor, "exclude": list(exclude),
               "init": "given" if init is not None else "zhang"}
    return SingleResult(
        camera=camera, std=std, view_names=names, rvecs=rvecs, tvecs=tvecs,
        residuals=residuals, inliers=inliers, used=used, per_view=per_view,
        rms_px=stats["rms_px"], mean_px=stats["mean_px"], sigma_px=float(np.sqrt(sigma2)),
        n_points=int(n_obs // 2), n_params=n_params, excluded=excluded,
        rejected_points=rejected, warnings=warnings, n_iterations=n_iter_total,
        cost=float(lm.cost), covariance=cov_g, param_names=intr.names,
        condition=float(cov.condition), options=options,
        solve_time_s=time.perf_counter() - t0, pose_std=pose_std)


def _check_parallel(rvecs: Sequence[np.ndarray]) -> None:
    """SolveError when every board plane is parallel to every other (Zhang's degenerate case)."""
    normals = np.array([_R(r)[:, 2] for r in rvecs])
    pair = np.degrees(np.arccos(np.clip(np.abs(normals @ normals.T), 0.0, 1.0)))
    if pair.max() < PARALLEL_DEG:
        raise SolveError(f"degenerate geometry: all {len(rvecs)} board planes are parallel "
                         f"(within {pair.max():.2f} deg); tilt the board differently between views")


def _R(rvec: np.ndarray) -> np.ndarray:
    from ..geometry import R_from_rvec

    return R_from_rvec(rvec)


def _require_views(active: list[int], names: list[str], min_views: int,
                   what: str = "views with the board detected") -> None:
    if len(active) < min_views:
        which = ", ".join(names[i] for i in active)
        raise SolveError(f"only {len(active)} {what}"
                         f"{f' ({which})' if which else ''}; need at least {min_views}")
