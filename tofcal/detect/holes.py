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
        order, err_msg = _order_grid(blobs, board)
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
    centres, contrast, keep, n_fallback = _refine_all(s, [blobs[i] for i in order[ids_all]], board, kind,
                                                      amp, edge=refine == "edge")
    ids = ids_all[keep]
    centres = centres[keep]
    if len(ids) < max(4, int(np.ceil(0.8 * board.n_points))):
        return fail(f"only {len(ids)} of {board.n_points} holes could be measured "
                    f"(board at the image edge?)", size)
    obj = board.object_points()[ids, :2]
    r = board.hole_diameter_mm / 2.0
    polarity = ("far" if kind == "depth" else "dark") if pol > 0 else "bright"
    quality: dict = {"n_candidates": len(blobs), "n_missing": board.n_points - len(ids),
                     "contrast": float(np.median(contrast[keep])), "polarity": polarity,
                     "channel": channel, "edge_fit_fallbacks": n_fallback,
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
    mask = (r8 > t).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs: list[_Blob] = []
    sy, sx = h / gh, w / gw
    for i in range(1, n):
        x0, y0, bw, bh, area = stats[i]
        if area < _MIN_AREA_PX or x0 == 0 or y0 == 0 or x0 + bw >= gw or y0 + bh >= gh:
            continue
        if area > 0.05 * gh * gw:
            continue
        ys, xs = np.nonzero(lab[y0:y0 + bh, x0:x0 + bw] == i)
        xs = xs + x0
        ys = ys + y0
        c = np.array([xs.mean(), ys.mean()])
        d = np.column_stack([xs, ys]) - c
        cov = d.T @ d / area + np.eye(2) / 12.0
        det = np.linalg.det(cov)
        if det <= 0:
            continue
        fill = area / (4 * np.pi * np.sqrt(det))    # 1 for a filled ellipse
        ev = np.linalg.eigvalsh(cov)
        if not 0.7 < fill < 1.25 or ev[1] > 25 * ev[0]:
            continue
        contrast, snr = _ring_contrast(g, c, cov, lab == i if area > 400 else None, xs, ys)
        if not contrast > 0:
            continue
        # back to original px (pixel-centre convention: x = (x_w + 0.5) * s - 0.5)
        c0 = np.array([(c[0] + 0.5) * sx - 0.5, (c[1] + 0.5) * sy - 0.5])
        S = np.diag([sx, sy])
        blobs.append(_Blob(c0, S @ cov @ S, float(area * sx * sy), contrast, snr))
    return _drop_faint(blobs)


def _ring_contrast(g: np.ndarray, c: np.ndarray, cov: np.ndarray, _mask, xs: np.ndarray,
                   ys: np.ndarray) -> tuple[float, float]:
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
        return 0.0, 0.0
    vals = g[y0:y1 + 1, x0:x1 + 1][ring]
    core = g[ys, xs]
    level = float(np.median(vals))
    contrast = level - float(core.mean())
    sector = (np.floor((np.arctan2(dy[ring], dx[ring]) + np.pi) / (np.pi / 4)).astype(int)) % 8
    for k in range(8):
        sv = vals[sector == k]
        if len(sv) and np.median(sv) - core.mean() < 0.3 * contrast:
            return 0.0, 0.0                     # not surrounded by plate on every side
    noise = 1.4826 * float(np.median(np.abs(vals - level))) + 1e-6
    return contrast, contrast / (noise / np.sqrt(len(core)))


_MIN_SNR = 10.0            # see _ring_contrast: noise dips reach ~5, the faintest holes ~20
_MIN_CONTRAST_SHARE = 0.25  # of the median contrast of the significant blobs


def _drop_faint(blobs: list[_Blob]) -> list[_Blob]:
    """Blobs that stand out of the noise and are not much fainter than the typical one."""
    strong = [b for b in blobs if b.snr >= _MIN_SNR]
    if not strong:
        return []
    ref = float(np.median([b.contrast for b in strong]))
    return [b for b in strong if b.contrast >= _MIN_CONTRAST_SHARE * ref]


# ----------------------------------------------------------------------------------------
# grid ordering
# ----------------------------------------------------------------------------------------
def _order_grid(blobs: list[_Blob], board: Board) -> tuple[np.ndarray | None, str]:
    """Board hole index -> blob index ((N,) int, -1 where missing), or (None, reason)."""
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
        order, msg = _canonical(lat, pts, board)
        if order is not None:
            if best is None or np.sum(order >= 0) > np.sum(best >= 0):
                best = order
            if np.all(best >= 0):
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


def _canonical(lat: dict, pts: np.ndarray, board: Board):
    """Map a grown lattice onto board indices, or (None, reason)."""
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
        return None, (f"only a {ni}x{nj} part of the {board.cols}x{board.rows} hole grid found "
                      f"(board partly out of view, holes missed, or a wrong board spec)")
    if len(lat) < 0.8 * board.n_points:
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


# ----------------------------------------------------------------------------------------
# sub-pixel centres
# ----------------------------------------------------------------------------------------
def _refine_all(s: np.ndarray, blobs: list[_Blob], board: Board, kind: str,
                amp: np.ndarray | None = None, *, edge: bool = False):
    """Soft-membership centroids (then edge fits): (N, 2) centres, (N,) contrast, (N,) bool
    usable, number of holes where the edge fit failed and the centroid was kept."""
    rho = board.pitch_mm / (board.hole_diameter_mm / 2.0)
    gap = rho - 2.0                       # edge-to-edge gap between holes, in radii
    win = 1.0 + _WINDOW_GAP_FRACTION[kind] * gap
    ring = (1.0 + 0.3 * gap, 1.0 + 0.65 * gap)
    out = np.zeros((len(blobs), 2))
    contrast = np.zeros(len(blobs))
    ok = np.zeros(len(blobs), bool)
    fallbacks = 0
    for n, b in enumerate(blobs):
        r_px = 2.0 * np.sqrt(np.linalg.eigvalsh(b.cov)[0])
        w = min(max(win, 1.0 + _WINDOW_MIN_MARGIN_PX / max(r_px, 1e-9)), ring[0])
        res = _soft_centroid(s, b.centre, b.cov, win=w, ring=ring, amp=amp, hole_plane=kind == "ir")
        if res is not None:
            out[n], contrast[n] = res
            ok[n] = True
            if edge:
                c = _edge_fit(s, out[n], b.cov, ring[1])
                if c is None:
                    fallbacks += 1
                else:
                    out[n] = c
    return out, contrast, ok, fallbacks


def _edge_fit(s: np.ndarray, c0: np.ndarray, cov: np.ndarray, reach_r: float) -> np.ndarray | None:
    """Centre of a least-squares fit of a blurred ellipse to one hole (None if it fails).

    Model, inside ``reach_r`` hole radii: ``I = P + (W - P) Phi(d / sigma)`` with P a plane
    (the plate), W a plane (the wall seen through the hole: a bright wall close behind has
    a gradient that a constant level turns into a centre shift), d the distance to the
    ellipse edge along the ray from the centre and Phi the normal CDF; 12 parameters. The model is point-symmetric about its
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
        fit = least_squares(resid, p0, jac=jac, method="lm", x_scale="jac", max_nfev=400)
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
    hole_plane : the hole level a plane fitted to the core (IR: a bright wall close behind
    the plate has a gradient across a hole) instead of the core's median.
    amp : for depth, the amplitude image of the same sensor. A mixed pixel's depth is the
    amplitude-weighted mean, u = rho f / (1 - f + rho f) with rho = wall / plate amplitude,
    so the covered fraction is f = u / (rho (1 - u) + u), which is linear in area again.
    """
    h, w = s.shape
    c = np.asarray(c0, float).copy()
    Ci = np.linalg.inv(cov)
    reach = 2.0 * ring[1] * np.sqrt(np.linalg.eigvalsh(cov)[1]) + 2
    x0, x1 = int(np.floor(c[0] - reach)), int(np.ceil(c[0] + reach))
    y0, y1 = int(np.floor(c[1] - reach)), int(np.ceil(c[1] + reach))
    if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
        return None
    patch = s[y0:y1 + 1, x0:x1 + 1]
    apatch = amp[y0:y1 + 1, x0:x1 + 1] if amp is not None else None
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(float)
    contrast = 0.0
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
        if hole_plane and cmask.sum() >= 12:   # the wall's own gradient inside the hole
            Ac = np.column_stack([np.ones(cmask.sum()), dx[cmask], dy[cmask]])
            hc, *_ = np.linalg.lstsq(Ac, patch[cmask], rcond=None)
            hole = hc[0] + hc[1] * dx + hc[2] * dy
        else:
            hole = np.median(patch[cmask])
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
    return c, contrast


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
