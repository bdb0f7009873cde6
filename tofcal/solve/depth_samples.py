"""Board-region depth pixels for the joint solve's depth-to-plane residuals.

For one view: project the plate outline into the ToF image with the current board pose,
fill it, erode it away from the edges (mixed pixels), cut out the holes of a hole board,
keep the valid depth pixels, fit a RANSAC plane to their back-projected points (dropping
mixed pixels and outliers) and subsample the inliers to a bounded number, so the cost of
the solve stays linear in the number of views (CALIBRATION-NOTES: 500 per view suffice).

Pixels are (u, v) in the OpenCV pixel-centre convention; depth in mm of the kind the
sensor reports (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..board import Board
from ..camera import CameraModel
from ..errors import InputError
from ..geometry import points_from_depth, project_points, transform
from .plane import PlaneFit, fit_plane_ransac

DEFAULT_SAMPLES = 500


@dataclass
class DepthSamples:
    """Depth pixels of one view used by the solve.

    pixels_px : (N, 2) float ToF pixel centres; measured_mm : (N,) reported depth, mm.
    plane : RANSAC plane of the back-projected (uncorrected) points in the ToF frame.
    counts : pixels in the region, valid ones, plane inliers, samples kept (and, with a
    confidence map, those dropped below ``min_confidence``).
    confidence : (N,) per-sample confidence in [0, 1] (the solve's per-sample weights), or
    None without a confidence map.
    """

    view: str
    pixels_px: np.ndarray
    measured_mm: np.ndarray
    plane: PlaneFit | None
    counts: dict[str, int] = field(default_factory=dict)
    confidence: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(len(self.measured_mm))


def _densify(poly: np.ndarray, n_per_edge: int) -> np.ndarray:
    """(K, 3) closed polygon -> (K * n_per_edge, 3) points along its edges."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        s = np.linspace(0.0, 1.0, n_per_edge, endpoint=False)[:, None]
        out.append(a + s * (b - a))
    return np.concatenate(out)


def _fill(mask: np.ndarray, poly_px: np.ndarray, value: int) -> None:
    import cv2

    shift = 4
    pts = np.round(poly_px * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(mask, [pts], value, lineType=cv2.LINE_8, shift=shift)


_RAYS: dict[tuple, np.ndarray] = {}


def _pixel_rays(camera: CameraModel) -> np.ndarray:
    """(h, w, 2) normalized undistorted coordinates of every pixel centre (cached per camera)."""
    from ..geometry import undistort_pixels

    key = (camera.image_size, camera.fx, camera.fy, camera.cx, camera.cy, tuple(camera.dist), camera.lens_model)
    if key not in _RAYS:
        w, h = camera.image_size
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        xy = undistort_pixels(np.column_stack([u.ravel(), v.ravel()]), camera)
        if len(_RAYS) >= 4:
            _RAYS.pop(next(iter(_RAYS)))
        _RAYS[key] = xy.reshape(h, w, 2)
    return _RAYS[key]


def _plate_by_rays(board: Board, camera: CameraModel, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(h, w) uint8: 1 where the pixel centre's ray meets the plate in front of the camera."""
    xy = _pixel_rays(camera)
    n = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s = (n @ t) / (n[0] * xy[..., 0] + n[1] * xy[..., 1] + n[2])
        P = np.stack([s * xy[..., 0], s * xy[..., 1], s], axis=-1) - t
        b = P @ R  # board coordinates: R^T (X - t)
        hit = (s > 0) & np.isfinite(s) & board.on_plate(b[..., 0], b[..., 1])
    return hit.astype(np.uint8)


def _projection_invertible(poly_px: np.ndarray, points_cam: np.ndarray, camera: CameraModel) -> bool:
    """Whether the lens model maps the outline's rays one to one onto ``poly_px``: undistorting
    the projected points gives their rays back (beyond its monotonic range a distortion
    polynomial folds and the projected outline bounds nothing)."""
    from ..geometry import undistort_pixels

    if not np.isfinite(poly_px).all():
        return False
    xy = points_cam[:, :2] / points_cam[:, 2:3]
    back = undistort_pixels(poly_px, camera)
    return bool(np.all(np.abs(back - xy) < 1e-4 * (1.0 + np.abs(xy))))


def board_region_mask(board: Board, camera: CameraModel, R_cam_board: np.ndarray,
                      t_cam_board_mm: np.ndarray, *, erode_px: float = 2.0,
                      hole_margin_px: float = 1.5) -> np.ndarray:
    """(h, w) bool: pixels whose centre sees the plate, eroded ``erode_px`` from its edges.

    For a hole board the holes, grown by ``hole_margin_px``, are excluded. The outline is
    densified before projection so lens distortion bends its edges correctly.
    """
    import cv2

    w, h = camera.image_size
    mask = np.zeros((h, w), np.uint8)
    outline = transform(R_cam_board, t_cam_board_mm, _densify(board.outline_mm(), 32))
    if np.any(outline[:, 2] <= 1.0):
        return mask.astype(bool)  # plate crosses the camera plane: no trustworthy region
    poly = project_points(outline, camera)
    if _projection_invertible(poly, outline, camera):
        _fill(mask, poly, 1)
    else:
        # the plate leaves the image far into the field where the lens model folds back (a
        # partial view): the projected outline is no boundary there, so the region is found
        # per pixel, each pixel's ray meeting the plate (the same test the renderer makes)
        mask = _plate_by_rays(board, camera, R_cam_board, t_cam_board_mm)
    r = int(np.ceil(erode_px))
    if r > 0:
        mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    if board.kind == "holes":
        holes = np.zeros_like(mask)
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        circle = np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)]) * board.hole_diameter_mm / 2
        for c in board.object_points():
            _fill(holes, project_points(transform(R_cam_board, t_cam_board_mm, c + circle), camera), 1)
        g = int(np.ceil(hole_margin_px))
        if g > 0:
            holes = cv2.dilate(holes, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * g + 1, 2 * g + 1)))
        mask[holes > 0] = 0
    return mask.astype(bool)


def extract_depth_samples(depth_mm: np.ndarray, board: Board, camera: CameraModel,
                          R_tof_board: np.ndarray, t_tof_board_mm: np.ndarray, *,
                          depth_kind: str, view: str = "", max_samples: int = DEFAULT_SAMPLES,
                          erode_px: float = 2.0, ransac_threshold_mm: float = 15.0,
                          min_pixels: int = 50, rng: np.random.Generator | None = None,
                          confidence: np.ndarray | None = None, min_confidence: float = 0.5
                          ) -> DepthSamples:
    """Board-region depth samples of one view (see the module docstring).

    depth_mm : (h, w) float reported depth, mm, NaN (or <= 0) where invalid.
    R_tof_board, t_tof_board_mm : current estimate of the board pose in the ToF frame.
    Returns samples with ``n == 0`` when fewer than ``min_pixels`` valid pixels lie in the
    region (``plane`` None) or fewer than ``min_pixels`` are plane inliers; ``counts`` says
    how many pixels each stage kept.
    confidence : (h, w) per-pixel confidence in [0, 1] (``tofcal tof-depth``): pixels below
    ``min_confidence`` are left out and each sample keeps its confidence as its weight.
    """
    d = np.asarray(depth_mm, float)
    w, h = camera.image_size
    if d.shape != (h, w):
        raise InputError(f"view {view}: depth map is {d.shape[1]}x{d.shape[0]}, ToF camera is {w}x{h}")
    rng = np.random.default_rng(0) if rng is None else rng
    region = board_region_mask(board, camera, R_tof_board, t_tof_board_mm, erode_px=erode_px)
    valid = region & np.isfinite(d) & (d > 0)
    counts = {"region": int(region.sum()), "valid": int(valid.sum()), "inliers": 0, "used": 0}
    if confidence is not None:
        conf = np.asarray(confidence, float)
        if conf.shape != d.shape:
            raise InputError(f"view {view}: confidence map is {conf.shape[1]}x{conf.shape[0]}, the depth map "
                             f"{d.shape[1]}x{d.shape[0]}")
        low = valid & ~(conf >= min_confidence)
        counts["low_confidence"] = int(low.sum())
        valid &= ~low
        counts["valid"] = int(valid.sum())
    empty = DepthSamples(view, np.zeros((0, 2)), np.zeros(0), None, counts)
    if counts["valid"] < max(min_pixels, 3):
        return empty
    v, u = np.nonzero(valid)
    pix = np.column_stack([u, v]).astype(float)
    meas = d[v, u]
    pts = points_from_depth(pix, meas, camera, depth_kind=depth_kind)
    plane = fit_plane_ransac(pts, threshold_mm=ransac_threshold_mm, rng=rng)
    inl = plane.inliers
    counts["inliers"] = int(inl.sum())
    if counts["inliers"] < max(min_pixels, 3):
        return DepthSamples(view, np.zeros((0, 2)), np.zeros(0), plane, counts)
    idx = np.nonzero(inl)[0]
    if max_samples and len(idx) > max_samples:
        idx = np.sort(rng.choice(idx, max_samples, replace=False))
    counts["used"] = int(len(idx))
    w = None if confidence is None else conf[v[idx], u[idx]]
    return DepthSamples(view, pix[idx], meas[idx], plane, counts, w)
