"""Rotations, rigid transforms, projection and unprojection.

Naming follows docs/conventions.md: ``R_a_b, t_a_b`` map points from frame b into frame a
(``X_a = R_a_b @ X_b + t_a_b``); ``rvec`` is an OpenCV Rodrigues vector; lengths in mm;
pixels in the OpenCV centre convention.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import CameraModel
from .errors import InputError


def _as_points(points: np.ndarray, dim: int, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.shape[0] == dim:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != dim:
        raise InputError(f"{name} must have shape (N, {dim}), got {p.shape}")
    return p


def R_from_rvec(rvec: np.ndarray) -> np.ndarray:
    """(3,) Rodrigues vector -> (3, 3) rotation matrix."""
    return Rotation.from_rotvec(np.asarray(rvec, float).reshape(3)).as_matrix()


def rvec_from_R(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (3,) Rodrigues vector."""
    return Rotation.from_matrix(np.asarray(R, float)).as_rotvec()


def compose(R_a_b: np.ndarray, t_a_b: np.ndarray, R_b_c: np.ndarray, t_b_c: np.ndarray):
    """(R_a_c, t_a_c) from a<-b and b<-c."""
    R_a_b = np.asarray(R_a_b, float)
    return R_a_b @ R_b_c, R_a_b @ np.asarray(t_b_c, float) + np.asarray(t_a_b, float)


def invert(R_a_b: np.ndarray, t_a_b: np.ndarray):
    """(R_b_a, t_b_a) from (R_a_b, t_a_b)."""
    R_a_b = np.asarray(R_a_b, float)
    return R_a_b.T, -R_a_b.T @ np.asarray(t_a_b, float)


def transform(R_a_b: np.ndarray, t_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame b -> frame a."""
    return _as_points(points_b, 3) @ np.asarray(R_a_b, float).T + np.asarray(t_a_b, float)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (degrees) of the rotation taking R_b to R_a."""
    dR = np.asarray(R_a, float) @ np.asarray(R_b, float).T
    # the rotation-vector norm stays accurate for tiny angles, where arccos of the trace
    # loses about 1e-5 degrees
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec())))


def _kernel_intrinsics(camera: CameraModel) -> np.ndarray:
    return np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist], float)


def project_points(points_cam: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(N, 3) points in the camera frame (mm) -> (N, 2) pixels through ``camera.lens_model``
    by the one projection kernel (tofcal.projection: the OpenCV models as cv2.projectPoints,
    ``fisheye`` as cv2.fisheye.projectPoints)."""
    from .projection import project

    lens = "fisheye" if camera.lens_model == "fisheye" else "opencv"
    return project(_as_points(points_cam, 3), _kernel_intrinsics(camera), jac=False, lens_model=lens)[0]


def undistort_pixels(pixels: np.ndarray, camera: CameraModel, *, iterations: int = 100,
                     eps: float = 1e-12) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 2) normalized undistorted coordinates (x/z, y/z).

    OpenCV models: cv2.undistortPoints; ``fisheye``: Newton on the ray angle (the projection
    kernel, tofcal.projection.undistort), NaN for a pixel beyond the model's 90 degrees.
    """
    import cv2

    px = _as_points(pixels, 2, "pixels")
    if camera.lens_model == "fisheye":
        from .projection import undistort

        return undistort(px, _kernel_intrinsics(camera), lens_model="fisheye",
                         iterations=iterations)
    if not np.any(camera.dist_array):
        return np.stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy], 1)
    out = cv2.undistortPoints(
        px.reshape(-1, 1, 2), camera.K, camera.dist_array,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, eps),
    )
    return out.reshape(-1, 2)


def pnp_inputs(points_obj: np.ndarray, pixels: np.ndarray, camera: CameraModel
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """(points_obj, pixels, K, dist) to hand to cv2.solvePnP for ``camera``.

    OpenCV lens models: the inputs as they are with K and the distortion. ``fisheye``
    (which cv2.solvePnP does not know): the pixels undistorted with the lens model and
    re-imaged through the same K without distortion (a pinhole image of the same rays), the
    points beyond the model's 90 degrees left out (fewer than 4 may remain).
    """
    P = np.ascontiguousarray(points_obj, dtype=np.float64).reshape(-1, 3)
    px = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
    if camera.lens_model != "fisheye":
        return P, px, camera.K, camera.dist_array
    xy = undistort_pixels(px, camera)
    keep = np.all(np.isfinite(xy), axis=1)
    pin = xy[keep] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    return P[keep], np.ascontiguousarray(pin), camera.K, None


def rays_from_pixels(pixels: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) ray directions with z = 1 (so a z-depth d gives d * ray)."""
    xy = undistort_pixels(pixels, camera)
    return np.column_stack([xy, np.ones(len(xy))])


def points_from_depth(pixels: np.ndarray, depth_mm: np.ndarray, camera: CameraModel, *,
                      depth_kind: str = "z") -> np.ndarray:
    """Back-project (N, 2) pixels with depth (N,) mm to (N, 3) camera-frame points.

    depth_kind ``"z"``: depth is the distance along the optical axis; ``"radial"``: the
    Euclidean distance from the optical centre.
    """
    rays = rays_from_pixels(pixels, camera)
    d = np.asarray(depth_mm, float).reshape(-1)
    if depth_kind == "radial":
        d = d / np.linalg.norm(rays, axis=1)
    elif depth_kind != "z":
        raise InputError(f"depth kind must be 'z' or 'radial', got {depth_kind!r}")
    return rays * d[:, None]


def pixel_grid(width: int, height: int) -> np.ndarray:
    """(h*w, 2) pixel-centre coordinates, row-major (OpenCV convention)."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    return np.column_stack([u.ravel(), v.ravel()])
