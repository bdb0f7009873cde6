"""Vectorized projection / unprojection with analytic Jacobians (the one projection kernel).

Intrinsics vectors are ``[fx, fy, cx, cy, d_0 .. d_{n-1}]``; pixels in the OpenCV centre
convention, zero skew (docs/conventions.md, "Lens model"). ``lens_model`` selects the
distortion:

- ``"opencv"`` (also ``"opencv5"``, ``"opencv8"``): OpenCV order (k1 k2 p1 p2 k3 [k4 k5 k6]),
  any n <= 8 (missing coefficients are 0), as ``cv2.projectPoints``;
- ``"fisheye"``: Kannala-Brandt equidistant (k1 k2 k3 k4), as ``cv2.fisheye.projectPoints``:
  ``theta = atan(r)``, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  distorted point ``(theta_d / r) (x, y)`` with ``r = |(x, y)|``.

All functions take (M, ...) stacks and return (M, ...) stacks.
"""

from __future__ import annotations

import numpy as np

#: lens-model names of the OpenCV (polynomial / rational) branch
OPENCV_MODELS = ("opencv", "opencv5", "opencv8")
#: below this radius (normalized units) the fisheye terms that are 0/0 at r = 0 use their
#: Taylor series in r^2 (truncation error ~ r^4 = 1e-16)
_FISHEYE_SERIES_R = 1e-4
#: below this rotation angle (rad) the Rodrigues coefficients use their Taylor series
_RODRIGUES_SERIES_RAD = 1e-4


def _distortion(lens_model: str):
    """The distortion function of a lens model name (ValueError for an unknown one)."""
    if lens_model in OPENCV_MODELS:
        return distort
    if lens_model == "fisheye":
        return distort_fisheye
    raise ValueError(f"unknown lens model {lens_model!r}; known: {', '.join(OPENCV_MODELS)}, fisheye")


def model_intrinsics(model) -> np.ndarray:
    """The kernel's ``intr`` vector (fx, fy, cx, cy, *dist) of a :class:`tofcal.camera.CameraModel`."""
    return np.array([model.fx, model.fy, model.cx, model.cy, *model.dist], float)


def model_lens(model) -> str:
    """The kernel's ``lens_model`` of a CameraModel: "fisheye" or "opencv" (opencv5 / opencv8)."""
    return "fisheye" if model.lens_model == "fisheye" else "opencv"


def skew(v: np.ndarray) -> np.ndarray:
    """(M, 3) -> (M, 3, 3) cross-product matrices, ``skew(a) @ b == a x b``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1),
                     np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def distort(xy: np.ndarray, dist: np.ndarray, *, jac: bool = True, jac_dist: bool = True):
    """OpenCV distortion of (M, 2) normalized points.

    Returns (xyd (M, 2), d xyd / d xy (M, 2, 2), d xyd / d dist (M, 2, n)) with n = len(dist)
    (the Jacobians are None when ``jac`` is False; the last one when ``jac_dist`` is False).
    """
    n = len(dist)
    d = np.zeros(8)
    d[:n] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4, r6 = r2 * r2, r2 * r2 * r2
    num = 1 + k1 * r2 + k2 * r4 + k3 * r6
    den = 1 + k4 * r2 + k5 * r4 + k6 * r6
    rad = num / den
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    out = np.stack([xd, yd], 1)
    if not jac:
        return out, None, None
    dnum = k1 + 2 * k2 * r2 + 3 * k3 * r4
    dden = k4 + 2 * k5 * r2 + 3 * k6 * r4
    drad = (dnum * den - num * dden) / (den * den)
    Jxy = np.empty((len(x), 2, 2))
    Jxy[:, 0, 0] = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    Jxy[:, 0, 1] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    Jxy[:, 1, 0] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    Jxy[:, 1, 1] = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    if not jac_dist:
        return out, Jxy, None
    Jk = np.zeros((len(x), 2, 8))
    for j, rp in ((0, r2), (1, r4), (4, r6)):
        Jk[:, 0, j] = x * rp / den
        Jk[:, 1, j] = y * rp / den
    for j, rp in ((5, r2), (6, r4), (7, r6)):
        Jk[:, 0, j] = -x * num * rp / (den * den)
        Jk[:, 1, j] = -y * num * rp / (den * den)
    Jk[:, 0, 2] = 2 * x * y
    Jk[:, 1, 2] = r2 + 2 * y * y
    Jk[:, 0, 3] = r2 + 2 * x * x
    Jk[:, 1, 3] = 2 * x * y
    return out, Jxy, Jk[:, :, :n]


def _fisheye_coefficients(dist: np.ndarray) -> tuple[float, float, float, float]:
    d = np.asarray(dist, float).ravel()
    if d.shape != (4,):
        raise ValueError(f"the fisheye model takes 4 distortion coefficients (k1 k2 k3 k4), "
                         f"got {d.shape[0]}")
    return float(d[0]), float(d[1]), float(d[2]), float(d[3])


def distort_fisheye(xy: np.ndarray, dist: np.ndarray, *, jac: bool = True,
                    jac_dist: bool = True):
    """Kannala-Brandt equidistant distortion (cv2.fisheye) of (M, 2) normalized points.

    dist : (k1, k2, k3, k4). Returns (xyd (M, 2), d xyd / d xy (M, 2, 2), d xyd / d dist
    (M, 2, 4)), like :func:`distort`. With ``s = theta_d / r``: ``xyd = s xy`` and
    ``d xyd / d xy = s I + (s'(r) / r) xy xy^T``; at r -> 0, s -> 1 + (k1 - 1/3) r^2 and
    s'(r) / r -> 2 (k1 - 1/3) (series below ``_FISHEYE_SERIES_R``).
    """
    k1, k2, k3, k4 = _fisheye_coefficients(dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r = np.sqrt(r2)
    small = r < _FISHEYE_SERIES_R
    theta = np.arctan(r)
    t2 = theta * theta
    poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    # theta / r = atan(r) / r = 1 - r^2 / 3 + r^4 / 5 - ...
    theta_r = np.where(small, 1 - r2 / 3 + r2 * r2 / 5, theta / np.where(small, 1.0, r))
    s = theta_r * poly
    out = xy * s[:, None]
    if not jac:
        return out, None, None
    dtheta_d = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    # q = s'(r) / r = (theta_d'(theta) / (1 + r^2) - s) / r^2; with
    # s = 1 + (k1 - 1/3) r^2 + (k2 - k1 + 1/5) r^4 + O(r^6) its series is 2 s1 + 4 s2 r^2
    q = np.where(small, 2 * (k1 - 1 / 3) + 4 * (k2 - k1 + 0.2) * r2,
                 (dtheta_d / (1 + r2) - s) / np.where(small, 1.0, r2))
    Jxy = q[:, None, None] * xy[:, :, None] * xy[:, None, :]
    Jxy[:, 0, 0] += s
    Jxy[:, 1, 1] += s
    if not jac_dist:
        return out, Jxy, None
    # d theta_d / d k_j = theta^(2 j + 3), j = 0..3: d xyd / d k_j = xy (theta / r) theta^(2 j + 2)
    powers = t2[:, None] ** np.arange(1, 5)[None, :]
    Jk = xy[:, :, None] * (theta_r[:, None] * powers)[:, None, :]
    return out, Jxy, Jk


def project(P: np.ndarray, intr: np.ndarray, *, jac: bool = True, lens_model: str = "opencv"):
    """Project (M, 3) camera-frame points.

    lens_model : ``opencv`` | ``opencv5`` | ``opencv8`` | ``fisheye`` (module docstring).
    Returns (uv (M, 2), d uv / d P (M, 2, 3), d uv / d intr (M, 2, 4 + n)).
    """
    distort_fn = _distortion(lens_model)
    z = P[:, 2]
    xy = P[:, :2] / z[:, None]
    fx, fy = intr[0], intr[1]
    xyd, Jxy, Jk = distort_fn(xy, intr[4:], jac=jac)
    uv = np.stack([fx * xyd[:, 0] + intr[2], fy * xyd[:, 1] + intr[3]], 1)
    if not jac:
        return uv, None, None
    M = len(z)
    # d uv / d P = F Jxy d(x/z, y/z) / d P, the product written out (4x faster than einsum)
    iz = 1 / z
    dP = np.empty((M, 2, 3))
    dP[:, :, 0] = Jxy[:, :, 0] * iz[:, None]
    dP[:, :, 1] = Jxy[:, :, 1] * iz[:, None]
    dP[:, :, 2] = Jxy[:, :, 0] * (-xy[:, 0] / z)[:, None] + Jxy[:, :, 1] * (-xy[:, 1] / z)[:, None]
    F = np.array([fx, fy])
    dP *= F[None, :, None]
    dI = np.zeros((M, 2, len(intr)))
    dI[:, 0, 0] = xyd[:, 0]
    dI[:, 1, 1] = xyd[:, 1]
    dI[:, 0, 2] = 1.0
    dI[:, 1, 3] = 1.0
    dI[:, :, 4:] = F[None, :, None] * Jk
    return uv, dP, dI


def rodrigues(rvecs: np.ndarray, *, jac: bool = True):
    """(V, 3) rotation vectors (axis times angle) -> (R (V, 3, 3), J (V, 3, 3)).

    ``R = I + (sin t / t) [v]x + ((1 - cos t) / t^2) [v]x^2`` with ``t = |v|``, and J is SO(3)'s
    left Jacobian ``I + ((1 - cos t) / t^2) [v]x + ((t - sin t) / t^3) [v]x^2``, so that
    ``d (R(v) p) / d v = -skew(R p) @ J`` (None when ``jac`` is False). Below
    ``_RODRIGUES_SERIES_RAD`` the coefficients use their Taylor series.
    """
    v = np.asarray(rvecs, float).reshape(-1, 3)
    t2 = np.sum(v * v, axis=1)
    t = np.sqrt(t2)
    small = t < _RODRIGUES_SERIES_RAD
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(t) / ts)
    b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 2 * np.sin(t / 2) ** 2 / (ts * ts))
    S = skew(v)
    S2 = S @ S
    eye = np.eye(3)[None]
    R = eye + a[:, None, None] * S + b[:, None, None] * S2
    if not jac:
        return R, None
    c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (t - np.sin(t)) / (ts * ts * ts))
    return R, eye + b[:, None, None] * S + c[:, None, None] * S2


def project_board(points_board: np.ndarray, rvecs: np.ndarray, tvecs: np.ndarray,
                  intr: np.ndarray, *, view: np.ndarray | None = None, jac: bool = True,
                  lens_model: str = "opencv"):
    """Project board points through per-view poses ``R_cam_board`` (Rodrigues), ``t_cam_board``.

    points_board : (N, 3) mm; rvecs, tvecs : (V, 3); view : (N,) int, the pose of each point
    (default: all 0). Returns (uv (N, 2), d uv / d (rvec, tvec) of the point's view (N, 2, 6),
    d uv / d intr (N, 2, 4 + n)), the Jacobians None when ``jac`` is False.
    """
    P = np.asarray(points_board, float)
    view = np.zeros(len(P), int) if view is None else np.asarray(view)
    R, Jl = rodrigues(rvecs, jac=jac)
    RP = np.einsum("nij,nj->ni", R[view], P)
    uv, dP, dI = project(RP + np.asarray(tvecs, float).reshape(-1, 3)[view], intr, jac=jac,
                         lens_model=lens_model)
    if not jac:
        return uv, None, None
    # -dP @ skew(RP) @ J: the rows of dP @ skew(RP) are (row of dP) x RP
    a, b = dP, RP[:, None, :]
    cross = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    d_rvec = -(cross @ Jl[view])
    return uv, np.concatenate([d_rvec, dP], axis=2), dI


def undistort(uv: np.ndarray, intr: np.ndarray, *, lens_model: str = "opencv",
              iterations: int = 30) -> np.ndarray:
    """Undistorted normalized coordinates (M, 2) of (M, 2) pixels: Newton on the distortion
    from the distorted coordinates, until every step is below 1e-13 (or ``iterations``).

    ``fisheye``: Newton on the angle, ``theta_d(theta) = |xd|``, then ``xy = xd tan(theta) /
    |xd|``; a pixel with no solution in [0, pi/2) (beyond the model's 90 degrees) is NaN.
    """
    distort_fn = _distortion(lens_model)
    fx, fy, cx, cy = intr[:4]
    dist = intr[4:]
    xd = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], 1)
    if distort_fn is distort_fisheye:
        return _undistort_fisheye(xd, dist, iterations)
    xy = xd.copy()
    if np.any(dist):
        for _ in range(iterations):
            f, Jxy, _ = distort(xy, dist, jac_dist=False)
            res = f - xd
            det = Jxy[:, 0, 0] * Jxy[:, 1, 1] - Jxy[:, 0, 1] * Jxy[:, 1, 0]
            step = np.stack([(Jxy[:, 1, 1] * res[:, 0] - Jxy[:, 0, 1] * res[:, 1]) / det,
                             (-Jxy[:, 1, 0] * res[:, 0] + Jxy[:, 0, 0] * res[:, 1]) / det], 1)
            xy = xy - step
            if np.max(np.abs(step)) < 1e-13:
                break
    return xy


def _undistort_fisheye(xd: np.ndarray, dist: np.ndarray, iterations: int) -> np.ndarray:
    """(M, 2) distorted normalized -> undistorted normalized points (fisheye), NaN where
    ``theta_d(theta) = |xd|`` has no solution in [0, pi/2)."""
    k1, k2, k3, k4 = _fisheye_coefficients(dist)
    rd = np.hypot(xd[:, 0], xd[:, 1])
    theta = rd.copy()  # theta_d ~ theta: the equidistant start
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(iterations):
            t2 = theta * theta
            f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - rd
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            step = f / df
            theta = theta - step
            if not np.any(np.abs(step) >= 1e-13):  # every step small (NaN ones do not hold it)
                break
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - rd
        ok = (theta >= 0) & (theta < np.pi / 2) & (np.abs(f) <= 1e-12 * np.maximum(rd, 1.0))
        scale = np.where(rd > 0, np.tan(theta) / np.where(rd > 0, rd, 1.0), 1.0)
    return np.where(ok[:, None], xd * scale[:, None], np.nan)


def unproject(uv: np.ndarray, intr: np.ndarray, *, jac: bool = True, lens_model: str = "opencv",
              iterations: int = 30, xy: np.ndarray | None = None):
    """Undistorted normalized coordinates of (M, 2) pixels (:func:`undistort`).

    Returns (xy (M, 2), d xy / d intr (M, 2, 4 + n)); the Jacobian follows from the
    implicit function theorem on ``distort(xy) = ((u - cx) / fx, (v - cy) / fy)``.
    lens_model : as :func:`project`.
    xy : (M, 2) the result of ``undistort(uv, intr)`` when already known (it is not
    recomputed).
    """
    distort_fn = _distortion(lens_model)
    fx, fy, cx, cy = intr[:4]
    dist = intr[4:]
    if xy is None:
        xy = undistort(uv, intr, lens_model=lens_model, iterations=iterations)
    if not jac:
        return xy, None
    xd = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], 1)
    _, Jxy, Jk = distort_fn(xy, dist)
    M = len(xy)
    rhs = np.zeros((M, 2, len(intr)))
    rhs[:, 0, 0] = -xd[:, 0] / fx
    rhs[:, 1, 1] = -xd[:, 1] / fy
    rhs[:, 0, 2] = -1 / fx
    rhs[:, 1, 3] = -1 / fy
    rhs[:, :, 4:] = -Jk
    return xy, np.linalg.solve(Jxy, rhs)
