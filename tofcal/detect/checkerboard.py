"""Checkerboard detection in RGB and ToF IR images (docs/detection.md).

Pipeline, for one image:

1. **Prepare.** Colour -> grey. IR (and any 16-bit / float image) -> 8-bit by a percentile
   stretch (:func:`tofcal.enhance.enhance_ir`); all-zero, constant or saturated IR gives an
   undetected :class:`~tofcal.detect.Detection` with a one-line error.
2. **Find the grid** with ``cv2.findChessboardCornersSB`` (EXHAUSTIVE | NORMALIZE_IMAGE)
   through a list of attempts (:func:`grid_attempts`): the global stretch or a local
   contrast normalisation (:func:`local_contrast`), on resampled copies -- low-resolution
   IR upsampled 2-3x, large RGB downscaled to about 1280 px (``fast_large``, images above
   2 MP) so the grid search costs the same on a 12 MP image as on a 1 MP one. Fallback:
   the classic ``findChessboardCorners`` + ``cornerSubPix``. Corners are mapped back to the
   original image exactly, ``u = (u' + 0.5) / f - 0.5`` (docs/conventions.md).
3. **Canonical order** (:func:`canonical_order`): the grid is reordered so that the id of a
   physical corner does not depend on which way the detector walked the grid.
4. **Refine every corner on the original pixels** (:func:`refine_saddle`): a least-squares
   fit of a blurred two-line saddle model ``m + g.d + (A + a.d) erf(d1/s) erf(d2/s)`` in a
   window around each corner. The model is point-symmetric about the corner, so it has no
   first-order bias from perspective, blur or window placement; measured on rendered
   images it removes most of the pull toward the board centre that SB shows in
   low-resolution IR. ``refine="none"`` keeps the detector's corners (SB with ACCURACY).

When the board is not found, other corner counts are tried to catch a spec that counts
squares instead of inner corners, and the error says so.
"""

from __future__ import annotations

import time
from typing import Any, Iterator

import numpy as np

from . import Detection
from ..board import Board
from ..errors import InputError

FAST_LARGE_PIXELS = 2_000_000     # images above this are searched on a downscaled copy
FAST_LARGE_TARGET = 1280          # ... whose longer side is about this many px
IR_UPSAMPLE_MAX_WIDTH = 640       # IR up to twice this width is tried at 1-2x
IR_UPSAMPLE = 3                   # IR up to 400 px wide: the stretch is searched at 3x
IR_QUICK_MIN_WIDTH = 200          # IR wider than this (up to 400 px) starts with the quick SB at 2x
RGB_SMALL_UPSAMPLE = 2            # second attempt for small images (<= 640 px wide)
MIN_ALTERNATION = 0.9             # cell_alternation below this: a grid laid across the squares
GRID_RESIDUAL_FRAC = 0.1          # a corner this far (x spacing) from its neighbours' prediction is off
HALF_FIRST_SIDE = 1200            # images with a longer side from this (up to FAST_LARGE) try 0.5x first
WINDOW_FRACTION = 0.8             # refinement window radius / nearest-corner spacing
WINDOW_MAX_PX = 15.0              # ... capped (grown to 5 sigma for blurred images)
WINDOW_SHAPE = "auto"             # "disc", "block" (the 2x2-square block), "auto": block for IR
WEIGHT_POWER = 1.0               # window weights (1 - r^2/R^2)^p
BLOCK_MARGIN_SIGMA = 2.5         # block windows stay this many fitted sigma from the next edges
BLOCK_WEIGHT_POWER = 0.25        # block weights ((1 - a^2)(1 - b^2))^(p/2): nearly flat (docs/detection.md)
SATURATED_MIN_FRACTION = 0.002   # IR with this share at the top code also gets the saturation-aware attempts


# --- image preparation ------------------------------------------------------------------

def _grey(image: np.ndarray, source: str) -> np.ndarray:
    import cv2

    a = np.asarray(image)
    if a.size == 0:
        raise InputError(f"{source}: image has no pixels")
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[:, :, :3]
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 3 and a.shape[2] == 3:
        if a.dtype not in (np.uint8, np.uint16, np.float32):
            a = a.astype(np.float32)
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY)
    if a.ndim != 2:
        raise InputError(f"{source}: expected a grey or colour image, got shape {a.shape}")
    if a.dtype.kind not in "uif" or a.dtype == np.bool_:
        raise InputError(f"{source}: unsupported dtype {a.dtype}")
    if min(a.shape) < 8:
        raise InputError(f"{source}: image {a.shape[1]}x{a.shape[0]} is too small")
    return a


def prepare_image(image: np.ndarray, *, camera: str, source: str = "image",
                  enhance: str = "percentile") -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(grey, grey8, stats): the grey original (any dtype, for refinement) and an 8-bit copy
    for the detectors. IR and non-8-bit images are stretched with :func:`enhance_ir`."""
    from ..enhance import enhance_ir

    g = _grey(image, source)
    stats: dict[str, Any] = {}
    if camera == "ir" or g.dtype != np.uint8:
        res = enhance_ir(g, method=enhance, source=source)
        stats = {"range_used_before": res.stats["range_used_before"],
                 "saturated_fraction": res.stats["saturated_fraction"],
                 "nosignal_fraction": res.stats["nosignal_fraction"]}
        g8 = res.image8
    else:
        if int(g.max()) == int(g.min()):
            raise InputError(f"{source}: image is constant ({int(g.max())}): no board can be seen")
        g8 = g
    return g, g8, stats


def _resample(img8: np.ndarray, f: float) -> np.ndarray:
    import cv2

    if f == 1.0:
        return img8
    h, w = img8.shape
    size = (max(1, int(round(w * f))), max(1, int(round(h * f))))
    interp = cv2.INTER_CUBIC if f > 1 else cv2.INTER_AREA
    return cv2.resize(img8, size, interpolation=interp)


def _scale_of(img8: np.ndarray, small: np.ndarray) -> tuple[float, float]:
    """Exact per-axis factors of a resize (sizes are rounded)."""
    return small.shape[1] / img8.shape[1], small.shape[0] / img8.shape[0]


def original_from_resampled(pts: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Map (N, 2) px in an image resampled by (fx, fy) back: u = (u' + 0.5) / f - 0.5."""
    p = np.asarray(pts, float).reshape(-1, 2)
    return np.column_stack([(p[:, 0] + 0.5) / fx - 0.5, (p[:, 1] + 0.5) / fy - 0.5])


# --- grid finding -------------------------------------------------------------------------

def _find_sb(img8: np.ndarray, size: tuple[int, int], *, accuracy: bool, exhaustive: bool = True):
    import cv2

    flags = cv2.CALIB_CB_NORMALIZE_IMAGE
    if exhaustive:
        flags |= cv2.CALIB_CB_EXHAUSTIVE
    if accuracy:
        flags |= cv2.CALIB_CB_ACCURACY
    # SB samples with OpenCV's global RNG: without a fixed seed the same image can give a
    # different grid depending on what ran before in the process (seen on primesense 0013,
    # where two boards are in view). A fixed seed makes detection reproducible.
    cv2.setRNGSeed(0x7f4a)
    ok, c = cv2.findChessboardCornersSB(img8, size, flags=flags)
    return c.reshape(-1, 2).astype(float) if ok and c is not None else None


def _find_classic(img8: np.ndarray, size: tuple[int, int], *, fast_check: bool = False):
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    if fast_check:
        flags |= cv2.CALIB_CB_FAST_CHECK
    ok, c = cv2.findChessboardCorners(img8, size, flags=flags)
    if not ok or c is None:
        return None
    c = c.reshape(-1, 2).astype(float)
    sp = _spacing(c, size[0], size[1])
    r = int(np.clip(np.floor(0.4 * np.median(sp)), 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    c32 = c.astype(np.float32).reshape(-1, 1, 2)
    cv2.cornerSubPix(img8, c32, (r, r), (-1, -1), crit)
    return c32.reshape(-1, 2).astype(float)


def local_contrast(img8: np.ndarray, sigma_px: float, *, saturated: np.ndarray | None = None) -> np.ndarray:
    """Local contrast normalisation: (I - local mean) / local std, Gaussian windows of
    ``sigma_px``, back to uint8 around 128. Makes a small, dark or unevenly lit board as
    contrasty as the rest (a fallback for the grid search only; refinement uses the
    original pixels).

    saturated : optional (h, w) bool, the pixels clipped at the sensor's top code. They are
    left out of the local mean and std (normalised convolution) and drawn white (z = +3):
    next to a saturated wall the unclipped squares keep their own contrast instead of being
    measured against the wall (issue 16, docs/detection.md)."""
    import cv2

    if saturated is None or not saturated.any():
        a = img8.astype(np.float32)
        m = cv2.GaussianBlur(a, (0, 0), sigma_px)
        d = a - m
        sd = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma_px))
        z = d / (sd + 0.05 * float(sd.mean()) + 1e-6)
        return np.clip(z * 50.0 + 128.0, 0, 255).astype(np.uint8)
    sat = np.asarray(saturated, bool)
    ok = ~sat
    if not ok.any():
        return np.full(img8.shape, 255, np.uint8)
    a = img8.astype(np.float32)
    lo, hi = (float(v) for v in np.percentile(a[ok], [0.5, 99.5]))
    a = np.clip((a - lo) * (255.0 / max(hi - lo, 1.0)), 0.0, 255.0)  # the unclipped range
    wt = ok.astype(np.float32)
    ws = cv2.GaussianBlur(wt, (0, 0), sigma_px) + 1e-6
    m = cv2.GaussianBlur(a * wt, (0, 0), sigma_px) / ws
    d = a - m
    sd = np.sqrt(cv2.GaussianBlur(d * d * wt, (0, 0), sigma_px) / ws)
    z = d / (sd + 0.05 * float(sd[ok].mean()) + 1e-6)
    z[sat] = 3.0
    return np.clip(z * 50.0 + 128.0, 0, 255).astype(np.uint8)


def grid_attempts(w: int, h: int, camera: str, upsample: float | None,
                  fast_large: bool | None, *, half_first: bool = True) -> list[tuple[str, str, float]]:
    """The grid-search attempts, in order: (detector "sb"|"sbq"|"classic", preparation
    "stretch"|"lcn"|"lcn2", resampling factor). The first that finds the board wins.
    "sbq" is SB without CALIB_CB_EXHAUSTIVE (quicker; where it finds nothing, the exhaustive
    attempts that follow still run).

    Measured (docs/detection.md): on real dark IR, local contrast normalisation ("lcn")
    at 1-2x finds boards a global stretch misses (digua-tof-rgb 9/9 against 1/9,
    poveryang-tof100 15/15 against 10/15); low-resolution IR is upsampled 2-3x.
    320x240-class IR (IR_QUICK_MIN_WIDTH < w <= 400) starts with the quick SB on lcn at 2x:
    there it gave the exhaustive search's grid to the last bit (default synth, seeds 0-2: 59
    of 60 views, the 60th fell through to the exhaustive lcn@2x) in 0.85x the time. At
    160x120 it is not used: there it found a different grid in 1 of 20 views.
    ``half_first``: RGB of HALF_FIRST_SIDE px or more is searched at 0.5x first (the saddle
    refinement then works at full resolution; without it, ``refine="none"``, the corners are
    the detector's, so the search starts at full size).
    """
    if upsample is not None:
        f = float(upsample)
        return [("sb", "stretch", f), ("sb", "lcn", f), ("sb", "lcn2", f), ("classic", "stretch", f)]
    big = w * h > FAST_LARGE_PIXELS
    if fast_large is None:
        fast_large = big
    if fast_large and big:
        f = FAST_LARGE_TARGET / max(w, h)
        return [("sb", "stretch", f), ("sb", "lcn", f), ("sb", "stretch", 2 * f), ("sb", "lcn2", f),
                ("classic", "stretch", f)]
    if camera == "ir" and w <= 400:
        out = [("sb", "lcn", 2.0), ("sb", "stretch", float(IR_UPSAMPLE)), ("sb", "lcn", 1.0),
               ("sb", "stretch", 1.0)]
        if w > IR_QUICK_MIN_WIDTH:
            out.insert(0, ("sbq", "lcn", 2.0))
        if w <= 200:
            out.append(("sb", "stretch", 4.0))
        return out + [("sb", "lcn", float(IR_UPSAMPLE)), ("classic", "stretch", float(IR_UPSAMPLE)),
                      ("classic", "stretch", 1.0)]
    if camera == "ir" and w <= 2 * IR_UPSAMPLE_MAX_WIDTH:
        return [("sb", "lcn", 1.0), ("sb", "stretch", 1.0), ("sb", "lcn", 2.0), ("sb", "stretch", 2.0),
                ("sb", "lcn2", 1.0), ("classic", "stretch", 2.0), ("classic", "stretch", 1.0)]
    out = [("sb", "stretch", 1.0), ("sb", "lcn", 1.0), ("sb", "lcn2", 1.0)]
    if half_first and max(w, h) >= HALF_FIRST_SIDE:
        # SB at half size is 5x faster (1280x960: 0.023 vs 0.114 s, 60/60 found on the
        # default synth); the refinement runs on the full-resolution pixels anyway
        out.insert(0, ("sb", "stretch", 0.5))
    if w <= 640:
        out += [("sb", "stretch", float(RGB_SMALL_UPSAMPLE)), ("classic", "stretch", float(RGB_SMALL_UPSAMPLE))]
    return out + [("classic", "stretch", 1.0), ("classic", "lcn", 1.0)]


def _lcn_sigma(h: int, prep: str) -> float:
    s = max(3.0, h / 60.0)
    return 2.0 * s if prep == "lcn2" else s


def _prepared(cache: dict[str, np.ndarray], img8: np.ndarray, prep: str,
              saturated: np.ndarray | None = None) -> np.ndarray:
    """``img8`` as an attempt's preparation needs it ("stretch": itself, in ``cache`` from the
    start; "lcn", "lcn2": :func:`local_contrast`; "lcnsat": with the ``saturated`` pixels left
    out), made once per preparation and kept in ``cache``."""
    if prep not in cache:
        cache[prep] = local_contrast(img8, _lcn_sigma(img8.shape[0], prep),
                                     saturated=saturated if prep == "lcnsat" else None)
    return cache[prep]


def _side_alternation(img8: np.ndarray, H: np.ndarray, cs: np.ndarray, rs: np.ndarray) -> float | None:
    """|mean of parity-signed intensity| at square centres (grid units), sampled on a small
    cross inside each square; None when a sample falls outside the image."""
    import cv2

    offs = np.array([[0, 0], [0.15, 0], [-0.15, 0], [0, 0.15], [0, -0.15]])
    g = np.stack([np.repeat(cs, len(offs)) + np.tile(offs[:, 0], len(cs)),
                  np.repeat(rs, len(offs)) + np.tile(offs[:, 1], len(rs))], axis=1)
    px = cv2.perspectiveTransform(g.reshape(-1, 1, 2), H).reshape(-1, 2)
    h, w = img8.shape[:2]
    if np.any(px < 0) or np.any(px[:, 0] > w - 1) or np.any(px[:, 1] > h - 1):
        return None
    img = img8 if img8.dtype == np.float32 else img8.astype(np.float32)
    vals = cv2.remap(img, px[:, 0:1].astype(np.float32).reshape(-1, 1),
                     px[:, 1:2].astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR).reshape(len(cs), len(offs))
    sign = np.where((np.floor(cs) + np.floor(rs)) % 2 == 0, 1.0, -1.0)
    v = vals.mean(axis=1)
    # each square against the mean of its two neighbours: an alternating pattern gives
    # +-2A whatever the illumination gradient along the side (vignetting, IR fall-off)
    d = v[1:-1] - 0.5 * (v[:-2] + v[2:])
    s = sign[1:-1]
    amp = float(np.mean(s * d)) / 2.0
    # a checker pattern alternates square by square; a background that only correlates
    # with the parity by chance does not (one odd square in 4-5 allowed: blur, vignetting)
    agree = float(np.mean(s * d * np.sign(amp) > 0)) if amp != 0 else 0.0
    return abs(amp) if agree >= 0.75 else 0.0


def grid_continues(img8: np.ndarray, corners: np.ndarray, cols: int, rows: int, *,
                   ratio: float = 0.5) -> bool:
    """True when the detected grid is not the board: the checker pattern goes on past it on
    some side (part of a larger board in view), or its own border squares do not alternate
    on some side (a lattice that is not laid on the squares).

    The ring of squares just outside the inner corners is the board's own border row and
    alternates; one square further out a real board has its plain margin. A side counts as
    continuing when the alternation there is above ``ratio`` times the border row's.
    Sides that leave the image are not judged.
    """
    import cv2

    k = np.arange(cols * rows)
    grid = np.stack([k % cols, k // cols], axis=1).astype(np.float64)
    H, _ = cv2.findHomography(grid, np.asarray(corners, np.float64).reshape(-1, 2))
    if H is None:
        return False
    cidx = np.arange(-1, cols) + 0.5
    ridx = np.arange(-1, rows) + 0.5
    sides = [  # (border row, one square further out)
        ((cidx, np.full_like(cidx, -0.5)), (cidx, np.full_like(cidx, -1.5))),
        ((cidx, np.full_like(cidx, rows - 0.5)), (cidx, np.full_like(cidx, rows + 0.5))),
        ((np.full_like(ridx, -0.5), ridx), (np.full_like(ridx, -1.5), ridx)),
        ((np.full_like(ridx, cols - 0.5), ridx), (np.full_like(ridx, cols + 0.5), ridx)),
    ]
    judged = flat = 0
    img8 = img8.astype(np.float32)  # once for the up to 8 samplings below
    for (bc, br), (oc, orr) in sides:
        a_border = _side_alternation(img8, H, bc, br)
        if a_border is None:
            continue
        judged += 1
        if a_border < 5.0:
            flat += 1  # the board's own border squares do not alternate there
            continue
        a_out = _side_alternation(img8, H, oc, orr)
        if a_out is not None and a_out > ratio * a_border:
            return True
    # a grid whose own border squares do not alternate on some side is not laid on the
    # squares (e.g. a lattice over a finer board in view, primesense 0016)
    return flat > 0


def cell_alternation(img8: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> float:
    """Fraction of neighbouring grid cells whose brightness order follows the checker parity.

    The image is sampled at the centre of each cell of the detected grid (the mean of its four
    corners); on a grid laid on the squares every horizontal and vertical pair of cells is
    one black, one white: 1.0 on every real view measured (bouguet, digua RGB and IR,
    poveryang IR, primesense). A grid a detector laid across the squares (a wrong spec:
    poveryang's 5x4 board searched as 4x3) scores 0.57-0.86.
    """
    import cv2

    G = np.asarray(corners, np.float64).reshape(rows, cols, 2)
    C = 0.25 * (G[:-1, :-1] + G[1:, :-1] + G[:-1, 1:] + G[1:, 1:]).reshape(-1, 1, 2).astype(np.float32)
    I = cv2.remap(img8.astype(np.float32), C[..., 0], C[..., 1], cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).reshape(rows - 1, cols - 1)
    i, j = np.mgrid[0:rows - 1, 0:cols - 1]
    par = np.where((i + j) % 2 == 0, 1.0, -1.0)
    d = np.concatenate([((I[:, 1:] - I[:, :-1]) * par[:, :-1]).ravel(),
                        ((I[1:, :] - I[:-1, :]) * par[:-1, :]).ravel()])
    if not len(d):
        return 1.0
    polarity = 1.0 if np.median(d) >= 0 else -1.0
    return float(np.mean(d * polarity > 0))


def _mask_grid(img8: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """A copy of img8 with the detected grid (grown by one square) painted mid-grey."""
    import cv2

    k = np.arange(cols * rows)
    grid = np.stack([k % cols, k // cols], axis=1).astype(np.float64)
    H, _ = cv2.findHomography(grid, np.asarray(corners, np.float64).reshape(-1, 2))
    quad = np.array([[-1.5, -1.5], [cols + 0.5, -1.5], [cols + 0.5, rows + 0.5], [-1.5, rows + 0.5]])
    poly = cv2.perspectiveTransform(quad.reshape(-1, 1, 2), H).reshape(-1, 2)
    out = img8.copy()
    cv2.fillConvexPoly(out, np.round(poly).astype(np.int32), int(np.median(img8)))
    return out


def _inside(pts: np.ndarray, shape: tuple[int, ...]) -> bool:
    h, w = shape[:2]
    p = np.asarray(pts, float).reshape(-1, 2)
    return bool(np.all((p >= -0.5) & (p <= np.array([w - 0.5, h - 0.5]))))


def saturated_attempts(w: int, saturated_fraction: float) -> list[tuple[str, str, float]]:
    """The attempts added after all others for IR with a saturated hot spot (at least
    SATURATED_MIN_FRACTION of the pixels at the top code): SB on the saturation-aware local
    contrast normalisation (:func:`local_contrast` with the clipped pixels masked), at 3x and
    2x for IR up to 400 px wide, else at 1x and 2x. Last, so a board found before is found
    as before (measured in docs/robustness.md, "Hard real images")."""
    if saturated_fraction < SATURATED_MIN_FRACTION:
        return []
    fs = (float(IR_UPSAMPLE), 2.0) if w <= 400 else (1.0, 2.0)
    return [("sb", "lcnsat", f) for f in fs]


def find_grid(img8: np.ndarray, board: Board, *, attempts: list[tuple[str, str, float]],
              accuracy: bool = False, max_masks: int = 3,
              saturated: np.ndarray | None = None) -> tuple[np.ndarray | None, str, float, str]:
    """Search the grid with each attempt of :func:`grid_attempts` until one succeeds.

    A grid with a corner off the image or whose cells do not alternate black / white
    (:func:`cell_alternation` < MIN_ALTERNATION: laid across the squares) is not the board:
    the next attempt runs. A grid that is part of a larger checker pattern
    (:func:`grid_continues`: a second, bigger board in view) is not the board either: it is
    painted out and the search goes on, at most ``max_masks`` times.

    saturated : (h, w) bool, the clipped pixels of the original, for the "lcnsat" attempts.
    Returns (corners (N, 2) px in img8 coordinates, detector order; method; the scale;
    the preparation) or (None, "", 0, "") when nothing was found.
    """
    size = board.pattern_size
    for _ in range(max_masks + 1):
        prepared: dict[str, np.ndarray] = {"stretch": img8}
        classic_tried = False
        rejected = None
        for kind, prep, f in attempts:
            small = _resample(_prepared(prepared, img8, prep, saturated), f)
            if kind in ("sb", "sbq"):
                c = _find_sb(small, size, accuracy=accuracy, exhaustive=(kind == "sb"))
            else:  # later classic attempts first check quickly that a board is there at all
                c = _find_classic(small, size, fast_check=classic_tried)
                classic_tried = True
            if c is not None:
                fx, fy = _scale_of(img8, small)
                pts = original_from_resampled(c, fx, fy)
                if not _inside(pts, img8.shape) or cell_alternation(img8, pts, board.cols, board.rows) < MIN_ALTERNATION:
                    continue  # not laid on the squares (or off the image): not the board
                if grid_continues(img8, pts, board.cols, board.rows):
                    rejected = pts
                    break
                name = kind if prep == "stretch" else f"{kind}-{prep}"
                return pts, _method(name, f), f, prep
        if rejected is None:
            break
        img8 = _mask_grid(img8, rejected, board.cols, board.rows)
    return None, "", 0.0, ""


PARTIAL_MIN_POINTS = 9           # a partial grid needs at least this many corners (3x3)


def find_partial_grid(img8: np.ndarray, board: Board, *, attempts: list[tuple[str, str, float]],
                      saturated: np.ndarray | None = None) -> Iterator[tuple[np.ndarray, tuple[int, int], str, float, str]]:
    """Parts of the board in view, one at a time (a generator):
    ``cv2.findChessboardCornersSBWithMeta`` with CALIB_CB_LARGER on each SB
    preparation and scale of ``attempts``, with the minimum sizes (board cols x 3),
    (3 x board rows), 3x3 in turn (a grown 3x3 alone often stops at 3x3; the first size that
    finds a grid ends the search on that preparation, so the larger parts come first). Only
    grids whose cells alternate and that lie in the image, each grid once.

    Yields (corners (n, 2) px, row-major over the grid, (grid cols, grid rows), method,
    scale, preparation)."""
    import cv2

    prepared: dict[str, np.ndarray] = {"stretch": img8}
    found: list[tuple[np.ndarray, tuple[int, int], str, float, str]] = []
    seen = set()
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_LARGER
    # minimum sizes: a whole side of the board by 3 (a board cut across one axis), then 3x3
    mins = list(dict.fromkeys([(board.cols, 3), (3, board.rows), (3, 3)]))
    for kind, prep, f in attempts:
        if kind != "sb" or (prep, f) in seen:
            continue
        seen.add((prep, f))
        small = _resample(_prepared(prepared, img8, prep, saturated), f)
        for size in mins:
            cv2.setRNGSeed(0x7f4a)
            ok, c, meta = cv2.findChessboardCornersSBWithMeta(small, size, flags)
            if not ok or c is None or meta is None:
                continue
            gr, gc = int(meta.shape[0]), int(meta.shape[1])
            if gr * gc != len(c) or len(c) < PARTIAL_MIN_POINTS:
                continue
            fx, fy = _scale_of(img8, small)
            pts = original_from_resampled(c.reshape(-1, 2), fx, fy)
            if not _inside(pts, img8.shape) or cell_alternation(img8, pts, gc, gr) < MIN_ALTERNATION:
                continue
            if not any(len(q) == len(pts) and np.abs(np.sort(q, 0) - np.sort(pts, 0)).max() < 1.0
                       for q, *_ in found):
                name = "sb-partial" if prep == "stretch" else f"sb-partial-{prep}"
                found.append((pts, (gc, gr), _method(name, f), f, prep))
                yield found[-1]
            break


def _corners_in_view(points: np.ndarray, ids: np.ndarray, board: Board, shape: tuple[int, ...]) -> int:
    """How many of the board's corners lie in the image, by an affine fit of a placed part
    (board grid -> px; a homography extrapolated from a few rows was seen 3x off)."""
    ids = np.asarray(ids)
    A = np.column_stack([ids % board.cols, ids // board.cols, np.ones(len(ids))]).astype(np.float64)
    M, *_ = np.linalg.lstsq(A, np.asarray(points, np.float64).reshape(-1, 2), rcond=None)
    k = np.arange(board.n_points)
    px = np.column_stack([k % board.cols, k // board.cols, np.ones(board.n_points)]) @ M
    h, w = shape[:2]
    return int(np.sum((px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)))


def _grid_ends(img8: np.ndarray, G: np.ndarray, *, ratio: float = 0.5,
               saturated: np.ndarray | None = None) -> dict[str, str]:
    """What lies past each side of a (rows, cols, 2) grid: ``"end"`` where the board's
    pattern visibly ends (the square row just outside the corners alternates -- the board's
    own outer squares -- and the row one further out, inside the image, does not: the plain
    margin), ``"open"`` where those rows leave the image (the board may go on out of view),
    ``""`` otherwise (inside the image, and not the board's end). Where the two rows touch a
    (nearly) clipped pixel (``saturated``, (h, w) bool) the side is not an end either:
    clipping flattens squares as well as a margin. Keys "c-",
    "c+", "r-", "r+" (before the first / after the last column, before the first / after the
    last row)."""
    import cv2

    rows, cols = G.shape[:2]
    k = np.arange(cols * rows)
    grid = np.stack([k % cols, k // cols], axis=1).astype(np.float64)
    H, _ = cv2.findHomography(grid, G.reshape(-1, 2).astype(np.float64))
    out = {"c-": "", "c+": "", "r-": "", "r+": ""}
    if H is None:
        return out
    img = img8.astype(np.float32)
    cidx = np.arange(-1, cols) + 0.5
    ridx = np.arange(-1, rows) + 0.5
    sides = {"r-": (cidx, -0.5, -1.5, True), "r+": (cidx, rows - 0.5, rows + 0.5, True),
             "c-": (ridx, -0.5, -1.5, False), "c+": (ridx, cols - 0.5, cols + 0.5, False)}
    for key, (along, at, beyond, is_row) in sides.items():
        def alt(pos):
            # the whole side, else without its end squares (a side that runs to a cut edge of
            # the image, through the board's other axis)
            for a in (along, along[1:], along[:-1], along[1:-1]):
                if len(a) < 3:
                    continue
                fixed = np.full_like(a, pos)
                v = _side_alternation(img, H, a, fixed) if is_row else _side_alternation(img, H, fixed, a)
                if v is not None:
                    return v
            return None
        a_b = alt(at)
        if a_b is None:
            out[key] = "open"
            continue
        if a_b < 5.0:
            continue
        a_o = alt(beyond)
        if a_o is not None and a_o <= ratio * a_b and saturated is not None:
            # the two rows' squares, sampled on a 5x5 lattice each
            o = np.linspace(-0.4, 0.4, 5)
            g = []
            for pos in (at, beyond):
                for da in o:
                    for db in o:
                        g.append(np.column_stack([along + da, np.full_like(along, pos + db)]) if is_row
                                 else np.column_stack([np.full_like(along, pos + db), along + da]))
            g = np.concatenate(g)
            q = np.rint(cv2.perspectiveTransform(g.reshape(-1, 1, 2), H).reshape(-1, 2)).astype(int)
            hh, ww = saturated.shape
            q = q[(q[:, 0] >= 0) & (q[:, 0] < ww) & (q[:, 1] >= 0) & (q[:, 1] < hh)]
            if len(q) and saturated[q[:, 1], q[:, 0]].any():
                continue  # (nearly) clipped there: a flat row may be clipped squares, not the margin
        out[key] = "open" if a_o is None else ("end" if a_o <= ratio * a_b else "")
    return out


def place_partial(img8: np.ndarray, points: np.ndarray, grid_size: tuple[int, int],
                  board: Board, *, saturated: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, tuple[int, int], str] | tuple[None, str]:
    """Which corners of the board a partial grid is, from where the pattern visibly ends.

    points : (n, 2) px row-major over ``grid_size`` (cols, rows). Each way of laying the grid
    on the board (as found, or transposed for a non-square board) is put in canonical order
    (:func:`canonical_order`: the same rule as a whole board, so a corner gets the id it has
    when the whole board is seen) and kept when it fits: along each board axis the grid is
    either as long as the board, or shorter, the pattern's end seen on one side and the
    other side leaving the image (:func:`_grid_ends`), which fixes the offset. Exactly one
    fitting way is needed.
    saturated : (h, w) bool, the clipped (or nearly clipped) pixels: a row there is not taken
    for the margin.
    Returns (points (n, 2) in the order of ids, ids (n,), (grid cols, grid rows), order) or
    (None, why not).
    """
    gc, gr = grid_size
    G = np.asarray(points, float).reshape(gr, gc, 2)
    lays = [G] if board.cols == board.rows else [G, G.transpose(1, 0, 2)]
    fits = []
    for A in lays:
        ar, ac = A.shape[:2]
        if ac > board.cols or ar > board.rows:
            continue
        P, order = canonical_order(A.reshape(-1, 2), ac, ar, transposes=board.cols == board.rows)
        if board.cols == board.rows and order.startswith(("transpose", "rot90", "rot270")):
            ac, ar = ar, ac
        C = P.reshape(ar, ac, 2)
        ends = _grid_ends(img8, C, saturated=saturated)
        offs = []
        for n, N, lo, hi in ((ac, board.cols, ends["c-"], ends["c+"]), (ar, board.rows, ends["r-"], ends["r+"])):
            if n == N:
                offs.append(0)
            elif {lo, hi} == {"end", "open"}:  # the board ends on one side, goes out of view on the other
                offs.append(0 if lo == "end" else N - n)
            else:
                offs.append(None)
        if None in offs:
            continue
        fits.append((C, offs, order))
    if len(fits) != 1:
        return None, ("the board's ends are not seen" if not fits else "the part could lie on the board in more than one way")
    C, (kc, kr), order = fits[0]
    ar, ac = C.shape[:2]
    r, c = np.mgrid[0:ar, 0:ac]
    ids = ((r + kr) * board.cols + (c + kc)).ravel()
    return C.reshape(-1, 2), ids, (ac, ar), order


def _method(name: str, f: float) -> str:
    return name if f == 1.0 else f"{name}@{f:.3g}x"


# --- canonical order ----------------------------------------------------------------------

def canonical_order(points: np.ndarray, cols: int, rows: int, *, transposes: bool = True) -> tuple[np.ndarray, str]:
    """Reorder a detected (cols x rows) grid into the canonical order.

    points : (rows*cols, 2) px, row-major as the detector returned them.
    Of the orderings the grid's symmetry allows (identity, 180 deg, the two mirror flips;
    for a square grid also the transposes), keep the proper ones (row direction x column
    direction > 0 in image axes, i.e. the board seen from its front) and choose the one
    whose row direction (id k -> k+1) points most along image +x and column direction
    (k -> k+cols) most along image +y. So point 0 is the top-left-most corner of the grid
    as the image shows it, for rolls up to +-90 deg (square grids: +-45 deg).
    ``transposes=False``: never the transposes (a part of a non-square board whose axes are
    already assigned, :func:`place_partial`).
    Returns (points (N, 2), the transform applied: "identity", "rot180", ...).
    """
    G = np.asarray(points, float).reshape(rows, cols, 2)
    cands = {"identity": G, "rot180": G[::-1, ::-1], "flip_rows": G[::-1, :], "flip_cols": G[:, ::-1]}
    if cols == rows and transposes:
        T = G.transpose(1, 0, 2)
        cands.update({"transpose": T, "transpose_rot180": T[::-1, ::-1],
                      "rot90": T[:, ::-1], "rot270": T[::-1, :]})
    best, best_name, best_score = None, "", -np.inf
    for name, C in cands.items():
        u = (C[:, 1:] - C[:, :-1]).reshape(-1, 2).mean(0)
        v = (C[1:] - C[:-1]).reshape(-1, 2).mean(0)
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        if nu == 0 or nv == 0 or u[0] * v[1] - u[1] * v[0] <= 0:
            continue
        score = u[0] / nu + v[1] / nv
        if score > best_score:
            best, best_name, best_score = C, name, score
    if best is None:  # degenerate (collinear) grid: keep the detector's order
        return G.reshape(-1, 2).copy(), "identity"
    return np.ascontiguousarray(best).reshape(-1, 2), best_name


def _spacing(points: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """(N,) distance from each grid point to its nearest 4-neighbour, px."""
    G = np.asarray(points, float).reshape(rows, cols, 2)
    d = np.full((rows, cols), np.inf)
    dx = np.linalg.norm(G[:, 1:] - G[:, :-1], axis=2)
    dy = np.linalg.norm(G[1:] - G[:-1], axis=2)
    d[:, 1:] = np.minimum(d[:, 1:], dx)
    d[:, :-1] = np.minimum(d[:, :-1], dx)
    d[1:] = np.minimum(d[1:], dy)
    d[:-1] = np.minimum(d[:-1], dy)
    return d.ravel()


def _grid_predictions(G: np.ndarray) -> np.ndarray:
    """(rows, cols, 2) grid -> (rows, cols, 8, 2) predictions of each point from its row and
    column neighbours (midpoints of the two neighbours, linear extrapolation from either
    side); NaN where the neighbours do not exist."""
    rows, cols = G.shape[:2]
    P = np.full((rows, cols, 8, 2), np.nan)
    for k, axis in enumerate((1, 0)):
        A = np.moveaxis(G, axis, 0)           # (n, m, 2): along the axis first
        Q = np.moveaxis(P, axis, 0)
        Q[1:-1, :, 4 * k] = 0.5 * (A[:-2] + A[2:])
        Q[2:, :, 4 * k + 1] = 2.0 * A[1:-1] - A[:-2]
        Q[:-2, :, 4 * k + 2] = 2.0 * A[1:-1] - A[2:]
        # the third slot of each axis repeats the midpoint (two votes for the most reliable)
        Q[1:-1, :, 4 * k + 3] = Q[1:-1, :, 4 * k]
    return P


def _grid_residual(G: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols, 2) grid -> ((rows, cols) distance of each point to the median of its
    neighbours' predictions in units of ``spacing`` (0 where there is none), predictions)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices
        pred = np.nanmedian(_grid_predictions(G), axis=2)
    d = np.linalg.norm(G - pred, axis=2) / spacing
    return np.where(np.isfinite(d), d, 0.0), pred


def _off_grid_limit(d: np.ndarray, frac: float) -> float:
    """Residual (spacing units) above which a point is off the grid: ``frac``, or 4x the
    grid's median residual where lens distortion bends the rows (small wide-angle ToF)."""
    return max(frac, 4.0 * float(np.median(d)))


def repair_outliers(points: np.ndarray, cols: int, rows: int, *, frac: float | None = None,
                    min_px: float = 0.0, max_repairs: int | None = None) -> tuple[np.ndarray, int]:
    """Replace grid points that disagree with their neighbours by the neighbours' prediction.

    A grid detector now and then returns one corner several px off (seen: SB at half size,
    6 px on a 25 px grid); the refinement, started there, finds the wrong place or fails.
    A point farther than ``frac`` x its spacing from the median of its neighbours'
    predictions (:func:`_grid_predictions`) -- and farther than ``min_px`` -- is replaced,
    worst first, at most
    ``max_repairs`` (default a quarter of the points) times. A good point replaced by the
    prediction (which is within a fraction of the spacing) is harmless: the refinement
    that follows converges to the corner from there.
    Returns (points (N, 2), number of points replaced).
    """
    frac = GRID_RESIDUAL_FRAC if frac is None else frac
    G = np.asarray(points, float).reshape(rows, cols, 2).copy()
    if rows < 3 and cols < 3:
        return G.reshape(-1, 2), 0
    sp = _spacing(G.reshape(-1, 2), cols, rows).reshape(rows, cols)
    n_max = max(1, (rows * cols) // 4) if max_repairs is None else max_repairs
    fixed = np.zeros((rows, cols), bool)
    for _ in range(n_max):
        d, pred = _grid_residual(G, float(np.median(sp)))
        lim = max(_off_grid_limit(d, frac), min_px / float(np.median(sp)))
        d = np.where(~fixed, d, 0.0)
        r, c = np.unravel_index(int(np.argmax(d)), d.shape)
        if d[r, c] <= lim:
            break
        G[r, c] = pred[r, c]
        fixed[r, c] = True
    return G.reshape(-1, 2), int(fixed.sum())


def _neighbour_steps(points: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """(N, 4, 2) vectors to the +row, -row, +column, -column neighbours (mirrored at the
    grid border, where the outer squares of the checker area still surround the corner)."""
    G = np.asarray(points, float).reshape(rows, cols, 2)
    du = G[:, 1:] - G[:, :-1]          # (rows, cols-1, 2)
    dv = G[1:] - G[:-1]                # (rows-1, cols, 2)
    up = np.concatenate([du, du[:, -1:]], axis=1)       # to c+1 (last: mirror of c-1)
    um = -np.concatenate([du[:, :1], du], axis=1)       # to c-1 (first: mirror of c+1)
    vp = np.concatenate([dv, dv[-1:]], axis=0)
    vm = -np.concatenate([dv[:1], dv], axis=0)
    return np.stack([up, um, vp, vm], axis=2).reshape(-1, 4, 2)


def _directions(points: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) unit row and column directions of the grid at each point."""
    G = np.asarray(points, float).reshape(rows, cols, 2)
    u = np.gradient(G, axis=1).reshape(-1, 2)
    v = np.gradient(G, axis=0).reshape(-1, 2)
    return (u / np.linalg.norm(u, axis=1, keepdims=True),
            v / np.linalg.norm(v, axis=1, keepdims=True))


# --- sub-pixel refinement -----------------------------------------------------------------

_SQ2 = float(np.sqrt(2.0))  # python floats: numpy scalars would promote float32 arrays
_C = float(2.0 / np.sqrt(np.pi))
LOG_SIGMA_MIN = float(np.log(0.25))
_NP = 11  # cx cy th1 th2 log_sigma | m gx gy A ax ay
# a corner leaves the LM loop once its step is below 1e-4 px; in the passes before the last
# (which only place the next pass's window and robust weights) below this. A step-size test:
# 1e-2 px stopped slowly converging corners of small real IR (poveryang-tof100) too early
PASS0_STEP_PX = 1e-3
FIT_DTYPE = np.float32  # the saddle fit's pixel arithmetic (refine_saddle)


# erf(x) = 1 - t (a1 + t (a2 + ... + t a5)) exp(-x^2), t = 1 / (1 + p x), x >= 0
# (Abramowitz & Stegun 7.1.26, |error| <= 1.5e-7): the exp(-x^2) is the one the
# Jacobian needs anyway, so erf costs a few multiplications instead of scipy's erf (which
# was most of the detector's time). 1.5e-7 of the saddle's amplitude is far below any
# image noise; the model stays exactly point-symmetric (erf is odd by construction).
_ERF_P = 0.3275911
_ERF_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def _erf_q(z: np.ndarray, q: np.ndarray) -> np.ndarray:
    """erf(z) given q = exp(-z^2) (same shape)."""
    t = 1.0 / (1.0 + _ERF_P * np.abs(z))
    a1, a2, a3, a4, a5 = _ERF_A
    y = ((((a5 * t + a4) * t + a3) * t + a2) * t + a1) * t
    y *= q
    np.subtract(1.0, y, out=y)
    return np.copysign(y, z, out=y)


def _saddle_model(P, X, Y, dx, dy, jac: bool):
    """Model (K, P) and Jacobian (K, 11, P) at the pixels X, Y (K, P), in their dtype."""
    dt = X.dtype
    P = P.astype(dt, copy=False)
    cx, cy, t1, t2, s = (P[:, i:i + 1] for i in range(5))
    m, gx, gy, A, ax, ay = (P[:, i:i + 1] for i in range(5, 11))
    k = 1.0 / (_SQ2 * np.exp(s))  # (K, 1): z = d / (sqrt2 sigma)
    ex, ey = X - cx, Y - cy
    c1, s1, c2, s2 = np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2)
    z1 = ex * (c1 * k) + ey * (s1 * k)
    z2 = ex * (c2 * k) + ey * (s2 * k)
    q1, q2 = np.exp(-z1 * z1), np.exp(-z2 * z2)
    e1, e2 = _erf_q(z1, q1), _erf_q(z2, q2)
    amp = A + ax * dx + ay * dy
    e12 = e1 * e2
    M = m + gx * dx + gy * dy + amp * e12
    if not jac:
        return M, None
    J = np.empty((M.shape[0], _NP, M.shape[1]), dt)  # (K, params, pixels)
    ak = amp * (_C * k)
    a1, a2 = ak * q1 * e2, ak * e1 * q2  # d M / d d1, d M / d d2
    J[:, 0] = -a1 * c1 - a2 * c2
    J[:, 1] = -a1 * s1 - a2 * s2
    J[:, 2] = a1 * (ey * c1 - ex * s1)
    J[:, 3] = a2 * (ey * c2 - ex * s2)
    # d / d log sigma: -(a1 d1 + a2 d2), d = z / k
    J[:, 4] = -(a1 * z1 + a2 * z2) / k
    J[:, 5] = 1.0
    J[:, 6] = dx
    J[:, 7] = dy
    J[:, 8] = e12
    J[:, 9] = e12 * dx
    J[:, 10] = e12 * dy
    return M, J


def _normal_eq(J, W, r):
    """J (K, n, P), W (K, P), r (K, P) -> H (K, n, n), g (K, n)."""
    JW = J * W[:, None, :]
    H = np.matmul(JW, J.transpose(0, 2, 1))
    g = np.matmul(JW, r[:, :, None])[:, :, 0]
    return H.astype(np.float64, copy=False), g.astype(np.float64, copy=False)


def _block_weights(ex, ey, Minv, n_u, n_v, sin_uv, side_len, sigma, r2, cap):
    """Weights over the 2x2-square block around each corner (see refine_saddle)."""
    a0 = Minv[:, 0, :1] * ex + Minv[:, 0, 1:] * ey
    b0 = Minv[:, 1, :1] * ex + Minv[:, 1, 1:] * ey
    # grid units with the neighbour lines at +-1 on each side
    la = np.where(a0 >= 0, side_len[:, :1], side_len[:, 1:2]) / n_u[:, None]
    lb = np.where(b0 >= 0, side_len[:, 2:3], side_len[:, 3:4]) / n_v[:, None]
    a, b = a0 / la, b0 / lb
    # keep 2.5 sigma from the neighbouring (parallel) lines: their distance is side * sin
    ma = BLOCK_MARGIN_SIGMA * sigma[:, None] / (np.where(a0 >= 0, side_len[:, :1], side_len[:, 1:2]) * sin_uv[:, None])
    mb = BLOCK_MARGIN_SIGMA * sigma[:, None] / (np.where(b0 >= 0, side_len[:, 2:3], side_len[:, 3:4]) * sin_uv[:, None])
    A, B = np.clip(1.0 - ma, 0.2, None), np.clip(1.0 - mb, 0.2, None)
    w = (np.clip(1.0 - (a / A) ** 2, 0.0, None) * np.clip(1.0 - (b / B) ** 2, 0.0, None)) ** (0.5 * BLOCK_WEIGHT_POWER)
    disc = np.clip((cap[:, None] ** 2 - r2) / (0.36 * cap[:, None] ** 2), 0.0, 1.0)
    return w * disc


def _compact(Wt: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Drop the zero-weight pixels of (K, P) window arrays: each row keeps its weighted
    pixels first (stable order), padded with zero-weight ones to the largest count."""
    nz = Wt > 0
    n = max(int(nz.sum(1).max()), 1)
    if n >= Wt.shape[1] - 8:
        return (Wt, *arrays)
    order = np.argsort(~nz, axis=1, kind="stable")[:, :n]
    return (np.take_along_axis(Wt, order, 1), *(np.take_along_axis(a, order, 1) for a in arrays))


def refine_saddle(image: np.ndarray, points: np.ndarray, row_dir: np.ndarray, col_dir: np.ndarray,
                  radius: np.ndarray, *, sigma0: float = 1.0, iterations: int = 12,
                  passes: int = 2, robust: bool = True, spacing: np.ndarray | None = None,
                  steps: np.ndarray | None = None,
                  invalid_value: float | None = None,
                  pixel_weight=None, out: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel corners by fitting a blurred saddle to the original pixels.

    image : (h, w) grey, any dtype (read as float). points : (K, 2) initial corners, px.
    row_dir, col_dir : (K, 2) unit directions of the grid rows / columns at each corner.
    radius : (K,) window radius, px (keep below the spacing to the next corner).
    spacing : (K,) distance to the nearest grid neighbour, px; when given, later passes keep
        the window 2.5 fitted sigma inside it.
    steps : (K, 4, 2) vectors from each corner to its neighbours (+row, -row, +column,
        -column direction; px). When given, the window is the 2x2-square block around the
        corner -- the region where the saddle model holds exactly -- shrunk by 2.5 sigma at
        its sides (``radius`` then only caps it, for large images).
    Model per pixel: ``m + g.d + (A + a.d) * erf(d1 / (sqrt2 s)) * erf(d2 / (sqrt2 s))``
    with d1, d2 the signed distances to the two edge lines through the corner; weights
    ``(1 - r^2/R^2)^2``; Levenberg-Marquardt batched over corners. Each pass re-centres the
    window on the previous estimate; with ``robust`` the later passes down-weight outlier
    pixels (hot pixels, specular spots) with Cauchy weights on the previous residuals.
    Pixels equal to ``invalid_value`` (e.g. the saturated top code) get weight 0.
    pixel_weight : optional callable ``(X, Y) -> W``, (K, P) pixel coordinates of every window
        to (K, P) weights in [0, 1] that multiply the window's: a coded board (ChArUco,
        AprilGrid) uses it to leave out the pixels that see markers, where the board is not
        a saddle (tofcal.detect.charuco).
    out : optional dict that receives ``amplitude`` (K,), the fitted saddle amplitude A of
        the last pass (its sign says which diagonal of the corner is dark).
    Returns (points (K, 2), ok (K,) bool, sigma (K,) px). Where ok is False the input point
    is returned unchanged.
    """
    img = np.asarray(image)
    h, w = img.shape
    p0 = np.asarray(points, float).reshape(-1, 2)
    K = len(p0)
    radius = np.asarray(radius, float).reshape(-1)
    c = p0.copy()
    th1 = np.arctan2(row_dir[:, 1], row_dir[:, 0]) + np.pi / 2
    th2 = np.arctan2(col_dir[:, 1], col_dir[:, 0]) + np.pi / 2
    ls = np.full(K, np.log(sigma0))
    rad = radius.copy()
    good = np.ones(K, bool)
    eye = np.eye(_NP)
    if steps is not None:
        steps = np.asarray(steps, float).reshape(K, 4, 2)
        u_avg = 0.5 * (steps[:, 0] - steps[:, 1])
        v_avg = 0.5 * (steps[:, 2] - steps[:, 3])
        Minv = np.linalg.inv(np.stack([u_avg, v_avg], axis=2))  # (K, 2, 2): px -> (a, b)
        n_u, n_v = np.linalg.norm(u_avg, axis=1), np.linalg.norm(v_avg, axis=1)
        sin_uv = np.abs(u_avg[:, 0] * v_avg[:, 1] - u_avg[:, 1] * v_avg[:, 0]) / (n_u * n_v)
        side_len = np.linalg.norm(steps, axis=2)  # (K, 4)
        extent = np.minimum(side_len.max(1) * 1.5, radius)
    lin_prev, c0 = np.zeros((K, 6)), c  # the previous pass's linear terms and window centre
    for pass_ in range(passes):
        R = int(np.ceil(rad.max() if steps is None else extent.max()))
        oy, ox = np.mgrid[-R:R + 1, -R:R + 1]
        keep = (ox * ox + oy * oy) <= R * R
        ox, oy = ox[keep].astype(float), oy[keep].astype(float)
        ctr = np.rint(c)
        X = ctr[:, :1] + ox[None]
        Y = ctr[:, 1:] + oy[None]
        inside = (X >= 0) & (X <= w - 1) & (Y >= 0) & (Y <= h - 1)
        I = img[np.clip(Y, 0, h - 1).astype(int), np.clip(X, 0, w - 1).astype(int)].astype(FIT_DTYPE)
        r2 = (X - c[:, :1]) ** 2 + (Y - c[:, 1:]) ** 2
        if steps is None:
            Wt = np.clip(1.0 - r2 / rad[:, None] ** 2, 0.0, None) ** WEIGHT_POWER * inside
        else:
            Wt = _block_weights(X - c[:, :1], Y - c[:, 1:], Minv, n_u, n_v, sin_uv, side_len,
                                np.exp(ls), r2, radius) * inside
        if invalid_value is not None:
            Wt = Wt * (I != invalid_value)
        if pixel_weight is not None:  # weights from the absolute pixel positions
            Wt = Wt * pixel_weight(X, Y)
        # the fit works in each window's own frame (origin at its centre pixel ctr) and in
        # FIT_DTYPE: float32 there keeps positions to ~1e-6 px and halves the memory traffic
        # of the model and Jacobian, which is most of the detector's time
        X, Y = (X - ctr[:, :1]).astype(FIT_DTYPE), (Y - ctr[:, 1:]).astype(FIT_DTYPE)
        cl = c - ctr
        dx, dy = X - cl[:, :1].astype(FIT_DTYPE), Y - cl[:, 1:].astype(FIT_DTYPE)
        if robust and pass_ > 0:
            # Cauchy weights from the residuals of the previous fit, re-evaluated here
            Pp = np.zeros((K, _NP))
            Pp[:, 0:2], Pp[:, 2], Pp[:, 3], Pp[:, 4], Pp[:, 5:] = cl, th1, th2, ls, lin_prev
            c0l = (c0 - ctr).astype(FIT_DTYPE)
            Mp, _ = _saddle_model(Pp, X, Y, X - c0l[:, :1], Y - c0l[:, 1:], False)
            rp = I - Mp
            scale = 1.4826 * np.median(np.abs(rp) + np.where(Wt > 0, 0.0, np.inf), axis=1, keepdims=True)
            scale = np.where(np.isfinite(scale) & (scale > 0), scale, np.inf)
            Wt = Wt / (1.0 + (rp / (3.0 * scale)) ** 2)
        # only the pixels some window weights: (K, P) -> (K, P') with P' the largest count
        Wt, X, Y, I, dx, dy = _compact(Wt.astype(FIT_DTYPE), X, Y, I, dx, dy)
        P = np.zeros((K, _NP))
        P[:, 0:2], P[:, 2], P[:, 3], P[:, 4] = cl, th1, th2, ls
        _, J = _saddle_model(P, X, Y, dx, dy, True)
        L = J[:, 5:]
        H, g = _normal_eq(L, Wt, I)
        H = H + 1e-9 * (np.einsum("kii->ki", H).max(1) + 1e-12)[:, None, None] * np.eye(6)
        P[:, 5:] = np.linalg.solve(H, g[..., None])[..., 0]
        M, J = _saddle_model(P, X, Y, dx, dy, True)
        res = I - M
        cost = np.sum(Wt * res * res, axis=1, dtype=np.float64)
        # the working set: the corners still moving (a corner whose step is < 1e-4 px stops)
        # and their window arrays, gathered again only when a corner leaves it
        act = np.arange(K)
        Wa, Xa, Ya, dxa, dya, Ia, Ja, ra = Wt, X, Y, dx, dy, I, J, res
        Pa, ca, la = P.copy(), cost, np.full(K, 1e-3)
        lra = np.log(np.maximum(rad, 1.0))
        tol = PASS0_STEP_PX if pass_ < passes - 1 else 1e-4
        for _ in range(iterations if pass_ == 0 else max(3, iterations // 2)):
            H, g = _normal_eq(Ja, Wa, ra)
            D = np.einsum("kii->ki", H)
            Hd = H + (la[:, None] * (D + 1e-12 * D.max(1, keepdims=True) + 1e-300))[:, :, None] * eye
            try:
                delta = np.linalg.solve(Hd, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                break
            delta[~np.isfinite(delta).all(1)] = 0.0
            Pn = Pa + delta
            # edge blur bounded: below ~0.25 px the position gradient vanishes (sharpened
            # images), above the window it is meaningless
            Pn[:, 4] = np.clip(Pn[:, 4], LOG_SIGMA_MIN, lra)
            Mn, Jn = _saddle_model(Pn, Xa, Ya, dxa, dya, True)
            rn = Ia - Mn
            cn = np.sum(Wa * rn * rn, axis=1, dtype=np.float64)
            better = np.isfinite(cn) & (cn < ca)
            if better.all():
                Pa, Ja, ra, ca = Pn, Jn, rn, cn
            elif better.any():
                Pa[better], Ja[better], ra[better] = Pn[better], Jn[better], rn[better]
                ca = np.where(better, cn, ca)
            P[act] = Pa
            la = np.where(better, la * 0.3, la * 10.0)
            moving = ~(np.abs(delta[:, :2]).max(1) < tol)
            if not moving.all():
                act = act[moving]
                if act.size == 0:
                    break
                Wa, Xa, Ya, dxa, dya, Ia = Wa[moving], Xa[moving], Ya[moving], dxa[moving], dya[moving], Ia[moving]
                Ja, ra, Pa, ca, la, lra = Ja[moving], ra[moving], Pa[moving], ca[moving], la[moving], lra[moving]
        P[:, :2] += ctr  # back to image px
        sigma = np.exp(P[:, 4])
        moved = np.linalg.norm(P[:, :2] - p0, axis=1)
        lim = radius if spacing is None else np.minimum(radius, np.asarray(spacing, float))
        good = (np.isfinite(P[:, :2]).all(1) & (moved < 0.5 * lim) & (sigma < lim)
                & (np.abs(P[:, 8]) > 0))
        lin_prev = np.where(good[:, None], P[:, 5:], 0.0)
        c0 = c  # the window centre the linear terms of this pass refer to
        c = np.where(good[:, None], P[:, :2], p0)
        th1, th2 = np.where(good, P[:, 2], th1), np.where(good, P[:, 3], th2)
        ls = np.where(good, P[:, 4], ls)
        # a blurred image needs a wider window (5 sigma) but the blurred edges of the next
        # squares (at the corner spacing) must stay outside it
        sig_now = np.exp(ls)
        rad = np.minimum(radius, np.maximum(rad, 5.0 * sig_now))
        if spacing is not None:
            rad = np.maximum(np.minimum(rad, np.asarray(spacing, float) - 2.5 * sig_now), 0.5 * radius)
    if out is not None:
        out["amplitude"] = P[:, 8].copy()
    return c, good, np.exp(ls)


def _window_radius(spacing: np.ndarray, *, max_px: float | None = None) -> np.ndarray:
    return np.minimum(WINDOW_FRACTION * spacing, WINDOW_MAX_PX if max_px is None else max_px)


# --- quality ------------------------------------------------------------------------------

def _sharpness(img8: np.ndarray, pattern_size: tuple[int, int], corners_img8: np.ndarray) -> dict[str, float]:
    """cv2.estimateChessboardSharpness on the detection image, in original px."""
    import cv2

    try:
        ret, _ = cv2.estimateChessboardSharpness(
            img8, pattern_size, corners_img8.astype(np.float32).reshape(-1, 1, 2))
    except cv2.error:
        return {}
    if not np.all(np.isfinite(ret[:3])) or ret[0] >= 9999:  # OpenCV's "could not measure"
        return {}
    return {"sharpness_px": float(ret[0]), "min_brightness": float(ret[1]),
            "max_brightness": float(ret[2])}


# --- the public entry point ---------------------------------------------------------------

def _hint_sizes(cols: int, rows: int) -> list[tuple[int, int]]:
    """Nearby inner-corner counts, largest first: a detector also finds any sub-grid of a
    board, so the largest count found is the board's."""
    out = [(cols + 1, rows + 1), (cols - 1, rows - 1), (cols - 2, rows - 2)]
    return [(c, r) for c, r in out if c >= 3 and r >= 3 and (c, r) != (cols, rows)]


def _spec_hint(img8: np.ndarray, board: Board, attempts: list[tuple[str, str, float]]) -> str:
    """When the spec's count is not found, try nearby counts (squares vs inner corners) with
    the first three SB attempts of the search; a grid the pattern continues past
    (:func:`grid_continues`) is a sub-grid, not the board."""
    prepared: dict[str, np.ndarray] = {"stretch": img8}
    sb = [a for a in attempts if a[0] == "sb"][:3]
    for c, r in _hint_sizes(board.cols, board.rows):
        for _, prep, f in sb:
            small = _resample(_prepared(prepared, img8, prep), f)
            found = _find_sb(small, (c, r), accuracy=False, exhaustive=False)
            if found is None:
                continue
            fx, fy = _scale_of(img8, small)
            if grid_continues(img8, original_from_resampled(found, fx, fy), c, r):
                continue
            extra = " (the spec counts inner corners, not squares)" if (c, r) == (board.cols - 1, board.rows - 1) else ""
            return (f"found a {c}x{r} board, not the {board.cols}x{board.rows} of the spec{extra}: "
                    f"try checkerboard:{c}x{r}:{board.pitch_mm:g}")
    return ""


def start_detection(image: np.ndarray, *, camera: str, refine: str, view: str, image_path: str,
                    image_sha256: str) -> tuple[str, float, np.ndarray, Detection]:
    """The common start of a board detector: the options checked (InputError), then (the name
    of the image in messages, the start time, the image as an array, a not-found Detection)."""
    if camera not in ("rgb", "ir"):
        raise InputError(f"camera must be 'rgb' or 'ir', got {camera!r}")
    if refine not in ("saddle", "none"):
        raise InputError(f"refine must be 'saddle' or 'none', got {refine!r}")
    source = image_path or (f"{camera} view {view}" if view else f"{camera} image")
    t0 = time.perf_counter()
    a = np.asarray(image)
    size = (int(a.shape[1]), int(a.shape[0])) if a.ndim >= 2 else (0, 0)
    det = Detection(view=view, camera=camera, found=False, image_size=size,
                    image_path=image_path, image_sha256=image_sha256)
    return source, t0, a, det


def detect_checkerboard(
    image: np.ndarray,
    board: Board,
    *,
    camera: str = "rgb",
    view: str = "",
    upsample: float | None = None,
    fast_large: bool | None = None,
    refine: str = "saddle",
    enhance: str = "percentile",
    hint: bool = True,
    partial: bool = False,
    image_path: str = "",
    image_sha256: str = "",
) -> Detection:
    """Detect a checkerboard in one RGB or IR image.

    image : (h, w) or (h, w, 3) BGR, uint8 / uint16 / float. camera : ``"rgb"`` or ``"ir"``.
    upsample : one resampling factor for the grid search instead of the default attempts
        (:func:`grid_attempts`: 2-3x for IR up to 400 px wide, 1-2x for larger IR and small
        RGB, about 1280 / max(w, h) for images above 2 MP unless ``fast_large`` is False).
    refine : ``"saddle"`` (default, :func:`refine_saddle` on the original pixels) or
        ``"none"`` (SB with CALIB_CB_ACCURACY / cornerSubPix output as is).
    partial : when the whole board is not found, look for the largest part of it in view
        (:func:`find_partial_grid`) and keep it when the board's visible ends say which
        corners it is (:func:`place_partial`); the Detection then has those ids only and
        ``quality["partial"]`` True.
    Returns a :class:`Detection` with ids 0..N-1 in canonical order (:func:`canonical_order`)
    and points in original-image px (docs/conventions.md). Never raises for bad image
    content: ``found=False`` and a one-line ``error`` naming ``image_path`` (or the view).
    quality: method, scale, sharpness_px (edge width, cv2.estimateChessboardSharpness),
    contrast (median Michelson contrast of the fitted corners), sigma_px (fitted edge
    blur), refine_failed (corners left at the detector's estimate), time_s.
    """
    if board.kind != "checkerboard":
        raise InputError(f"detect_checkerboard needs a checkerboard, got a {board.kind} board")
    source, t0, a, det = start_detection(image, camera=camera, refine=refine, view=view, image_path=image_path,
                                         image_sha256=image_sha256)
    try:
        grey, g8, stats = prepare_image(a, camera=camera, source=source, enhance=enhance)
    except InputError as e:
        det.error = str(e)
        return det
    h, w = grey.shape
    det.quality.update(stats)
    attempts = grid_attempts(w, h, camera, upsample, fast_large, half_first=(refine == "saddle"))
    sat = None
    if camera == "ir" and upsample is None and grey.dtype.kind in "ui":
        sat = grey >= np.iinfo(grey.dtype).max
        attempts = attempts + saturated_attempts(w, float(sat.mean()))
    corners, method, scale, prep = find_grid(g8, board, attempts=attempts, accuracy=(refine == "none"),
                                             saturated=sat)
    ids = np.arange(board.n_points)
    gcols, grows = board.cols, board.rows
    part_why = ""
    if corners is None and partial:
        # in an image with a saturated hot spot, near the top code (80 %) the pattern may be
        # clipped away: not taken for a margin
        near_top = None
        if sat is not None and float(sat.mean()) >= SATURATED_MIN_FRACTION:
            near_top = grey >= 0.8 * np.iinfo(grey.dtype).max
        # the largest part placed (the first placed is often a row short of the view)
        for pc, gsize, pmethod, pscale, pprep in find_partial_grid(g8, board, attempts=attempts, saturated=sat):
            placed = place_partial(g8, pc, gsize, board, saturated=near_top)
            if placed[0] is not None:
                if corners is None or len(placed[1]) > len(ids):
                    corners, ids, (gcols, grows), _ = placed
                    method, scale, prep = pmethod, pscale, pprep
                    if len(ids) >= _corners_in_view(corners, ids, board, g8.shape):
                        break  # every corner of the board in view: no larger part to find
            else:
                part_why = part_why or f"; a {gsize[0]}x{gsize[1]} part was found but not placed: {placed[1]}"
    if corners is None:
        msg = f"{source}: no {board.cols}x{board.rows} checkerboard found{part_why}"
        if hint:
            extra = _spec_hint(g8, board, attempts)
            msg += f"; {extra}" if extra else " (board not in view, too small, or too blurred)"
        det.error = msg
        det.quality["time_s"] = time.perf_counter() - t0
        return det
    flags: list[str] = []
    if gcols * grows == board.n_points:
        corners, order = canonical_order(corners, board.cols, board.rows)
        quality: dict[str, Any] = {"method": method, "scale": scale, "prep": prep, "order": order}
    else:  # a part of the board, already in the order of its ids (place_partial)
        quality = {"method": method, "scale": scale, "prep": prep, "order": "partial", "partial": True,
                   "grid": [int(gcols), int(grows)]}
        flags.append(f"partial board: {len(ids)} of {board.n_points} corners in view")
    if refine == "saddle":
        found_at = corners
        # a detector corner is off by up to ~0.5 px at the scale it ran at: repair only
        # clear outliers, 4x that
        corners, n_rep = repair_outliers(corners, gcols, grows, min_px=2.0 / scale)
        if n_rep:
            quality["repaired"] = n_rep
        sp = _spacing(corners, gcols, grows)
        rad = _window_radius(sp)
        if np.median(rad) >= 2.5:
            u, v = _directions(corners, gcols, grows)
            with np.errstate(all="ignore"):  # diverging fits are caught by the ok mask
                top = float(np.iinfo(grey.dtype).max) if grey.dtype.kind in "ui" else None
                shape = WINDOW_SHAPE if WINDOW_SHAPE != "auto" else ("block" if camera == "ir" else "disc")
                quality["window"] = shape
                if shape == "block":
                    cap = np.full(len(corners), WINDOW_MAX_PX)
                    refined, ok, sigma = refine_saddle(
                        grey, corners, u, v, cap, invalid_value=top, spacing=sp,
                        steps=_neighbour_steps(corners, gcols, grows))
                else:
                    refined, ok, sigma = refine_saddle(grey, corners, u, v, rad, invalid_value=top,
                                                       spacing=sp)
            # a fit that slid to a wrong place moves far more than the others: keep the
            # detector's estimate there
            moved = np.linalg.norm(refined - corners, axis=1)
            # (SB without ACCURACY is off by up to ~0.5 px at the scale it ran at)
            floor = 0.75 / scale
            far = moved > max(floor, 5.0 * float(np.median(moved[ok])) if ok.any() else floor)
            # ... unless it agrees with its refined neighbours (then the detector's was off)
            d_ref = _grid_residual(refined.reshape(grows, gcols, 2), float(np.median(sp)))[0].ravel()
            slid = ok & far & (d_ref > _off_grid_limit(d_ref, GRID_RESIDUAL_FRAC))
            if slid.any():
                refined[slid] = found_at[slid]
                ok = ok & ~slid
                flags.append(f"{int(slid.sum())} refined corners moved far from the detector's; its estimate kept")
            quality["refine_failed"] = int((~ok).sum())
            quality["sigma_px"] = float(np.median(sigma[ok])) if ok.any() else float("nan")
            quality["contrast"] = _contrast_at(grey, corners, rad)
            if (~ok).any():
                flags.append(f"{int((~ok).sum())} corners kept at the detector's estimate (saddle fit failed)")
            corners = refined
            method += "+saddle"
        else:
            flags.append("squares too small for the saddle refinement; detector corners kept")
    quality["method"] = method
    if scale >= 1.0:  # low-resolution IR: measured on the upsampled copy, in original px
        f8 = _resample(g8, scale)
        fx, fy = _scale_of(g8, f8)
        sharp = _sharpness(f8, (gcols, grows), np.column_stack([(corners[:, 0] + 0.5) * fx - 0.5,
                                                       (corners[:, 1] + 0.5) * fy - 0.5]))
        if "sharpness_px" in sharp:
            sharp["sharpness_px"] /= fx
    else:  # found on a downscaled copy: the edges are measured at full resolution (2 ms at
        # 12 MP); on the copy the resampling widens them (3.9 vs 2.6 px at 1280x960)
        sharp = _sharpness(g8, (gcols, grows), corners)
    quality.update(sharp)
    quality["time_s"] = time.perf_counter() - t0
    det.found = True
    det.ids = ids
    det.points_px = corners
    det.method = method
    det.quality.update(quality)
    det.flags = flags
    return det


def _contrast_at(grey: np.ndarray, corners: np.ndarray, rad: np.ndarray) -> float:
    """Median Michelson contrast (p95 - p5) / (p95 + p5) in the corner windows (square
    patches of half-width max(2, int(rad)) clipped to the image; all corners at once, the
    percentiles interpolated linearly as np.percentile does)."""
    h, w = grey.shape
    p = np.asarray(corners, float).reshape(-1, 2)
    if not len(p):
        return 0.0
    r = np.maximum(2, np.asarray(rad, float).astype(int))
    x0, y0 = np.rint(p[:, 0]).astype(int), np.rint(p[:, 1]).astype(int)
    R = int(r.max())
    oy, ox = (a.ravel() for a in np.mgrid[-R:R + 1, -R:R + 1])
    X, Y = x0[:, None] + ox, y0[:, None] + oy
    ok = ((np.abs(ox)[None] <= r[:, None]) & (np.abs(oy)[None] <= r[:, None])
          & (X >= 0) & (X < w) & (Y >= 0) & (Y < h))
    vals = np.where(ok, grey[np.clip(Y, 0, h - 1), np.clip(X, 0, w - 1)].astype(float), np.inf)
    vals.sort(axis=1)
    n = ok.sum(1)
    keep = n >= 4
    if not keep.any():
        return 0.0
    vals, n = vals[keep], n[keep]
    rows = np.arange(len(n))

    def pct(q: float) -> np.ndarray:
        idx = q / 100.0 * (n - 1)
        lo = np.floor(idx).astype(int)
        hi = np.minimum(lo + 1, n - 1)
        a, b, t = vals[rows, lo], vals[rows, hi], idx - lo
        return np.where(t >= 0.5, b - (b - a) * (1 - t), a + (b - a) * t)

    p5, p95 = pct(5.0), pct(95.0)
    s = p95 + p5
    c = np.where(s > 0, (p95 - p5) / np.where(s > 0, s, 1.0), 0.0)
    return float(np.median(c))


# --- bias analysis -------------------------------------------------------------------------

def corner_bias(detected: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Split one view's corner error into its systematic and random parts.

    detected, true : (N, 2) px. Fits ``detected = true + t + s * (true - c)`` by least
    squares, c the centroid of the true points: t is the common shift (px), s the
    scale-like pull (s < 0: toward the board centre). Returns shift_px (|t|), shift_x_px,
    shift_y_px, scale (s), scale_px (|s| * half_extent_px, the pull at the farthest
    corner), half_extent_px (largest |true - c|), residual_rms_px (what the fit leaves:
    the random part), median_px and rms_px of the raw error.
    """
    d = np.asarray(detected, float).reshape(-1, 2)
    t = np.asarray(true, float).reshape(-1, 2)
    if d.shape != t.shape or len(d) < 3:
        raise InputError(f"corner_bias needs two (N, 2) arrays with N >= 3, got {d.shape} and {t.shape}")
    e = d - t
    c = t.mean(0)
    q = t - c
    n = len(d)
    A = np.zeros((2 * n, 3))
    A[0::2, 0] = 1.0
    A[1::2, 1] = 1.0
    A[0::2, 2] = q[:, 0]
    A[1::2, 2] = q[:, 1]
    sol, *_ = np.linalg.lstsq(A, e.reshape(-1), rcond=None)
    half = float(np.linalg.norm(q, axis=1).max())
    resid = e.reshape(-1) - A @ sol
    err = np.linalg.norm(e, axis=1)
    return {
        "shift_x_px": float(sol[0]), "shift_y_px": float(sol[1]),
        "shift_px": float(np.hypot(sol[0], sol[1])), "scale": float(sol[2]),
        "scale_px": float(abs(sol[2]) * half), "half_extent_px": half,
        "residual_rms_px": float(np.sqrt(np.mean(resid.reshape(-1, 2) ** 2) * 2)),
        "median_px": float(np.median(err)), "rms_px": float(np.sqrt(np.mean(err ** 2))),
    }
