"""Hole-board (2.5D) detection in ToF IR amplitude, ToF depth and RGB.

The board (``holes:COLSxROWS:PITCH:DIAMETER:PLATE_WxH``) is a plate with a grid of round
through-holes in front of a far wall. Hole ``k = row * cols + col`` is at
``(col * pitch, row * pitch, 0)`` mm in the board frame (docs/conventions.md).

Pipeline (docs/holeboard.md):

1. a "hole map": holes are small regions *darker* than the plate around them in IR (the
   wall is far, so dim), *farther* in depth, and of another colour in RGB (both polarities
   are tried). A grey-level closing with a kernel larger than a hole fills the holes with
   the local plate level; ``closing - image`` is then high only inside holes, whatever the
   illumination gradient. Thresholding + connected components with area/ellipse filters
   give candidate blobs.
2. grid ordering: the lattice is grown from a seed blob with local homographies, checked
   against the board's cols x rows, made right-handed and canonicalised by the image axes
   (board +x as close as possible to image +x and board +y to image +y, so hole 0 is
   top-left; the convention of :func:`tofcal.detect.checkerboard.canonical_order`).
3. sub-pixel centres: the area centroid of each hole from a soft (linear) membership
   weight ``(s - plate) / (hole - plate)`` with a local plane for the plate level. This is
   the centre of the *image ellipse* (exact under blur with a symmetric PSF). For IR, by
   default, a least-squares fit of a blurred-ellipse edge model then refines it (less noise).
4. bias correction: the ellipse centre is not the projection of the hole centre. With the
   board->image homography H fitted to the centres, the image conic of each hole is
   ``C = H^-T Q H^-1``; its centre is the pole of the line at infinity, ``H Q* H^T e3``,
   while the projected centre is ``H (x, y, 1)``. The difference is subtracted and H refit,
   a few times (:func:`correct_centre_bias`).

All pixel coordinates are in the original image, OpenCV pixel-centre convention.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..board import Board
from ..errors import InputError
from . import Detection

_WORK_MAX_SIDE = 1000      # candidate search runs on a copy no larger than this (px)
_MIN_AREA_PX = 4.0         # smallest hole blob considered (working image px^2)
_BIAS_ITERATIONS = 3
# centroid window beyond the hole edge, in units of the edge-to-edge gap (measured best on
# the synthetic rig: smaller windows take in less plate noise; depth edges are wider)
_WINDOW_GAP_FRACTION = {"ir": 0.18, "rgb": 0.18, "depth": 0.25}
_WINDOW_MIN_MARGIN_PX = 0.7


@dataclass
class _Blob:
    centre: np.ndarray   # (2,) px, original image
    cov: np.ndarray      # (2, 2) px^2, second moments of the binary blob
    area: float          # px^2, original image
    contrast: float = 1.0  # plate ring minus blob core, in the working image's units
    snr: float = np.inf    # contrast over the standard error of the core mean (ring noise)
    level: float = 1.0     # the plate ring's level, in the working image's units


# ----------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------
def detect_holes_ir(ir: np.ndarray, board: Board, *, view: str = "", intrinsics=None,
                    correct_bias: bool = True, refine: str = "edge") -> Detection:
    """Hole centres in a ToF IR amplitude image (holes are dark dots on the plate).

    ir : (H, W) uint8/uint16/float amplitude, any scale (16-bit and very dark is fine).
    intrinsics : optional CameraModel of this camera; with it the bias correction works in
        undistorted coordinates (see :func:`correct_centre_bias`).
    refine : ``"edge"`` (default) fits a blurred-ellipse edge model to each hole, starting
        from the ``"moments"`` centre (soft area centroid); edge is about 25 % less noisy on
        the synthetic ToF, moments about 4x faster (docs/holeboard.md).
    Returns a Detection with camera ``"ir"``; ``found=False`` and a one-line ``error`` when
    the board is not seen.
    """
    return _detect(ir, board, kind="ir", view=view, intrinsics=intrinsics, correct_bias=correct_bias,
                   refine=refine)


def detect_holes_depth(depth_mm: np.ndarray, board: Board, *, view: str = "", intrinsics=None,
                       correct_bias: bool = True, amplitude: np.ndarray | None = None) -> Detection:
    """Hole centres in a ToF depth map (holes are jumps to the far wall).

    depth_mm : (H, W) float mm with NaN (or 0) invalid, as :func:`tofcal.capture.read_depth`
        returns; invalid pixels count as far (a wall out of range reads as no return).
    amplitude : optional (H, W) IR amplitude of the same frame. Mixed pixels at a hole edge
        report the amplitude-weighted mean depth of plate and wall; with the amplitude the
        weights are made linear in the covered area again (docs/holeboard.md).
    Returns a Detection with camera ``"depth"``.
    """
    return _detect(depth_mm, board, kind="depth", view=view, intrinsics=intrinsics,
                   correct_bias=correct_bias, amplitude=amplitude)


def detect_holes_rgb(image: np.ndarray, board: Board, *, view: str = "", intrinsics=None,
                     correct_bias: bool = True, refine: str = "moments") -> Detection:
    """Hole centres in an RGB (BGR as OpenCV reads it) or grey image.

    The wall seen through the holes may be darker or brighter than the plate, or differ
    only in colour; all are tried. ``refine`` as for :func:`detect_holes_ir` (moments is
    the default here: RGB holes are large and the centroid is already at the noise floor).
    Returns a Detection with camera ``"rgb"``.
    """
    return _detect(image, board, kind="rgb", view=view, intrinsics=intrinsics,
                   correct_bias=correct_bias, refine=refine)


def cross_check(ir_det: Detection, depth_det: Detection, *, tol_px: float = 1.0) -> list[str]:
    """Compare IR dots and depth holes of one view (same sensor, so same pixels).

    Returns one-line flags (empty when they agree) and appends them to both detections'
    ``flags``. Disagreement: different image sizes, a hole found in one and not the other,
    a median distance over ``tol_px``, or single holes farther apart than ``2 * tol_px``.
    """
    flags: list[str] = []
    view = ir_det.view or depth_det.view
    tag = f"view {view}: " if view else ""
    if not ir_det.found or not depth_det.found:
        if ir_det.found != depth_det.found:
            which = "IR" if ir_det.found else "depth"
            flags.append(f"{tag}hole board found only in {which}")
    elif tuple(ir_det.image_size) != tuple(depth_det.image_size):
        flags.append(f"{tag}IR is {ir_det.image_size[0]}x{ir_det.image_size[1]} but depth is "
                     f"{depth_det.image_size[0]}x{depth_det.image_size[1]}; cannot cross-check holes")
    else:
        common, ia, ib = np.intersect1d(ir_det.ids, depth_det.ids, return_indices=True)
        n_only = len(set(ir_det.ids.tolist()) ^ set(depth_det.ids.tolist()))
        if n_only:
            flags.append(f"{tag}{n_only} holes found in only one of IR and depth")
        if len(common):
            d = np.linalg.norm(ir_det.points_px[ia] - depth_det.points_px[ib], axis=1)
            med = float(np.median(d))
            far = int(np.sum(d > 2 * tol_px))
            ir_det.quality["ir_depth_median_px"] = med
            depth_det.quality["ir_depth_median_px"] = med
            if med > tol_px:
                flags.append(f"{tag}IR dots and depth holes disagree: median {med:.2f} px "
                             f"(tolerance {tol_px:g} px)")
            elif far:
                flags.append(f"{tag}{far} holes differ by more than {2 * tol_px:g} px between IR "
                             f"and depth (max {float(d.max()):.2f} px)")
    for det in (ir_det, depth_det):
        det.flags.extend(f for f in flags if f not in det.flags)
    return flags


def correct_centre_bias(points_px: np.ndarray, board_xy_mm: np.ndarray, radius_mm: float, *,
                        intrinsics=None, iterations: int = _BIAS_ITERATIONS):
    """Correct measured ellipse centres to projected circle centres.

    points_px : (N, 2) measured centres of the hole images (centres of the image ellipses).
    board_xy_mm : (N, 2) hole centres on the board plane; radius_mm : hole radius.
    intrinsics : optional CameraModel; with it the homography and the conics live in
        undistorted normalized coordinates and the corrected points are re-distorted, so
        lens distortion only enters through the (tiny) curvature of the hole edges.
        Without it the correction is exact for a pinhole camera and approximate under
        distortion (docs/holeboard.md gives the residual).
    Returns (corrected_px (N, 2), bias_px (N, 2) = measured - corrected, H (3, 3) board mm ->
    image px (or -> normalized coordinates with intrinsics)).
    Needs N >= 4 points not all on a line (raises InputError otherwise).
    """
    from ..geometry import project_points, undistort_pixels

    pts = np.asarray(points_px, float).reshape(-1, 2)
    xy = np.asarray(board_xy_mm, float).reshape(-1, 2)
    if len(pts) != len(xy) or len(pts) < 4:
        raise InputError(f"bias correction needs >= 4 matched points, got {len(pts)} and {len(xy)}")
    if intrinsics is not None:
        meas = undistort_pixels(pts, intrinsics)
    else:
        meas = pts
    corr = meas.copy()
    H = _fit_homography(xy, corr)
    for _ in range(max(1, iterations)):
        off = conic_centre_offsets(H, xy, radius_mm)
        corr = meas - off
        H = _fit_homography(xy, corr)
    if intrinsics is not None:  # re-distort through the camera's lens model
        corr_px = project_points(np.column_stack([corr, np.ones(len(corr))]), intrinsics)
    else:
        corr_px = corr
    return corr_px, pts - corr_px, H


def conic_centre_offsets(H: np.ndarray, board_xy_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """(N, 2) image-ellipse centre minus projected centre for circles under homography H.

    H : (3, 3) board plane (mm) -> image. The dual conic of a circle centred at c with radius
    r is ``Q* = T diag(r^2, r^2, -1) T^T`` (T translates by c); its image is ``H Q* H^T`` and
    the ellipse centre is the pole of the line at infinity, ``H Q* H^T (0, 0, 1)``.
    """
    H = np.asarray(H, float)
    xy = np.asarray(board_xy_mm, float).reshape(-1, 2)
    n = len(xy)
    T = np.tile(np.eye(3), (n, 1, 1))
    T[:, 0, 2] = xy[:, 0]
    T[:, 1, 2] = xy[:, 1]
    D = np.diag([radius_mm ** 2, radius_mm ** 2, -1.0])
    Qs = T @ D @ np.transpose(T, (0, 2, 1))
    Cs = H @ Qs @ H.T
    c = Cs[:, :, 2]
    centre = c[:, :2] / c[:, 2:3]
    p = np.column_stack([xy, np.ones(n)]) @ H.T
    proj = p[:, :2] / p[:, 2:3]
    return centre - proj


# ----------------------------------------------------------------------------------------
# the pipeline
# ----------------------------------------------------------------------------------------
def _detect(img, board: Board, *, kind: str, view: str, intrinsics, correct_bias: bool,
            amplitude=None, refine: str = "moments") -> Detection:
    if not isinstance(board, Board) or board.kind != "holes":
        spec = board.spec if isinstance(board, Board) else repr(board)
        raise InputError(f"hole detection needs a hole board (holes:COLSxROWS:...), got {spec}")
    if refine not in ("moments", "edge"):
        raise InputError(f"refine must be 'moments' or 'edge', got {refine!r}")
    camera = {"ir": "ir", "depth": "depth", "rgb": "rgb"}[kind]
    method = f"holes-{kind}-{refine}" + ("+conic" if correct_bias else "")
    tag = f"{view}: " if view else ""

    def fail(msg: str, size=(0, 0)) -> Detection:
        return Detection(view=view, camera=camera, found=False, image_size=size, method=method,
                         error=f"{tag}{msg}")

    try:
        sig, size = _signal(img, kind)
    except _BadInput as e:
        shape = getattr(img, "shape", ())
        size = (int(shape[1]), int(shape[0])) if len(shape) >= 2 else (0, 0)
        return fail(str(e), size)

    channels = [("grey", sig)]
    if kind == "rgb":
        channels += _chroma_signals(img)      # a wall of another colour but the same brightness
    # IR holes are dark unless the wall behind is close and brighter than the plate
    attempts = [(name, c, pol) for name, c in channels for pol in ((1.0, -1.0) if kind != "depth" else (1.0,))]
    last_error = "no hole grid found"
    best = None
    for name, c, pol in attempts:
        s = c * pol
        blobs = _find_blobs(s)
        if len(blobs) < 4:
            if best is None and name == "grey" and pol > 0:
                last_error = (f"no {board.cols}x{board.rows} hole grid: only {len(blobs)} hole-like "
                              f"blobs found (board not in view?)")
            continue
        order, err_msg = _order_grid(blobs, board, s)
        if order is None:
            if (name == "grey" and (pol > 0 or kind == "rgb")) or last_error.startswith("no "):
                last_error = err_msg
            continue
        best = (name, pol, s, blobs, order)
        break
    if best is None:
        return fail(last_error, size)

    channel, pol, s, blobs, order = best
    ids_all = np.flatnonzero(order >= 0)
    amp = None
    if amplitude is not None:
        amp = np.asarray(amplitude, float)
        if amp.shape != s.shape:
            got = "x".join(str(n) for n in amp.shape[::-1])
            return fail(f"amplitude image is {got} but depth is {size[0]}x{size[1]}", size)
        amp = _despeckle(amp, float(np.subtract(*_robust_range(amp)[::-1])))
        method += "+amplitude"
    centres, contrast, keep, n_fallback, wall_gradient = _refine_all(
        s, [blobs[i] for i in order[ids_all]], board, kind, amp, edge=refine == "edge")
    ids = ids_all[keep]
    centres = centres[keep]
    if len(ids) < max(6, int(np.ceil(0.8 * len(ids_all)))):
        return fail(f"only {len(ids)} of {board.n_points} holes could be measured "
                    f"(board at the image edge?)", size)
    obj = board.object_points()[ids, :2]
    r = board.hole_diameter_mm / 2.0
    polarity = ("far" if kind == "depth" else "dark") if pol > 0 else "bright"
    quality: dict = {"n_candidates": len(blobs), "n_missing": board.n_points - len(ids),
                     "contrast": float(np.median(contrast[keep])), "polarity": polarity,
                     "channel": channel, "edge_fit_fallbacks": n_fallback, "wall_gradient": wall_gradient,
                     "points_px_uncorrected": centres.tolist()}
    if correct_bias:
        pts, bias, _ = correct_centre_bias(centres, obj, r, intrinsics=intrinsics)
        bn = np.linalg.norm(bias, axis=1)
        quality["bias_px_median"] = float(np.median(bn))
        quality["bias_px_max"] = float(bn.max())
    else:
        pts = centres
    H = _fit_homography(obj, pts)
    res = np.linalg.norm(_apply_h(H, obj) - pts, axis=1)
    quality["homography_rms_px"] = float(np.sqrt(np.mean(res ** 2)))
    return Detection(view=view, camera=camera, found=True, image_size=size, ids=ids,
                     points_px=pts, method=method, quality=quality)


class _BadInput(Exception):
    pass


def _signal(img, kind: str) -> tuple[np.ndarray, tuple[int, int]]:
    """A float image where holes are HIGH, linear in the sensor signal; and (w, h)."""
    if not isinstance(img, np.ndarray):
        raise _BadInput(f"expected an image array, got {type(img).__name__}")
    a = img
    if a.ndim == 3 and a.shape[2] in (1, 3, 4):
        if kind == "rgb" and a.shape[2] >= 3:
            a = a[:, :, :3].astype(np.float64) @ np.array([0.114, 0.587, 0.299])  # BGR -> grey
        else:
            a = a[:, :, 0]
    if a.ndim != 2 or a.shape[0] < 16 or a.shape[1] < 16:
        raise _BadInput(f"{kind} image must be 2-D (or colour) and at least 16x16, got shape {img.shape}")
    if a.dtype.kind not in "uif":
        raise _BadInput(f"{kind} image has unsupported dtype {a.dtype}")
    size = (int(a.shape[1]), int(a.shape[0]))
    a = a.astype(np.float64)
    if kind == "depth":
        valid = np.isfinite(a) & (a > 0)
        if valid.mean() < 0.05:
            raise _BadInput("depth has no valid pixels (all zero/NaN)")
        far = np.nanmax(np.where(valid, a, np.nan))
        s = np.where(valid, a, far)        # no return = far (the wall through a hole)
        if np.ptp(s[valid]) <= 0:
            raise _BadInput("depth is constant (no board in view)")
        lo, hi = _robust_range(s)
        return _despeckle(s, hi - lo), size
    if not np.all(np.isfinite(a)):
        a = np.where(np.isfinite(a), a, 0.0)
    if np.all(a == 0):
        raise _BadInput(f"{kind} image is all zero (no signal)")
    lo, hi = _robust_range(a)
    if hi - lo <= 0:
        raise _BadInput(f"{kind} image has no contrast (constant or saturated)")
    if img.dtype.kind == "u" and np.mean(img >= np.iinfo(img.dtype).max) > 0.5:
        frac = float(np.mean(img >= np.iinfo(img.dtype).max))
        raise _BadInput(f"{kind} image is saturated ({frac:.0%} of pixels at max)")
    if kind == "ir":
        a = _despeckle(a, hi - lo)
    return -(a - lo) / (hi - lo), size   # IR and RGB: dark holes are high (pol -1 tries bright)


def _chroma_signals(img: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Opponent colour channels of a BGR image (linear in the pixel values, so mixed pixels
    stay linear): R - G and B - (R + G) / 2, each stretched to its robust range."""
    if img.ndim != 3 or img.shape[2] < 3:
        return []
    bgr = img[:, :, :3].astype(np.float64)
    full = float(np.iinfo(img.dtype).max) if img.dtype.kind == "u" else float(np.ptp(bgr) or 1.0)
    out = []
    for name, c in (("red-green", bgr[:, :, 2] - bgr[:, :, 1]),
                    ("blue-yellow", bgr[:, :, 0] - 0.5 * (bgr[:, :, 1] + bgr[:, :, 2]))):
        lo, hi = _robust_range(c)
        if hi - lo > 0.05 * full:
            out.append((name, -(c - lo) / (hi - lo)))
    return out


def _robust_range(a: np.ndarray, max_samples: int = 1 << 20) -> tuple[float, float]:
    """0.5 and 99.5 percentiles (on a regular subsample of large images)."""
    step = max(1, int(np.ceil(np.sqrt(a.size / max_samples))))
    lo, hi = np.percentile(a[::step, ::step], [0.5, 99.5])
    return float(lo), float(hi)


def _despeckle(a: np.ndarray, span: float) -> np.ndarray:
    """Replace isolated outliers (hot/dead pixels, depth dropouts) by their 3x3 median.

    A pixel is an outlier when it is above the maximum (or below the minimum) of all its 8
    neighbours by more than 0.6 * span (the image's robust range); a pixel on a hole edge,
    blurred or not, always has a neighbour on its own side, so edges are never touched.
    """
    import cv2

    a32 = a.astype(np.float32)
    ring = np.ones((3, 3), np.uint8)
    ring[1, 1] = 0
    hi = cv2.dilate(a32, ring, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(a32, ring, borderType=cv2.BORDER_REPLICATE)
    bad = (a > hi + 0.6 * span) | (a < lo - 0.6 * span)
    if not bad.any():
        return a
    med = cv2.medianBlur(a32, 3).astype(np.float64)
    return np.where(bad, med, a)


def _find_blobs(s: np.ndarray) -> list[_Blob]:
    """Candidate holes: small regions where s (hole = high) exceeds the local plate level."""
    import cv2

    h, w = s.shape
    scale = min(1.0, _WORK_MAX_SIDE / max(h, w))
    lo, hi = _robust_range(s)
    g = np.clip((s - lo) / max(hi - lo, 1e-12), 0.0, 1.0).astype(np.float32)
    # "nearness" image: plate bright, holes/background dark
    g = 1.0 - g
    if scale < 1.0:
        g = cv2.resize(g, (max(16, round(w * scale)), max(16, round(h * scale))), interpolation=cv2.INTER_AREA)
    gh, gw = g.shape
    g = cv2.GaussianBlur(g, (0, 0), 0.7)
    k = int(max(9, min(gh, gw) // 5)) | 1
    kern = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    closed = cv2.morphologyEx(g, cv2.MORPH_CLOSE, kern)
    r = (closed - g) / np.maximum(closed, 0.25)
    r8 = np.clip(r * 255.0, 0, 255).astype(np.uint8)
    t, _ = cv2.threshold(r8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    t = max(t, 0.15 * 255)
    blobs: list[_Blob] = []
    taken = np.zeros(r8.shape, bool)
    # a second, lower threshold finds the faint holes (far side of a strongly tilted plate,
    # small and dim) that the global Otsu level misses; its components that hold a blob of
    # the first pass are skipped. The contrast tests of _drop_faint weed out the noise.
    for level in (t, max(0.5 * t, 0.08 * 255)):
        mask = (r8 > level).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for i in range(1, n):
            x0, y0, bw, bh, area = stats[i]
            if area < _MIN_AREA_PX or x0 == 0 or y0 == 0 or x0 + bw >= gw or y0 + bh >= gh:
                continue
            if area > 0.05 * gh * gw:
                continue
            sub = lab[y0:y0 + bh, x0:x0 + bw] == i
            if taken[y0:y0 + bh, x0:x0 + bw][sub].any():
                continue
            b = _component_blob(g, sub, x0, y0, area, h / gh, w / gw)
            if b is not None:
                blobs.append(b)
                taken[y0:y0 + bh, x0:x0 + bw] |= sub
    return _drop_faint(blobs)


def _component_blob(g: np.ndarray, sub: np.ndarray, x0: int, y0: int, area: float, sy: float,
                    sx: float) -> _Blob | None:
    """A connected component (mask ``sub`` at x0, y0 of the working image g) as a hole
    candidate, or None when it is not ellipse-like or not surrounded by plate."""
    ys, xs = np.nonzero(sub)
    xs = xs + x0
    ys = ys + y0
    c = np.array([xs.mean(), ys.mean()])
    d = np.column_stack([xs, ys]) - c
    cov = d.T @ d / area + np.eye(2) / 12.0
    det = np.linalg.det(cov)
    if det <= 0:
        return None
    fill = area / (4 * np.pi * np.sqrt(det))    # 1 for a filled ellipse
    ev = np.linalg.eigvalsh(cov)
    if not 0.7 < fill < 1.25 or ev[1] > 25 * ev[0]:
        return None
    contrast, snr, level = _ring_contrast(g, c, cov, xs, ys)
    if not contrast > 0:
        return None
    # back to original px (pixel-centre convention: x = (x_w + 0.5) * s - 0.5)
    c0 = np.array([(c[0] + 0.5) * sx - 0.5, (c[1] + 0.5) * sy - 0.5])
    S = np.diag([sx, sy])
    return _Blob(c0, S @ cov @ S, float(area * sx * sy), contrast, snr, level)


def _ring_contrast(g: np.ndarray, c: np.ndarray, cov: np.ndarray, xs: np.ndarray,
                   ys: np.ndarray) -> tuple[float, float, float]:
    """A blob's contrast against the plate around it: (ring median - core mean, snr).

    g : working "nearness" image (plate high); c, cov : the blob's centre and second
    moments (its edge at Mahalanobis distance 2); xs, ys : its pixels. The ring runs from
    1.35 to 2 hole radii (inside the plate for any hole of a board whose gap is at least one
    radius, and inside the plate margin); every eighth of it must be above the core, since
    a hole is surrounded by plate. snr = contrast / (ring noise / sqrt(core pixels)), the
    ring noise from its MAD: a dip of noise in the dark wall or on the plate has a few, a
    hole tens.
    """
    gh, gw = g.shape
    Ci = np.linalg.inv(cov)
    reach = 4.0 * np.sqrt(np.linalg.eigvalsh(cov)[1]) + 1
    x0, x1 = max(int(np.floor(c[0] - reach)), 0), min(int(np.ceil(c[0] + reach)), gw - 1)
    y0, y1 = max(int(np.floor(c[1] - reach)), 0), min(int(np.ceil(c[1] + reach)), gh - 1)
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    dx, dy = xx - c[0], yy - c[1]
    m = np.sqrt(np.maximum(Ci[0, 0] * dx * dx + 2 * Ci[0, 1] * dx * dy + Ci[1, 1] * dy * dy, 0)) / 2.0
    ring = (m >= 1.35) & (m <= 2.0)
    if ring.sum() < 8:
        return 0.0, 0.0, 0.0
    vals = g[y0:y1 + 1, x0:x1 + 1][ring]
    core = g[ys, xs]
    level = float(np.median(vals))
    contrast = level - float(core.mean())
    sector = (np.floor((np.arctan2(dy[ring], dx[ring]) + np.pi) / (np.pi / 4)).astype(int)) % 8
    for k in range(8):
        sv = vals[sector == k]
        if len(sv) and np.median(sv) - core.mean() < 0.3 * contrast:
            return 0.0, 0.0, level              # not surrounded by plate on every side
    noise = 1.4826 * float(np.median(np.abs(vals - level))) + 1e-6
    return contrast, contrast / (noise / np.sqrt(len(core))), level


_MIN_SNR = 10.0            # see _ring_contrast: noise dips reach ~20, most holes 30 and more
_MIN_CONTRAST_SHARE = 0.25  # of the median contrast of the significant blobs
# a fainter blob is still a hole when it dips deep below its own ring and sits on plate of
# at least a third of the typical plate level: the far side of a plate tilted 45 degrees
# (measured on tests/holes_sim.py: faint holes share >= 0.18, depth >= 0.2, plate level >=
# 0.4; noise dips on the plate are shallow (<= 0.11), those in the dark wall sit at <= 0.3)
_FAINT_SHARE, _FAINT_DEPTH, _FAINT_LEVEL = 0.12, 0.18, 0.35


def _drop_faint(blobs: list[_Blob]) -> list[_Blob]:
    """Blobs that stand out of the noise and are not much fainter than the typical one
    (or faint but deep on well-lit plate, see _FAINT_*)."""
    strong = [b for b in blobs if b.snr >= _MIN_SNR]
    if not strong:
        return []
    ref = float(np.median([b.contrast for b in strong]))
    ref_level = float(np.median([b.level for b in strong]))
    return [b for b in strong if b.contrast >= _MIN_CONTRAST_SHARE * ref
            or (b.contrast >= _FAINT_SHARE * ref and b.contrast >= _FAINT_DEPTH * b.level
                and b.level >= _FAINT_LEVEL * ref_level)]


# ----------------------------------------------------------------------------------------
# grid ordering
# ----------------------------------------------------------------------------------------
def _order_grid(blobs: list[_Blob], board: Board, s: np.ndarray | None = None) -> tuple[np.ndarray | None, str]:
    """Board hole index -> blob index ((N,) int, -1 where missing), or (None, reason).

    s : the signal image (hole = high); with it a part of the grid is labelled too when the
    grid's end is seen on one side of each short direction (:func:`_partial_offsets`).
    """
    from scipy.spatial import cKDTree

    pts = np.array([b.centre for b in blobs])
    areas = np.array([b.area for b in blobs])
    tree = cKDTree(pts)
    # seeds: blobs of typical size near the middle of the blob cloud first
    med_area = np.median(areas)
    centre = np.median(pts, axis=0)
    spread = np.ptp(pts, axis=0).max() + 1e-9
    score = np.abs(np.log(areas / med_area)) + np.linalg.norm(pts - centre, axis=1) / spread
    seeds = np.argsort(score)[:12]
    last = f"{len(blobs)} hole-like blobs, but no {board.cols}x{board.rows} hole grid among them"
    largest = 0
    best = None
    for seed in seeds:
        lat = _grow(int(seed), pts, areas, tree, board.n_points)
        if lat is None or len(lat) < 4:
            continue
        order, msg = _canonical(lat, pts, board, blobs=blobs, s=s)
        if order is not None:
            if best is None or np.sum(order >= 0) > np.sum(best >= 0):
                best = order
            if np.all(best >= 0) or np.sum(best >= 0) >= 0.9 * len(blobs):
                break
            continue
        if len(lat) > largest and len(lat) >= 0.25 * board.n_points:
            largest, last = len(lat), msg
    if best is not None:
        return best, ""
    return None, last


def _grow(seed: int, pts: np.ndarray, areas: np.ndarray, tree, n_expected: int):
    """Grow a lattice {(i, j): blob index} from a seed with local homographies."""
    m = len(pts)
    k = min(9, m)
    _, nb = tree.query(pts[seed], k=k)
    nb = [int(i) for i in np.atleast_1d(nb)[1:]]
    if not nb:
        return None
    vec = pts[nb] - pts[seed]
    lens = np.linalg.norm(vec, axis=1)
    if lens[0] <= 0:
        return None
    e1 = vec[0]
    i2 = None
    for q in range(1, len(nb)):
        sin = abs(e1[0] * vec[q, 1] - e1[1] * vec[q, 0]) / (lens[0] * lens[q])
        if sin > np.sin(np.radians(30)) and lens[q] < 2.5 * lens[0]:
            i2 = q
            break
    if i2 is None:
        return None
    e2 = vec[i2]
    lat = {(0, 0): seed, (1, 0): nb[0], (0, 1): nb[i2]}
    owner = {seed: (0, 0), nb[0]: (1, 0), nb[i2]: (0, 1)}
    queue = deque(lat.keys())
    while queue:
        ij = queue.popleft()
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nij = (ij[0] + d[0], ij[1] + d[1])
            if nij in lat:
                continue
            pred, step = _predict(lat, pts, nij, ij, e1, e2)
            dist, idx = tree.query(pred, k=1)
            idx = int(idx)
            if dist > 0.3 * step or idx in owner:
                continue
            if not 1 / 3 < areas[idx] / areas[lat[ij]] < 3:        # neighbours look alike
                continue
            lat[nij] = idx
            owner[idx] = nij
            queue.append(nij)
        if len(lat) > 3 * n_expected:
            return None
    return lat


def _predict(lat: dict, pts: np.ndarray, nij, parent, e1, e2):
    """Image position of lattice node nij from nearby assigned nodes, and the shortest
    local lattice vector there (px; the basis may be any unimodular one, diagonals included)."""
    near = [(ij, lat[ij]) for ij in lat if max(abs(ij[0] - nij[0]), abs(ij[1] - nij[1])) <= 3]
    src = np.array([ij for ij, _ in near], float)
    dst = pts[[i for _, i in near]]
    model = None
    if len(near) >= 6 and len(set(src[:, 0])) >= 2 and len(set(src[:, 1])) >= 2:
        H = _fit_homography(src, dst)
        if H is not None:
            model = lambda q: _apply_h(H, q)  # noqa: E731
    if model is None and len(near) >= 3:
        A = np.column_stack([src, np.ones(len(src))])
        if np.linalg.matrix_rank(A) == 3:
            coef, *_ = np.linalg.lstsq(A, dst, rcond=None)
            model = lambda q: np.column_stack([q, np.ones(len(q))]) @ coef  # noqa: E731
    if model is None:
        p0 = pts[lat[parent]] - parent[0] * e1 - parent[1] * e2
        model = lambda q: p0 + q[:, :1] * e1 + q[:, 1:2] * e2  # noqa: E731
    q = np.array([nij, (nij[0] + 1, nij[1]), (nij[0], nij[1] + 1), (nij[0] + 1, nij[1] + 1),
                  (nij[0] + 1, nij[1] - 1)], float)
    p = model(q)
    steps = np.linalg.norm(p[1:] - p[0], axis=1)
    steps[3] = np.linalg.norm(p[3] - p[0])
    steps[-1] = np.linalg.norm(p[4] - p[0])
    return p[0], float(steps.min())


def _rectify_lattice(ij: np.ndarray) -> np.ndarray | None:
    """Integer lattice coords (N, 2) re-expressed in the basis of their hull's sides.

    Growth may use any unimodular basis of the lattice (a diagonal can be the shortest image
    vector on a strongly tilted board); the full grid's convex hull is a rectangle whose
    sides run along the board axes, so its two dominant side directions are the true basis.
    """
    from math import gcd

    from scipy.spatial import ConvexHull
    from scipy.spatial import QhullError

    try:
        hull = ConvexHull(ij)
    except (QhullError, ValueError):
        return None
    v = ij[hull.vertices].astype(int)
    weight: dict[tuple[int, int], int] = {}
    for a, b in zip(v, np.roll(v, -1, axis=0)):
        dx, dy = int(b[0] - a[0]), int(b[1] - a[1])
        g = gcd(abs(dx), abs(dy))
        if g == 0:
            continue
        u = (dx // g, dy // g)
        if u[0] < 0 or (u[0] == 0 and u[1] < 0):
            u = (-u[0], -u[1])
        weight[u] = weight.get(u, 0) + g
    if len(weight) < 2:
        return None
    (u, _), (w, _) = sorted(weight.items(), key=lambda kv: -kv[1])[:2]
    M = np.array([[u[0], w[0]], [u[1], w[1]]], float)
    if abs(round(np.linalg.det(M))) != 1:
        return None
    return np.rint(np.linalg.solve(M, ij.T).T)


def _canonical(lat: dict, pts: np.ndarray, board: Board, *, blobs: list[_Blob] | None = None,
               s: np.ndarray | None = None):
    """Map a grown lattice onto board indices, or (None, reason).

    A lattice smaller than the board (plate partly out of view) is mapped when ``s`` and
    ``blobs`` are given and :func:`_partial_offsets` finds the grid's end in view.
    """
    ij = np.array(list(lat.keys()), float)
    idx = np.array(list(lat.values()), int)
    rect = _rectify_lattice(ij)
    if rect is None:
        return None, "degenerate hole grid"
    ij = rect - rect.min(axis=0)
    ni, nj = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    H = _fit_homography(ij, pts[idx])
    if H is None:
        return None, "degenerate hole grid"
    # right-handed: board (x right, y down) -> image (x right, y down) has det J > 0
    c = np.array([[(ni - 1) / 2, (nj - 1) / 2]])
    J = np.column_stack([_apply_h(H, c + [0.5, 0])[0] - _apply_h(H, c - [0.5, 0])[0],
                         _apply_h(H, c + [0, 0.5])[0] - _apply_h(H, c - [0, 0.5])[0]])
    if np.linalg.det(J) < 0:
        ij = ij[:, ::-1].copy()
        ni, nj = nj, ni
    i, j = ij[:, 0], ij[:, 1]
    options = []
    if (ni, nj) == (board.cols, board.rows):
        options += [(i, j), (ni - 1 - i, nj - 1 - j)]
    if (nj, ni) == (board.cols, board.rows):
        options += [(nj - 1 - j, i), (j, ni - 1 - i)]
    if not options:
        if ni >= board.cols and nj >= board.rows or nj >= board.cols and ni >= board.rows:
            return None, (f"found a grid of {max(ni, nj)}x{min(ni, nj)} holes but the board has "
                          f"{board.cols}x{board.rows} (holes per row x per column): check the board spec")
        part = (f"only a {ni}x{nj} part of the {board.cols}x{board.rows} hole grid found "
                f"(board partly out of view, holes missed, or a wrong board spec)")
        if s is None or blobs is None:
            return None, part
        return _canonical_partial(np.column_stack([i, j]), idx, ni, nj, pts, board, blobs, s, part)
    if len(lat) < 0.8 * board.n_points:
        n_view = board.n_points if s is None or blobs is None else _nodes_in_frame(
            np.column_stack([i, j]), idx, ni, nj, pts, blobs, s.shape)
        if len(lat) < 0.8 * n_view:
            return None, f"only {len(lat)} of {board.n_points} holes found"
    best, best_score = None, -np.inf
    for x, y in options:
        Hb = _fit_homography(np.column_stack([x, y]), pts[idx])
        cb = np.array([[(board.cols - 1) / 2, (board.rows - 1) / 2]])
        u = _apply_h(Hb, cb + [0.5, 0])[0] - _apply_h(Hb, cb - [0.5, 0])[0]
        v = _apply_h(Hb, cb + [0, 0.5])[0] - _apply_h(Hb, cb - [0, 0.5])[0]
        # as tofcal.detect.checkerboard.canonical_order: rows along +x, columns along +y
        score = u[0] / (np.linalg.norm(u) + 1e-12) + v[1] / (np.linalg.norm(v) + 1e-12)
        if score > best_score:
            best, best_score = (x, y), score
    x, y = best
    order = -np.ones(board.n_points, int)
    order[(y * board.cols + x).astype(int)] = idx
    return order, ""


def _rotations(board: Board, ni: int, nj: int):
    """Ways a right-handed ni x nj lattice can lie on the board: (name, f(i, j) -> (x, y)
    without offset, extent in x, extent in y); the four turns for a square grid, two for others."""
    out = [("0", lambda i, j: (i, j), ni, nj), ("180", lambda i, j: (ni - 1 - i, nj - 1 - j), ni, nj),
           ("90", lambda i, j: (nj - 1 - j, i), nj, ni), ("270", lambda i, j: (j, ni - 1 - i), nj, ni)]
    return [o for o in out if o[2] <= board.cols and o[3] <= board.rows]


def _nodes_in_frame(ij, idx, ni, nj, pts, blobs: list[_Blob], shape) -> int:
    """How many nodes of an ni x nj lattice (fitted to the assigned blobs by one homography)
    have their hole inside an image of ``shape``; ni * nj when the fit fails."""
    Hl = _fit_homography(np.asarray(ij, float), pts[idx])
    if Hl is None:
        return ni * nj
    gi, gj = np.meshgrid(np.arange(ni), np.arange(nj))
    node_px = _apply_h(Hl, np.column_stack([gi.ravel(), gj.ravel()]).astype(float))
    r_px = 2.0 * np.sqrt(np.median([np.linalg.eigvalsh(blobs[k].cov)[1] for k in idx]))
    h_img, w_img = shape
    return int(np.sum((node_px[:, 0] > r_px) & (node_px[:, 0] < w_img - 1 - r_px)
                      & (node_px[:, 1] > r_px) & (node_px[:, 1] < h_img - 1 - r_px)))


def _canonical_partial(ij, idx, ni, nj, pts, board: Board, blobs: list[_Blob], s, part_msg: str):
    """Board indices for a part of the grid, or (None, reason).

    The turn is chosen as for a whole grid (board +x along image +x, +y along +y). A hole
    board has no markers, so where along a short direction the part sits is known only when
    one end of the grid is seen: one step beyond the last seen row (column) on that side, the
    predicted hole positions are (mostly) in the frame and none shows a hole (plate, or the
    wall beyond the plate edge). The other side must not look like an end too. Anything
    else (both ends, neither end seen) is ambiguous and nothing is labelled.
    """
    n_lat = len(idx)
    if min(ni, nj) < 3 or n_lat < 9:
        return None, part_msg
    # holes expected: the nodes of the part whose hole lies inside the frame (the frame edge
    # may cut a row obliquely)
    n_view = _nodes_in_frame(ij, idx, ni, nj, pts, blobs, s.shape)
    if n_lat < 0.8 * n_view:
        return None, f"only {n_lat} of the {n_view} holes in view of the {ni}x{nj} part found"
    best, best_score = None, -np.inf
    for name, f, ex, ey in _rotations(board, ni, nj):
        x, y = f(ij[:, 0], ij[:, 1])
        Hb = _fit_homography(np.column_stack([x, y]).astype(float), pts[idx])
        if Hb is None:
            continue
        cb = np.array([[(ex - 1) / 2, (ey - 1) / 2]])
        u = _apply_h(Hb, cb + [0.5, 0])[0] - _apply_h(Hb, cb - [0.5, 0])[0]
        v = _apply_h(Hb, cb + [0, 0.5])[0] - _apply_h(Hb, cb - [0, 0.5])[0]
        score = u[0] / (np.linalg.norm(u) + 1e-12) + v[1] / (np.linalg.norm(v) + 1e-12)
        if score > best_score:
            best, best_score = (np.asarray(x), np.asarray(y), ex, ey), score
    if best is None:
        return None, part_msg
    x, y, ex, ey = best
    xy = np.column_stack([x, y]).astype(float)
    cov = {(int(a), int(b)): blobs[k].cov for a, b, k in zip(x, y, idx)}
    offs = []
    for axis, extent, full in ((0, ex, board.cols), (1, ey, board.rows)):
        if extent == full:
            offs.append(0)
            continue
        low = _grid_end(s, xy, pts[idx], cov, axis, -1)
        high = _grid_end(s, xy, pts[idx], cov, axis, extent)
        # one end seen fixes the part; the other side is out of view, or shows holes the
        # blob search missed (the grid goes on there, as it must); both ends seen is wrong
        if low == "end" and high != "end":
            offs.append(0)
        elif high == "end" and low != "end":
            offs.append(full - extent)
        else:
            what = "x (along a row)" if axis == 0 else "y (down a column)"
            return None, (f"{part_msg}; which part is ambiguous in board {what}: the grid's end is "
                          f"not seen on exactly one side")
    bx, by = x + offs[0], y + offs[1]
    order = -np.ones(board.n_points, int)
    order[(by * board.cols + bx).astype(int)] = idx
    return order, ""


def _grid_end(s, xy, img_pts, cov: dict, axis: int, at: int) -> str:
    """What lies one step beyond the seen part at board coordinate ``at`` along ``axis``:
    ``"end"`` (every predicted hole there is in the frame and none looks like a hole),
    ``"out"`` (most leave the frame, and none in it looks like a hole), or ``"unsure"``.

    Positions come from a homography fitted to the three nearest seen rows (columns), so
    lens distortion hardly matters over one step; each is tested with the ellipse of the
    seen hole next to it (:func:`_holeness` relative to that hole's own).
    """
    nearest = xy[:, axis].max() if at > 0 else xy[:, axis].min()
    sel = np.abs(xy[:, axis] - nearest) <= 2
    H = _fit_homography(xy[sel], img_pts[sel]) if sel.sum() >= 4 else None
    if H is None:
        H = _fit_homography(xy, img_pts)
    if H is None:
        return "unsure"
    other = np.unique(xy[:, 1 - axis]).astype(int)
    n_in = n_out = 0
    for o in other:
        nb = (int(nearest), int(o)) if axis == 0 else (int(o), int(nearest))
        if nb not in cov:
            continue
        q = np.array([[at, o]] if axis == 0 else [[o, at]], float)
        c = _apply_h(H, q)[0]
        ref = _holeness(s, img_pts[(xy[:, 0] == nb[0]) & (xy[:, 1] == nb[1])][0], cov[nb])
        h = _holeness(s, c, cov[nb])
        if h is None:
            n_out += 1
            continue
        if ref is None or ref <= 0 or h > 0.3 * ref:
            return "unsure"                 # a hole (missed) or unclear: do not guess
        n_in += 1
    # none of those in the frame is a hole: the grid ends here if most are in the frame
    # (the frame edge may cut the last row's far end), it may go on out of view otherwise
    if n_in >= 2 and n_in > n_out:
        return "end"
    if n_out > 0 and n_out >= n_in:
        return "out"
    return "unsure"


def _holeness(s: np.ndarray, c: np.ndarray, cov: np.ndarray) -> float | None:
    """How much an ellipse (centre c, hole second moments cov) at c looks like a hole in s
    (hole = high): core mean minus the darkest eighth of the ring (1.35-2 radii) around it;
    None when the ring leaves the frame. A hole gives its contrast, plate about 0, the wall
    beyond the plate edge (ring partly wall) 0 or less."""
    h, w = s.shape
    Ci = np.linalg.inv(cov)
    reach = 4.0 * np.sqrt(np.linalg.eigvalsh(cov)[1]) + 1
    x0, x1 = int(np.floor(c[0] - reach)), int(np.ceil(c[0] + reach))
    y0, y1 = int(np.floor(c[1] - reach)), int(np.ceil(c[1] + reach))
    if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
        return None
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    dx, dy = xx - c[0], yy - c[1]
    m = np.sqrt(np.maximum(Ci[0, 0] * dx * dx + 2 * Ci[0, 1] * dx * dy + Ci[1, 1] * dy * dy, 0)) / 2.0
    patch = s[y0:y1 + 1, x0:x1 + 1]
    core = m <= 0.6
    ring = (m >= 1.35) & (m <= 2.0)
    if core.sum() < 1 or ring.sum() < 8:
        return None
    sector = (np.floor((np.arctan2(dy[ring], dx[ring]) + np.pi) / (np.pi / 4)).astype(int)) % 8
    vals = patch[ring]
    levels = [np.median(vals[sector == k]) for k in range(8) if np.any(sector == k)]
    return float(patch[core].mean() - max(levels))


# ----------------------------------------------------------------------------------------
# sub-pixel centres
# ----------------------------------------------------------------------------------------
def _refine_all(s: np.ndarray, blobs: list[_Blob], board: Board, kind: str,
                amp: np.ndarray | None = None, *, edge: bool = False):
    """Soft-membership centroids (then edge fits): (N, 2) centres, (N,) contrast, (N,) bool
    usable, number of holes where the edge fit failed and the centroid was kept, and
    whether the wall level inside the holes was modelled as a plane (IR, decided per view)."""
    rho = board.pitch_mm / (board.hole_diameter_mm / 2.0)
    gap = rho - 2.0                       # edge-to-edge gap between holes, in radii
    win = 1.0 + _WINDOW_GAP_FRACTION[kind] * gap
    ring = (1.0 + 0.3 * gap, 1.0 + 0.65 * gap)
    out = np.zeros((len(blobs), 2))
    contrast = np.zeros(len(blobs))
    ok = np.zeros(len(blobs), bool)
    covs = [b.cov for b in blobs]
    chi2 = np.zeros(len(blobs))
    fallbacks = 0
    for n, b in enumerate(blobs):
        for _ in range(3):
            r_px = 2.0 * np.sqrt(np.linalg.eigvalsh(covs[n])[0])
            w = min(max(win, 1.0 + _WINDOW_MIN_MARGIN_PX / max(r_px, 1e-9)), ring[0])
            res = _soft_centroid(s, b.centre, covs[n], win=w, ring=ring, amp=amp)
            if res is None or kind != "ir":
                break
            # a blob thresholded much smaller (larger) than its hole: windows sized from it
            # would cut the hole (take in plate); re-measure the size from the soft weights
            cov_m = _weighted_cov(s, res[0], covs[n], ring)
            if cov_m is None:
                break
            ratio = (np.linalg.det(cov_m) / np.linalg.det(covs[n])) ** 0.25     # radius ratio
            if 0.85 < ratio < 1.18:
                break
            covs[n] = cov_m
        if res is not None:
            out[n], contrast[n], chi2[n] = res
            ok[n] = True
    # IR: is the wall seen through the holes graded (a bright wall close behind)? Decided
    # for the whole view, where the per-hole gradients add up: sum of chi2 (2 dof each)
    # against its 0.1 % quantile; then every hole's wall level is a plane
    wall_gradient = False
    if kind == "ir" and ok.any():
        from scipy.stats import chi2 as chi2_dist

        n_ok = int(ok.sum())
        wall_gradient = bool(chi2[ok].sum() > chi2_dist.ppf(0.999, 2 * n_ok))
    for n, b in enumerate(blobs):
        if not ok[n]:
            continue
        if wall_gradient:
            r_px = 2.0 * np.sqrt(np.linalg.eigvalsh(covs[n])[0])
            w = min(max(win, 1.0 + _WINDOW_MIN_MARGIN_PX / max(r_px, 1e-9)), ring[0])
            res = _soft_centroid(s, b.centre, covs[n], win=w, ring=ring, amp=amp, hole_plane=True)
            if res is not None:
                out[n], contrast[n] = res[:2]
        if edge:
            c = _edge_fit(s, out[n], covs[n], ring[1], wall_gradient=wall_gradient)
            if c is None:
                fallbacks += 1
            else:
                out[n] = c
    return out, contrast, ok, fallbacks, wall_gradient


def _ellipse_window(shape: tuple[int, ...], c: np.ndarray, cov: np.ndarray, ring: tuple[float, float]):
    """((x0, x1, y0, y1) inclusive pixel bounds, inverse of ``cov``) of the window that holds a
    hole's ellipse out to twice its outer ring, or None when it leaves the image of ``shape``."""
    h, w = shape[:2]
    reach = 2.0 * ring[1] * np.sqrt(np.linalg.eigvalsh(cov)[1]) + 2
    x0, x1 = int(np.floor(c[0] - reach)), int(np.ceil(c[0] + reach))
    y0, y1 = int(np.floor(c[1] - reach)), int(np.ceil(c[1] + reach))
    if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
        return None
    return (x0, x1, y0, y1), np.linalg.inv(cov)


def _weighted_cov(s: np.ndarray, c: np.ndarray, cov: np.ndarray, ring: tuple[float, float]):
    """Second moments (2, 2) of the soft hole membership around c (plate level a plane
    fitted to the ring, hole level the core median, window halfway to the ring), or None."""
    box = _ellipse_window(s.shape, c, cov, ring)
    if box is None:
        return None
    (x0, x1, y0, y1), Ci = box
    patch = s[y0:y1 + 1, x0:x1 + 1]
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(float)
    dx, dy = xx - c[0], yy - c[1]
    m = np.sqrt(np.maximum(Ci[0, 0] * dx * dx + 2 * Ci[0, 1] * dx * dy + Ci[1, 1] * dy * dy, 0)) / 2.0
    rmask, cmask, wmask = (m >= ring[0]) & (m <= ring[1]), m <= 0.5, m <= 0.5 * (1.0 + ring[0])
    if rmask.sum() < 6 or cmask.sum() < 1:
        return None
    A = np.column_stack([np.ones(rmask.sum()), dx[rmask], dy[rmask]])
    coef, *_ = np.linalg.lstsq(A, patch[rmask], rcond=None)
    plate = coef[0] + coef[1] * dx[wmask] + coef[2] * dy[wmask]
    delta = np.median(patch[cmask]) - plate
    if np.median(delta) <= 0:
        return None
    wt = np.clip((patch[wmask] - plate) / np.where(delta > 1e-12, delta, 1e-12), 0.0, 1.0)
    if wt.sum() <= 1.0:
        return None
    d = np.column_stack([dx[wmask], dy[wmask]])
    cw = (wt[:, None] * d).sum(axis=0) / wt.sum()
    d = d - cw
    M = (wt[:, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0) / wt.sum()
    if np.linalg.det(M) <= 0:
        return None
    return M


def _edge_fit(s: np.ndarray, c0: np.ndarray, cov: np.ndarray, reach_r: float, *,
              wall_gradient: bool = False) -> np.ndarray | None:
    """Centre of a least-squares fit of a blurred ellipse to one hole (None if it fails).

    Model, inside ``reach_r`` hole radii: ``I = P + (W - P) Phi(d / sigma)`` with P a plane
    (the plate), W the wall level (with ``wall_gradient`` a plane: a bright wall close
    behind has a gradient that a constant level turns into a centre shift; off by default,
    two more parameters add noise), d the distance to the ellipse edge along the ray from
    the centre and Phi the normal CDF; 10 (12) parameters. The model is point-symmetric about its
    centre, so perspective-free blur and window placement do not bias it; it weighs the edge
    pixels, where the centre information is, instead of the whole window.
    """
    from scipy.optimize import least_squares
    from scipy.special import ndtr

    h, w = s.shape
    Ci = np.linalg.inv(cov)
    reach = 2.0 * reach_r * np.sqrt(np.linalg.eigvalsh(cov)[1]) + 1
    x0, x1 = int(np.floor(c0[0] - reach)), int(np.ceil(c0[0] + reach))
    y0, y1 = int(np.floor(c0[1] - reach)), int(np.ceil(c0[1] + reach))
    if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
        return None
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(float)
    dx, dy = xx - c0[0], yy - c0[1]
    m = np.sqrt(Ci[0, 0] * dx * dx + 2 * Ci[0, 1] * dx * dy + Ci[1, 1] * dy * dy) / 2.0
    sel = m <= reach_r
    X, Y, V = dx[sel], dy[sel], s[y0:y1 + 1, x0:x1 + 1][sel]
    ring = m[sel] >= 0.5 * (1.0 + reach_r)
    if ring.sum() < 6 or (m[sel] <= 0.5).sum() < 1:
        return None
    plate, *_ = np.linalg.lstsq(np.column_stack([np.ones(ring.sum()), X[ring], Y[ring]]), V[ring], rcond=None)
    L = np.linalg.cholesky(Ci / 4.0)
    p0 = np.array([0.0, 0.0, np.log(L[0, 0]), L[1, 0], np.log(L[1, 1]), np.log(0.7),
                   *plate, np.median(V[m[sel] <= 0.5]), 0.0, 0.0])

    def parts(p):
        ex, ey = X - p[0], Y - p[1]
        a, b, c = np.exp(2 * p[2]), np.exp(p[2]) * p[3], p[3] ** 2 + np.exp(2 * p[4])
        rho = np.sqrt(a * ex * ex + 2 * b * ex * ey + c * ey * ey) + 1e-12
        r = np.hypot(ex, ey) + 1e-12
        sig = np.exp(p[5])
        z = r * (1.0 / rho - 1.0) / sig
        P = p[6] + p[7] * X + p[8] * Y
        W = p[9] + p[10] * X + p[11] * Y
        return ex, ey, a, b, c, rho, r, sig, z, P, W

    def resid(p):
        *_, z, P, W = parts(p)
        return P + (W - P) * ndtr(z) - V

    def jac(p):                          # analytic: 3x faster than finite differences
        ex, ey, a, b, c, rho, r, sig, z, P, W = parts(p)
        F = ndtr(z)
        g = (W - P) * np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi) / sig     # df/dd
        dd_dr, dd_drho = 1.0 / rho - 1.0, -r / rho ** 2
        drho_dex, drho_dey = (a * ex + b * ey) / rho, (b * ex + c * ey) / rho
        drho_da, drho_db, drho_dc = ex * ex / (2 * rho), ex * ey / rho, ey * ey / (2 * rho)
        J = np.empty((len(X), 12))
        J[:, 0] = -g * (dd_dr * ex / r + dd_drho * drho_dex)
        J[:, 1] = -g * (dd_dr * ey / r + dd_drho * drho_dey)
        J[:, 2] = g * dd_drho * (drho_da * 2 * a + drho_db * b)
        J[:, 3] = g * dd_drho * (drho_db * np.exp(p[2]) + drho_dc * 2 * p[3])
        J[:, 4] = g * dd_drho * drho_dc * 2 * np.exp(2 * p[4])
        J[:, 5] = -g * sig * z
        J[:, 6] = 1 - F
        J[:, 7] = X * (1 - F)
        J[:, 8] = Y * (1 - F)
        J[:, 9] = F
        J[:, 10] = X * F
        J[:, 11] = Y * F
        return J

    try:
        if wall_gradient:
            fit = least_squares(resid, p0, jac=jac, method="lm", x_scale="jac", max_nfev=400)
        else:                                # the wall plane's slopes held at 0
            fit = least_squares(lambda q: resid(np.r_[q, 0.0, 0.0]), p0[:10],
                                jac=lambda q: jac(np.r_[q, 0.0, 0.0])[:, :10], method="lm",
                                x_scale="jac", max_nfev=400)
    except (ValueError, np.linalg.LinAlgError):
        return None
    shift = fit.x[:2]
    if not fit.success or not np.all(np.isfinite(fit.x)) or np.hypot(*shift) > 0.5 \
            or not 0.05 < np.exp(fit.x[5]) < 5.0:
        return None
    return np.asarray(c0, float) + shift


def _soft_centroid(s: np.ndarray, c0: np.ndarray, cov: np.ndarray, *, win: float,
                   ring: tuple[float, float], amp: np.ndarray | None = None, iterations: int = 4,
                   hole_plane: bool = False):
    """Area centroid of one hole from w = (s - plate) / (hole - plate), plate = local plane.

    cov : (2, 2) second moments of the hole; a filled ellipse has its edge at Mahalanobis
    distance 2. win / ring : window and plate-ring radii in hole radii.
    hole_plane : the hole level a plane fitted to the core instead of the core's median (a
    bright wall close behind the plate has a gradient across a hole).
    Returns (centre, contrast, chi2 of the core's gradient against its noise (2 dof; 0 when
    the core is too small to tell)).
    amp : for depth, the amplitude image of the same sensor. A mixed pixel's depth is the
    amplitude-weighted mean, u = rho f / (1 - f + rho f) with rho = wall / plate amplitude,
    so the covered fraction is f = u / (rho (1 - u) + u), which is linear in area again.
    """
    c = np.asarray(c0, float).copy()
    box = _ellipse_window(s.shape, c, cov, ring)
    if box is None:
        return None
    (x0, x1, y0, y1), Ci = box
    patch = s[y0:y1 + 1, x0:x1 + 1]
    apatch = amp[y0:y1 + 1, x0:x1 + 1] if amp is not None else None
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(float)
    contrast = 0.0
    chi2 = 0.0
    for _ in range(iterations):
        dx, dy = xx - c[0], yy - c[1]
        m = np.sqrt(Ci[0, 0] * dx * dx + 2 * Ci[0, 1] * dx * dy + Ci[1, 1] * dy * dy) / 2.0
        rmask = (m >= ring[0]) & (m <= ring[1])
        cmask = m <= 0.5
        if rmask.sum() < 6 or cmask.sum() < 1:
            return None
        A = np.column_stack([np.ones(rmask.sum()), dx[rmask], dy[rmask]])
        vals = patch[rmask]
        coef, *_ = np.linalg.lstsq(A, vals, rcond=None)
        resid = vals - A @ coef
        mad = np.median(np.abs(resid)) * 1.4826 + 1e-12
        good = np.abs(resid) < 4 * mad
        if good.sum() >= 6:
            coef, *_ = np.linalg.lstsq(A[good], vals[good], rcond=None)
        plate = coef[0] + coef[1] * dx + coef[2] * dy
        hole = np.median(patch[cmask])
        if cmask.sum() >= 12:                # the wall's own gradient inside the hole
            Ac = np.column_stack([np.ones(cmask.sum()), dx[cmask], dy[cmask]])
            hc, *_ = np.linalg.lstsq(Ac, patch[cmask], rcond=None)
            rc = patch[cmask] - Ac @ hc
            var = float(rc @ rc) / max(cmask.sum() - 3, 1) + 1e-24
            N = Ac.T @ Ac
            G = N[1:, 1:] - np.outer(N[1:, 0], N[0, 1:]) / N[0, 0]
            chi2 = float(hc[1:] @ G @ hc[1:]) / var          # the gradient against its noise
            if hole_plane:
                hole = hc[0] + hc[1] * dx + hc[2] * dy
        delta = hole - plate
        if np.median(delta[cmask]) <= 0:
            return None
        wmask = m <= win
        dl = np.where(np.abs(delta[wmask]) > 1e-12, delta[wmask], 1e-12)
        wt = np.clip((patch[wmask] - plate[wmask]) / dl, 0.0, 1.0)
        if apatch is not None:
            wt = _linearize_mixing(wt, apatch, A, rmask, cmask, wmask, dx, dy)
        tot = wt.sum()
        if tot <= 1.0:
            return None
        c_new = np.array([np.sum(wt * xx[wmask]), np.sum(wt * yy[wmask])]) / tot
        if np.linalg.norm(c_new - c0) > 2.0 * np.sqrt(np.linalg.eigvalsh(cov)[1]):
            return None
        done = np.linalg.norm(c_new - c) < 1e-4
        c = c_new
        contrast = float(np.median(delta[cmask]) / (abs(coef[0]) + 1e-12))
        if done:
            break
    return c, contrast, chi2


def _linearize_mixing(u, apatch, A, rmask, cmask, wmask, dx, dy):
    """Depth membership u -> covered fraction f for amplitude-weighted mixed pixels."""
    coef, *_ = np.linalg.lstsq(A, apatch[rmask], rcond=None)
    a_plate = coef[0] + coef[1] * dx[wmask] + coef[2] * dy[wmask]
    a_hole = np.median(apatch[cmask])
    rho = np.clip(a_hole / np.maximum(a_plate, 1e-9), 1e-3, 1.0)
    uc = np.clip(u, 0.0, 1.0)
    f = np.where(u > 0, uc / (rho * (1.0 - uc) + uc), u / rho)
    return np.clip(f, -1.0, 1.0)


# ----------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------
def _fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """(3, 3) least-squares homography src (N, 2) -> dst (N, 2) (cv2.findHomography, all points)."""
    import cv2

    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if len(src) < 4:
        return None
    H, _ = cv2.findHomography(src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), 0)
    if H is None:
        return None
    return H / H[2, 2]


def _apply_h(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(H, float).T
    return p[:, :2] / p[:, 2:3]
