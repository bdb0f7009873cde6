"""Per-view capture-check figures: pure functions on numpy arrays and Detections.

Pixel and frame conventions: docs/conventions.md. Image sizes are (width, height); masks
are (h, w) bool; lengths are mm; angles are degrees.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..board import Board
from ..camera import CameraModel
from ..detect import Detection

# Guessed focal length when no prior is given: a 70 degree horizontal field of view,
# f = width / (2 tan(35 deg)) (about 0.71 * width). Distances scale with this guess.
GUESS_HFOV_DEG = 70.0
# A camera declared fisheye (rig.toml lens_model) is guessed as an equidistant fisheye
# (r = f theta, every k = 0) 120 degrees wide: f = width / (2 * 60 deg in radians).
GUESS_FISHEYE_HFOV_DEG = 120.0


def guessed_camera(image_size: tuple[int, int], *, lens_model: str = "opencv5") -> CameraModel:
    """Rough intrinsics, principal point at the centre: a pinhole with f = width / (2 tan(35
    deg)), or for ``lens_model="fisheye"`` an equidistant fisheye with f = width / (2 * 60 deg
    in radians). Other lens models are guessed as the pinhole (no distortion)."""
    w, h = int(image_size[0]), int(image_size[1])
    if lens_model == "fisheye":
        f = w / (2.0 * math.radians(GUESS_FISHEYE_HFOV_DEG / 2.0))
        return CameraModel((w, h), f, f, (w - 1) / 2.0, (h - 1) / 2.0, (0.0,) * 4, lens_model="fisheye")
    f = w / (2.0 * math.tan(math.radians(GUESS_HFOV_DEG / 2.0)))
    return CameraModel((w, h), f, f, (w - 1) / 2.0, (h - 1) / 2.0)


# ---------------------------------------------------------------------------------------
# board region
# ---------------------------------------------------------------------------------------
def board_homography(det: Detection, board: Board) -> np.ndarray | None:
    """(3, 3) homography board-plane mm (x, y) -> image px from the detected points, or None."""
    import cv2

    if not det.found or det.n_points < 4:
        return None
    obj = board.object_points()[det.ids, :2]
    H, _ = cv2.findHomography(obj.astype(np.float64), det.points_px.astype(np.float64), 0)
    return None if H is None or not np.all(np.isfinite(H)) else H


def _apply_h(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def board_region_mask(det: Detection, board: Board, image_size: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: the board region in the image.

    The convex hull of the detected points expanded by one square (checkerboard) or by one
    hole radius (hole board), drawn through the board-to-image homography so that the
    expansion follows the perspective; the plain hull when fewer than 4 points.
    """
    import cv2

    w, h = int(image_size[0]), int(image_size[1])
    mask = np.zeros((h, w), np.uint8)
    if not det.found or det.n_points < 3:
        return mask.astype(bool)
    H = board_homography(det, board)
    if H is not None:
        obj = board.object_points()[det.ids, :2]
        m = {"checkerboard": board.pitch_mm, "charuco": board.pitch_mm,
             "aprilgrid": board.spacing * board.pitch_mm}.get(board.kind, board.hole_diameter_mm / 2.0)
        # expand the hull of the detected board points by m in the board plane
        hull_b = cv2.convexHull(obj.astype(np.float32)).reshape(-1, 2).astype(float)
        ext = []
        for p in hull_b:
            for dx in (-m, m):
                for dy in (-m, m):
                    ext.append(p + (dx, dy))
        ext = np.asarray(ext)
        ext_hull = cv2.convexHull(ext.astype(np.float32)).reshape(-1, 2).astype(float)
        poly = _apply_h(H, ext_hull)
    else:
        poly = det.points_px
    hull = cv2.convexHull(np.round(poly * 16).astype(np.int32).reshape(-1, 1, 2))
    cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def board_coordinates(det: Detection, board: Board, pixels: np.ndarray) -> np.ndarray | None:
    """(N, 2) board-plane mm of (N, 2) pixels through the inverse homography, or None."""
    H = board_homography(det, board)
    if H is None:
        return None
    return _apply_h(np.linalg.inv(H), np.asarray(pixels, float))


# ---------------------------------------------------------------------------------------
# intensities
# ---------------------------------------------------------------------------------------
def full_scale(img: np.ndarray) -> float:
    """The value of a fully exposed pixel: 255 (uint8), 65535 (uint16), the max (float)."""
    if img.dtype == np.uint8:
        return 255.0
    if img.dtype == np.uint16:
        return 65535.0
    m = float(np.nanmax(img)) if img.size else 1.0
    return m if m > 0 else 1.0


def range_used(img: np.ndarray) -> float:
    """Fraction of the integer range between the 0.1 and 99.9 percentiles of the image."""
    v = img[np.isfinite(img)] if img.dtype.kind == "f" else img.ravel()
    if v.size == 0:
        return 0.0
    lo, hi = np.percentile(v, [0.1, 99.9])
    return float((hi - lo) / full_scale(img))


def square_levels(img: np.ndarray, det: Detection, board: Board) -> dict[str, float] | None:
    """Black and white levels of a checkerboard: medians at the square centres.

    Samples every square (and the margin squares) next to the detected corners, at
    3x3 points in its middle third, through the homography. Returns black, white (image
    units), contrast = |white - black| / full scale, noise (robust std inside the squares),
    cnr = |white - black| / noise and ``inverted`` (the squares the board model calls black
    are the brighter ones: a board printed the other way round, or IR-bright ink; the
    detectors do not mind, so neither do the magnitudes: kinect2-alberttjc's colour and IR
    are both inverted, and a signed contrast said "IR too dark" for all 40 views);
    None when not a checkerboard or too few samples.
    """
    if board.kind != "checkerboard" or not det.found:
        return None
    H = board_homography(det, board)
    if H is None:
        return None
    sq = board.pitch_mm
    cols = np.unique(det.ids % board.cols)
    rows = np.unique(det.ids // board.cols)
    ii = np.arange(cols.min() - 1, cols.max() + 1)
    jj = np.arange(rows.min() - 1, rows.max() + 1)
    offs = sq / 2.0 + np.array([-1.0, 0.0, 1.0]) * sq / 6.0
    samples_b, samples_w = [], []
    hgt, wid = img.shape[:2]
    g = img if img.ndim == 2 else img.mean(axis=2)
    for i in ii:
        for j in jj:
            xs, ys = np.meshgrid(i * sq + offs, j * sq + offs)
            xy = np.column_stack([xs.ravel(), ys.ravel()])
            px = _apply_h(H, xy)
            u, v = np.round(px[:, 0]).astype(int), np.round(px[:, 1]).astype(int)
            ok = (u >= 0) & (u < wid) & (v >= 0) & (v < hgt)
            if ok.sum() < 5:
                continue
            vals = g[v[ok], u[ok]].astype(float)
            vals = vals[np.isfinite(vals)]
            if vals.size < 5:
                continue
            black = bool(board.is_black(np.array([i * sq + sq / 2]), np.array([j * sq + sq / 2]))[0])
            (samples_b if black else samples_w).append(vals)
    if len(samples_b) < 2 or len(samples_w) < 2:
        return None
    b_med = float(np.median(np.concatenate(samples_b)))
    w_med = float(np.median(np.concatenate(samples_w)))
    resid = np.concatenate([s - np.median(s) for s in samples_b + samples_w])
    noise = float(1.4826 * np.median(np.abs(resid)))
    diff = abs(w_med - b_med)
    return {"black": b_med, "white": w_med, "contrast": float(diff / full_scale(img)),
            "noise": noise, "cnr": float(diff / noise) if noise > 0 else float("inf"),
            "inverted": bool(w_med < b_med)}


def region_contrast(img: np.ndarray, region: np.ndarray) -> float | None:
    """(p95 - p5) / full scale of the image inside the region (hole boards, fallback)."""
    v = img[region]
    v = v[np.isfinite(v)] if v.dtype.kind == "f" else v
    if v.size < 10:
        return None
    lo, hi = np.percentile(v, [5, 95])
    return float((hi - lo) / full_scale(img))


def enhance_ir8(ir: np.ndarray, *, nosignal_level: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(image8, saturated_mask, nosignal_mask, method) of an IR amplitude image.

    ``tofcal.enhance.enhance_ir`` (the detector's percentile enhancement); for an image it
    refuses (all zero, constant, saturated) a plain 0.5-99.5 percentile stretch. Saturated
    = at the top code; no signal = raw value <= ``nosignal_level`` (counts; a dark but
    valid ToF amplitude of a few hundred counts is signal).
    """
    from ..enhance import enhance_ir
    from ..errors import InputError

    try:
        r = enhance_ir(ir, nosignal_level=nosignal_level)
        return (np.asarray(r.image8), np.asarray(r.saturated_mask, bool),
                np.asarray(r.nosignal_mask, bool), "enhance_ir-percentile")
    except InputError:
        pass
    g = ir.astype(np.float64) if ir.ndim == 2 else ir.mean(axis=2)
    fin = np.isfinite(g)
    v = g[fin]
    lo, hi = (np.percentile(v, [0.5, 99.5]) if v.size else (0.0, 1.0))
    hi = hi if hi > lo else lo + 1.0
    img8 = np.clip((np.where(fin, g, lo) - lo) / (hi - lo) * 255.0, 0, 255).round().astype(np.uint8)
    fs = full_scale(ir)
    sat = fin & (g >= fs) if ir.dtype.kind in "ui" else np.zeros(g.shape, bool)
    nos = ~fin | (g <= nosignal_level)
    return img8, sat, nos, "percentile-0.5-99.5"


def grey8(img: np.ndarray) -> np.ndarray:
    """8-bit grey version of an image (colour to grey; 16 bit and float min-max scaled)."""
    import cv2

    g = img
    if g.ndim == 3:
        g = cv2.cvtColor(g, cv2.COLOR_BGR2GRAY) if g.dtype in (np.uint8, np.uint16) else g.mean(axis=2)
    if g.dtype == np.uint8:
        return g
    f = g.astype(np.float64)
    fin = np.isfinite(f)
    lo, hi = (float(f[fin].min()), float(f[fin].max())) if fin.any() else (0.0, 1.0)
    hi = hi if hi > lo else lo + 1.0
    return np.clip((np.where(fin, f, lo) - lo) / (hi - lo) * 255, 0, 255).round().astype(np.uint8)


def sharpness_px(img8: np.ndarray, det: Detection, board: Board) -> float | None:
    """Median 10-90 % edge transition width (px) across the squares' edges.

    The per-edge widths of ``cv2.estimateChessboardSharpness`` on the full detected grid (None for partial
    detections and hole boards). Under about 3 px is sharp.
    """
    import cv2

    if board.kind != "checkerboard" or not det.found or det.n_points != board.n_points:
        return None
    order = np.argsort(det.ids)
    if not np.array_equal(det.ids[order], np.arange(board.n_points)):
        return None
    corners = det.points_px[order].astype(np.float32).reshape(-1, 1, 2)
    try:
        _, per_edge = cv2.estimateChessboardSharpness(img8, board.pattern_size, corners)
    except cv2.error:
        return None
    if per_edge is None or per_edge.size == 0:
        return None
    widths = np.asarray(per_edge, float).reshape(-1, per_edge.shape[-1])[:, 2]
    # the median over the edge profiles: a profile that never settles reports a huge width
    widths = widths[np.isfinite(widths) & (widths > 0)]
    return float(np.median(widths)) if widths.size else None


def clipped_fractions(img: np.ndarray, region: np.ndarray | None = None) -> tuple[float, float]:
    """Fractions of pixels at 0 and at full scale (any channel), inside ``region`` if given."""
    fs = full_scale(img)
    low = np.any(img <= 0, axis=2) if img.ndim == 3 else img <= 0
    high = np.any(img >= fs, axis=2) if img.ndim == 3 else img >= fs
    if region is not None:
        n = int(region.sum())
        if n == 0:
            return (float("nan"), float("nan"))
        return (float(low[region].sum() / n), float(high[region].sum() / n))
    return (float(low.mean()), float(high.mean()))


# ---------------------------------------------------------------------------------------
# depth
# ---------------------------------------------------------------------------------------
#: depth pixels this close to a hole's edge (px) are mixed plate / wall: left out of the plane fit
HOLE_EDGE_PX = 1.5


def depth_on_board(depth_mm: np.ndarray, region: np.ndarray, camera: CameraModel, *,
                   det: Detection | None = None, board: Board | None = None,
                   depth_kind: str = "z", ransac_mm: float = 25.0,
                   max_points: int = 4000, seed: int = 0) -> dict[str, Any]:
    """Depth figures on the board region of a ToF view.

    depth_mm : (h, w) float mm, NaN invalid; region : (h, w) bool. For a hole board
    (``det`` and ``board`` given) pixels inside the holes, and within ``HOLE_EDGE_PX`` of
    their edge (mixed plate / wall pixels: about a quarter of the plate's pixels at 6-7 px
    holes), are left out. Returns
    valid_fraction, n_pixels, median_mm, and the RANSAC plane fit of the back-projected
    points (rough intrinsics): plane_rms_mm, inlier_fraction, tilt_deg of the plane.
    """
    from ..geometry import points_from_depth
    from ..solve.plane import fit_plane_ransac

    out: dict[str, Any] = {"valid_fraction": None, "n_pixels": 0, "median_mm": None,
                           "plane_rms_mm": None, "inlier_fraction": None, "plane_tilt_deg": None}
    if depth_mm.shape != region.shape:
        out["error"] = (f"depth size {depth_mm.shape[1]}x{depth_mm.shape[0]} differs from the "
                        f"board region's {region.shape[1]}x{region.shape[0]}")
        return out
    v, u = np.nonzero(region)
    if board is not None and det is not None and board.kind == "holes" and len(u):
        xy = board_coordinates(det, board, np.column_stack([u, v]).astype(float))
        if xy is not None:
            # mm per px at the board centre: the area a pixel covers there (works for a
            # detection with holes missing, unlike a grid reshape)
            c = np.median(np.asarray(det.points_px, float), axis=0)
            q = board_coordinates(det, board, np.array([c, c + [1.0, 0.0], c + [0.0, 1.0]]))
            a, b = q[1] - q[0], q[2] - q[0]
            mm_per_px = float(np.sqrt(abs(a[0] * b[1] - a[1] * b[0])))
            keep = board.on_plate(xy[:, 0], xy[:, 1]) & ~board.in_hole(
                xy[:, 0], xy[:, 1], margin_mm=HOLE_EDGE_PX * mm_per_px)
            u, v = u[keep], v[keep]
    n = len(u)
    out["n_pixels"] = int(n)
    if n == 0:
        out["error"] = "empty board region"
        return out
    d = depth_mm[v, u]
    ok = np.isfinite(d)
    out["valid_fraction"] = float(ok.mean())
    if ok.sum() < 10:
        out["error"] = "fewer than 10 valid depth pixels on the board"
        return out
    out["median_mm"] = float(np.median(d[ok]))
    u, v, d = u[ok], v[ok], d[ok]
    rng = np.random.default_rng(seed)
    if len(u) > max_points:
        pick = rng.choice(len(u), max_points, replace=False)
        u, v, d = u[pick], v[pick], d[pick]
    P = points_from_depth(np.column_stack([u, v]).astype(float), d, camera, depth_kind=depth_kind)
    fit = fit_plane_ransac(P, threshold_mm=ransac_mm, iterations=200, rng=rng)
    out["plane_rms_mm"] = float(fit.rms_mm)
    out["inlier_fraction"] = float(fit.inlier_fraction)
    out["plane_tilt_deg"] = float(np.degrees(np.arccos(min(1.0, abs(fit.normal[2])))))
    return out


# ---------------------------------------------------------------------------------------
# pose and ROS parameters
# ---------------------------------------------------------------------------------------
def board_pose(det: Detection, board: Board, camera: CameraModel) -> dict[str, Any] | None:
    """Board pose from cv2.solvePnP with the given (rough) intrinsics.

    OpenCV lens models: PnP on the pixels with K and the distortion. ``fisheye``: the pixels
    are undistorted with the lens model first (:func:`tofcal.geometry.pnp_inputs`: the
    pinhole image of the same rays; points beyond the model's 90 degrees are left out).

    Returns R_cam_board (3, 3), t_cam_board_mm (3,), distance_mm (optical centre to the
    board centre; scales with the focal length used), tilt_deg (board normal against the
    optical axis), tilt_x_deg (about the camera x axis; positive: the board's lower edge
    farther away) and tilt_y_deg (about the camera y axis; positive: its left edge farther
    away). None with fewer than 4 points or when PnP fails.
    """
    import cv2

    from ..geometry import R_from_rvec, pnp_inputs

    if not det.found or det.n_points < 4:
        return None
    obj, img, K, dist = pnp_inputs(board.object_points()[det.ids], det.points_px, camera)
    if len(obj) < 4:
        return None
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok:
        return None
    R = R_from_rvec(rvec.ravel())
    t = tvec.ravel()
    if (R @ np.array([*board.centre_mm, 0.0]) + t)[2] <= 0:
        return None
    n = R[:, 2]
    if n[2] < 0:  # PnP mirror solution: the board frame's z must point away from the camera
        return None
    centre = R @ np.array([*board.centre_mm, 0.0]) + t
    return {
        "R_cam_board": R, "t_cam_board_mm": t, "centre_mm": centre,
        "distance_mm": float(np.linalg.norm(centre)),
        "tilt_deg": float(np.degrees(np.arccos(np.clip(n[2], -1.0, 1.0)))),
        "tilt_x_deg": float(np.degrees(np.arctan2(-n[1], n[2]))),
        "tilt_y_deg": float(np.degrees(np.arctan2(n[0], n[2]))),
    }


def outer_corners(det: Detection, board: Board) -> np.ndarray | None:
    """(4, 2) px of the grid's corner points (ids 0, cols-1, N-1, N-cols), or None.

    Coded boards (charuco, aprilgrid; any part of them may be seen): the detected points
    nearest the top-left, top-right, bottom-right and bottom-left of what was detected (in
    the board frame), so a partial view has its own outline; None with fewer than 4 points."""
    if board.coded:
        if not det.found or det.n_points < 4:
            return None
        xy = board.object_points()[det.ids, :2]
        x, y = xy[:, 0], xy[:, 1]
        pick = [int(np.argmin(x + y)), int(np.argmax(x - y)), int(np.argmax(x + y)), int(np.argmax(y - x))]
        if len(set(pick)) < 4:
            return None
        return det.points_px[pick]
    want = [0, board.cols - 1, board.n_points - 1, board.n_points - board.cols]
    pos = {int(k): i for i, k in enumerate(det.ids)}
    if not all(k in pos for k in want):
        return None
    return det.points_px[[pos[k] for k in want]]


def ros_parameters(det: Detection, board: Board, image_size: tuple[int, int]) -> list[float] | None:
    """ROS camera_calibration's [X, Y, size, skew] of one detection, each in 0..1.

    size = sqrt(area of the outer-corner quadrilateral / image area); skew = 2 |90 deg -
    the angle at the second outer corner| (radians, clipped to 1); X, Y = mean point
    position with the image shrunk by half the board's sqrt(area) on every side, as in
    ROS camera_calibration (calibrator.py, get_parameters).
    """
    if not det.found or det.n_points == 0:
        return None
    c = outer_corners(det, board)
    if c is None:
        return None
    w, h = float(image_size[0]), float(image_size[1])
    a, b, cc, d = c
    p = (cc - b) + (d - cc)
    q = (b - a) + (cc - b)
    area = abs(p[0] * q[1] - p[1] * q[0]) / 2.0
    ab, cb = a - b, cc - b
    cosang = float(np.dot(ab, cb) / (np.linalg.norm(ab) * np.linalg.norm(cb)))
    ang = math.acos(max(-1.0, min(1.0, cosang)))
    skew = min(1.0, 2.0 * abs(math.pi / 2.0 - ang))
    border = math.sqrt(area)
    mx, my = det.points_px.mean(axis=0)
    px = min(1.0, max(0.0, (mx - border / 2) / (w - border))) if w > border else 0.5
    py = min(1.0, max(0.0, (my - border / 2) / (h - border))) if h > border else 0.5
    return [float(px), float(py), float(math.sqrt(area / (w * h))), float(skew)]
