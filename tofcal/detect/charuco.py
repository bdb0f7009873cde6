"""ChArUco and AprilGrid detection in RGB and ToF IR images (docs/detection.md, "Coded boards").

One module for both coded kinds (tofcal.board: ``charuco``, ``aprilgrid``). For one image:

1. **Prepare** exactly as a checkerboard (:func:`tofcal.detect.checkerboard.prepare_image`:
   grey; IR and 16-bit images through the percentile stretch of :mod:`tofcal.enhance`).
2. **Markers** with ``cv2.aruco.ArucoDetector`` on the attempts of the checkerboard search
   (:func:`~tofcal.detect.checkerboard.grid_attempts`: low-resolution IR upsampled 2-4x, the
   global stretch and the local contrast normalisation, large RGB downscaled); the attempt
   with the most layout-consistent markers wins (the search stops early once every marker of
   the board is found).
3. **Layout check** (:func:`consistent_markers`): only ids the board has; a marker is kept
   when its corners agree with the board-plane homography of the *other* markers near it
   (local, so lens distortion does not reject true markers): a wrong, foreign or duplicated
   id never makes a corner.
4. **Corners.** ChArUco: ``cv2.aruco.CharucoDetector.detectBoard`` with the checked
   markers (OpenCV's interpolation from the adjacent markers and its ``cornerSubPix``);
   AprilGrid: the tag corners (Kalibr's ids, :meth:`Board.tag_corner_ids`). Each corner must
   lie near its prediction from the local homography, else it is dropped.
5. **Refinement on the original pixels** with the checkerboard's saddle fit
   (:func:`~tofcal.detect.checkerboard.refine_saddle`): every ChArUco corner and every
   AprilGrid tag corner (with Kalibr's corner squares) is a chessboard saddle once the
   markers are left out: the window covers the box of :func:`_saddle_box_mm` around the
   corner and the pixels that see a marker (or a tag's data), grown by GUARD_PX but by at most
   GUARD_MARGIN_FRAC of the white margin around the marker, get weight 0 (``pixel_weight``, through the corner's local homography). Where the box is below
   :data:`MIN_SADDLE_PX` the detector's corner is kept; a fit that moves a corner more than
   SADDLE_MAX_MOVE x the box is not used.
6. **Growing** (:func:`_grow`): board points the markers did not give are predicted one step
   out from the points found and kept where a saddle of the right polarity is fitted close
   to the prediction.

A view is found when its points constrain a pose: at least :data:`MIN_POINTS` points, not
all on one line (partial views are normal: ids say which corners they are).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from . import Detection
from ..board import Board, _dictionary_id, cv2_charuco_board, marker_border_bits, marker_layout
from ..errors import InputError

MIN_POINTS = 6                 # points a view needs to constrain a pose (a PnP of a plane)
MIN_SPREAD_FRAC = 0.5          # ... spread across the board: 2nd singular value >= this x pitch
LOCAL_RADIUS = 2.6             # markers within this many marker pitches predict a corner / marker
MARKER_TOL = 0.2               # a marker centre this far (x its side) from the local prediction is wrong
CORNER_TOL = 0.25              # a board corner this far (x the square / tag side) from its prediction is dropped
MIN_SADDLE_PX = 2.5            # saddle refinement needs a valid box at least this wide (half-side, px)
SADDLE_MAX_MOVE = 0.5          # ... and may move a corner at most this x the half-side


IR_SMOOTH_PX = 1.2  # IR marker search: Gaussian pre-smoothing, original px (see detect_coded)
MIN_CELL_PX = 0.8   # markers whose cells are smaller than this (original px) are not searched


def _aruco_detector(board: Board, camera: str = "rgb", *, scale: float = 1.0, side_px: int = 640):
    """The marker detector for an image of ``side_px`` (its longer side) searched at ``scale``
    x the original: markers from MIN_CELL_PX original px per cell up (the fewer candidates,
    the faster: 0.4 s -> 0.1 s on 3x upsampled 320x240 IR)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(_dictionary_id(board.dictionary))
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.markerBorderBits = marker_border_bits(board)
    n_cells = d.markerSize + 2 * p.markerBorderBits
    p.minMarkerPerimeterRate = float(min(max(4 * n_cells * MIN_CELL_PX * scale / side_px, 0.005), 0.03))
    if camera == "ir":
        # upsampled low-contrast IR (black ~ half the white): wider thresholding windows and
        # a lower threshold offset find more markers (measured on 320x240 synth IR, 3-4x:
        # 14 against 11 markers over three views)
        p.adaptiveThreshWinSizeMax = 53
        p.adaptiveThreshConstant = 3
    return cv2.aruco.ArucoDetector(d, p)


def _markers(det, img8: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """(ids (M,), corners (M, 4, 2) px in img8) of the markers whose id the board has."""
    corners, ids, _ = det.detectMarkers(img8)
    if ids is None or len(ids) == 0:
        return np.zeros(0, int), np.zeros((0, 4, 2))
    ids = np.asarray(ids, int).reshape(-1)
    c = np.asarray(corners, float).reshape(-1, 4, 2)
    known = set(marker_layout(board)[0].tolist())
    keep = np.array([i in known for i in ids], bool)
    return ids[keep], c[keep]


def _homography(src_mm: np.ndarray, dst_px: np.ndarray) -> np.ndarray | None:
    import cv2

    if len(src_mm) < 4:
        return None
    H, _ = cv2.findHomography(src_mm.astype(np.float64), dst_px.astype(np.float64), 0)
    return H if H is not None and np.all(np.isfinite(H)) else None


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def _marker_pitch_mm(board: Board) -> float:
    return board.pitch_mm * (2.0 if board.kind == "charuco" else 1.0 + board.spacing)


def _local_fit(centre_mm: np.ndarray, mk_centres: np.ndarray, mk_mm: np.ndarray, mk_px: np.ndarray,
               pitch_mm: float, exclude: int | None = None, min_markers: int = 2) -> np.ndarray | None:
    """The homography board mm -> px from the markers within LOCAL_RADIUS pitches of
    ``centre_mm`` (at least ``min_markers``: the nearest ones otherwise)."""
    d = np.linalg.norm(mk_centres - centre_mm, axis=1)
    if exclude is not None:
        d[exclude] = np.inf
    order = np.argsort(d)
    near = [k for k in order if d[k] <= LOCAL_RADIUS * pitch_mm]
    if len(near) < min_markers:
        near = [k for k in order[:min_markers] if np.isfinite(d[k])]
    if not near:
        return None
    src, dst = mk_mm[near].reshape(-1, 2), mk_px[near].reshape(-1, 2)
    if len(near) == 1:
        # one marker: an affine map (a homography from 4 points extrapolates its corner
        # noise several-fold to the next marker)
        A = np.column_stack([src, np.ones(len(src))])
        M, *_ = np.linalg.lstsq(A, dst, rcond=None)
        return np.vstack([M.T, [0.0, 0.0, 1.0]])
    return _homography(src, dst)


def consistent_markers(board: Board, ids: np.ndarray, corners_px: np.ndarray) -> tuple[np.ndarray, int]:
    """Which detected markers agree with the board layout: (keep (M,) bool, n_rejected).

    Only ids the board has count (the caller filters). Each marker is predicted from the
    others near it on the board (LOCAL_RADIUS marker pitches; a homography from two or more
    markers, an affine map from one) and must lie where the layout puts it: its centre
    within MARKER_TOL x its side (+ 0.5 px), its corners within half a side (a turned or
    mirrored copy fails), its size within 35 %. The worst failing marker is dropped and the
    rest judged again, until every kept one agrees with the kept others; an id seen twice
    keeps the copy that agrees. A single marker cannot be checked: it is rejected (it
    alone cannot make a pose either). A wrong, foreign or duplicated id never makes a corner.
    """
    M = len(ids)
    if M == 0:
        return np.zeros(0, bool), 0
    if M == 1:
        return np.zeros(1, bool), 1
    lay_ids, lay_mm, _ = marker_layout(board)
    index = {int(i): k for k, i in enumerate(lay_ids)}
    mm = np.stack([lay_mm[index[int(i)]] for i in ids])
    centres = mm.mean(axis=1)
    side = np.linalg.norm(np.roll(corners_px, -1, axis=1) - corners_px, axis=2).mean(axis=1)
    pitch = _marker_pitch_mm(board)
    keep = np.ones(M, bool)

    def badness(k: int) -> float:
        others = np.flatnonzero(keep & (np.arange(M) != k) & (ids != ids[k]))
        if len(others) == 0:
            return np.inf
        H = _local_fit(centres[k], centres[others], mm[others], corners_px[others], pitch)
        if H is None:
            return np.inf
        pred = _apply(H, mm[k])
        c_err = np.linalg.norm(pred.mean(axis=0) - corners_px[k].mean(axis=0))
        k_err = np.linalg.norm(pred - corners_px[k], axis=1).max()
        s_pred = np.linalg.norm(np.roll(pred, -1, axis=0) - pred, axis=1).mean()
        size = abs(np.log(max(side[k], 1e-9) / max(s_pred, 1e-9)))
        return float(max(c_err / (MARKER_TOL * side[k] + 0.5), k_err / (0.5 * side[k] + 0.5), size / 0.35))

    while keep.sum() >= 2:
        bad = np.array([badness(k) if keep[k] else -np.inf for k in range(M)])
        worst = int(np.argmax(bad))
        if bad[worst] <= 1.0:
            break
        keep[worst] = False
    if keep.sum() < 2:
        keep[:] = False
    # an id seen twice that both agree (impossible in practice): the first
    for i in np.unique(ids[keep]):
        dup = np.flatnonzero(keep & (ids == i))
        keep[dup[1:]] = False
    return keep, int(M - keep.sum())


def _spread_ok(obj_mm: np.ndarray, board: Board) -> bool:
    if len(obj_mm) < MIN_POINTS:
        return False
    q = obj_mm[:, :2] - obj_mm[:, :2].mean(axis=0)
    sv = np.linalg.svd(q, compute_uv=False)
    return bool(sv[1] / np.sqrt(len(q)) >= MIN_SPREAD_FRAC * board.pitch_mm / 2.0)


def _saddle_box_mm(board: Board) -> float:
    """Half-side of the box around a corner inside which the board is a chessboard saddle
    once the marker / tag-data pixels are left out (:func:`_excluded_rects_mm`)."""
    if board.kind == "charuco":
        return 0.75 * board.pitch_mm            # the four squares around the corner
    return board.spacing * board.pitch_mm       # Kalibr's corner square


def _excluded_rects_mm(board: Board) -> np.ndarray:
    """(R, 4) x0, y0, x1, y1 board regions that are not saddle: ChArUco markers, AprilGrid
    tag data (the tag inside its black border, :func:`_marker_margin_mm`)."""
    _, corners, _ = marker_layout(board)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    if board.kind == "aprilgrid":
        b = _tag_border_mm(board)
        lo, hi = lo + b, hi - b
    return np.column_stack([lo, hi])


GUARD_PX = 2.0  # excluded regions are grown by this many px (blur, homography error) ...
#: ... but by at most this fraction of the white margin between the corner's squares and the
#: markers (tag data): at 320x240 a ChArUco margin is 2-3 px, and a 2 px guard left the white
#: quadrants of the saddle almost no pixels (measured on synth IR, 5 views of
#: charuco:6x5:50:37 at 0.45-0.9 m: median / RMS corner error 0.144 / 0.450 px with the 2 px
#: guard; 15 views: 0.088 / 0.183 px at a full margin, 0.048 / 0.069 px at 0.3 of it, no better
#: below; the checkerboard's is 0.049 px)
GUARD_MARGIN_FRAC = 0.3


def _refine(grey: np.ndarray, pts: np.ndarray, obj_mm: np.ndarray, Hs: list[np.ndarray],
            board: Board) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Saddle-refine (N, 2) corners at full resolution; returns (points, refined (N,) bool, quality).

    The window is a disc over the box of :func:`_saddle_box_mm` around each corner, its
    pixels mapped to the board by the corner's local homography; pixels within GUARD_PX of
    the box edge, or within the smaller of GUARD_PX and GUARD_MARGIN_FRAC x the white margin
    of a marker (tag data), get weight 0."""
    from .checkerboard import WINDOW_MAX_PX, refine_saddle

    B = _saddle_box_mm(board)
    K = len(pts)
    X0 = obj_mm[:, :2]
    Hinv = np.full((K, 3, 3), np.nan)
    u = np.zeros((K, 2))
    v = np.zeros((K, 2))
    box_px = np.zeros(K)
    mm_per_px = np.zeros(K)
    with np.errstate(all="ignore"):  # a degenerate local homography: that corner is not refined
        for k, (H, X) in enumerate(zip(Hs, X0)):
            try:
                Hinv[k] = np.linalg.inv(H)
            except np.linalg.LinAlgError:
                continue
            q = _apply(H, np.array([X, X + [B, 0], X - [B, 0], X + [0, B], X - [0, B]]))
            d = q[1:] - q[0]
            n = np.linalg.norm(d, axis=1)
            u[k], v[k] = d[0] / n[0], d[2] / n[2]
            box_px[k] = n.min()
            mm_per_px[k] = B / n.mean()
    bad = ~(np.all(np.isfinite(Hinv), axis=(1, 2)) & np.isfinite(box_px) & np.isfinite(mm_per_px))
    box_px[bad], mm_per_px[bad], u[bad], v[bad] = 0.0, 0.0, 0.0, 0.0
    quality: dict[str, Any] = {"saddle_box_px": float(np.median(box_px))}
    rects = _excluded_rects_mm(board)
    rc = 0.5 * (rects[:, :2] + rects[:, 2:])
    near = [np.argsort(np.linalg.norm(rc - X, axis=1))[:4] for X in X0]
    R_k = np.stack([rects[i] for i in near])  # (K, 4, 4)
    guard = GUARD_PX * mm_per_px
    guard_mk = np.minimum(guard, GUARD_MARGIN_FRAC * _marker_margin_mm(board))

    use = (box_px >= MIN_SADDLE_PX) & ~bad
    if not use.any():
        return pts, np.zeros(K, bool), {**quality, "amplitude": np.full(K, np.nan), "box_px": box_px}
    idx = np.flatnonzero(use)
    Hi, C, Rk, g, gm = Hinv[idx], X0[idx], R_k[idx], guard[idx][:, None], guard_mk[idx][:, None]

    def weight(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(k, P) window pixels -> 1 where the board is a saddle around the corner, else 0."""
        den = Hi[:, 2, 0:1] * X + Hi[:, 2, 1:2] * Y + Hi[:, 2, 2:3]
        bx = (Hi[:, 0, 0:1] * X + Hi[:, 0, 1:2] * Y + Hi[:, 0, 2:3]) / den
        by = (Hi[:, 1, 0:1] * X + Hi[:, 1, 1:2] * Y + Hi[:, 1, 2:3]) / den
        ok = (np.abs(bx - C[:, :1]) <= B - g) & (np.abs(by - C[:, 1:2]) <= B - g)
        for j in range(Rk.shape[1]):
            r = Rk[:, j]
            ok &= ~((bx >= r[:, :1] - gm) & (bx <= r[:, 2:3] + gm) & (by >= r[:, 1:2] - gm) & (by <= r[:, 3:4] + gm))
        return ok.astype(float)

    top = float(np.iinfo(grey.dtype).max) if grey.dtype.kind in "ui" else None
    rad = np.minimum(np.sqrt(2.0) * box_px, WINDOW_MAX_PX)
    fit: dict[str, np.ndarray] = {}
    with np.errstate(all="ignore"):
        ref, good, sigma = refine_saddle(grey, pts[idx], u[idx], v[idx], rad[idx], invalid_value=top,
                                         pixel_weight=weight, out=fit)
    moved = np.linalg.norm(ref - pts[idx], axis=1)
    good &= moved <= SADDLE_MAX_MOVE * box_px[idx]
    out = pts.copy()
    out[idx[good]] = ref[good]
    done = np.zeros(K, bool)
    done[idx[good]] = True
    if good.any():
        quality["sigma_px"] = float(np.median(sigma[good]))
    # the fitted amplitude A > 0 when the (+x, +y) quadrant of the corner is dark
    # (refine_saddle's model with u, v along the board's x, y); signed so that > 0 is right
    amp = np.full(K, np.nan)
    d = 0.25 * min(B, _marker_margin_mm(board))
    dark = board.is_black(X0[:, 0] + d, X0[:, 1] + d)
    amp[idx] = np.where(dark[idx], 1.0, -1.0) * fit.get("amplitude", np.full(len(idx), np.nan))
    quality["amplitude"] = amp
    quality["box_px"] = box_px
    return out, done, quality


def _tag_border_mm(board: Board) -> float:
    """AprilGrid: width of a tag's black border (Kalibr's 2 of the 10 cells across a tag36h11 tag)."""
    _, _, bits = marker_layout(board)
    return board.pitch_mm * marker_border_bits(board) / bits.shape[1]


def _marker_margin_mm(board: Board) -> float:
    """The saddle's clean margin next to a corner: ChArUco, the white border of a square around
    its marker; AprilGrid, the tag's black border (or the corner square, if smaller)."""
    if board.kind == "charuco":
        return (board.pitch_mm - board.marker_mm) / 2.0
    return min(_tag_border_mm(board), board.spacing * board.pitch_mm)


GROW_RADIUS = 2.6      # board points within this many marker pitches predict a missing one
GROW_MAX_MOVE = 0.3    # a grown corner's fit may move this x its box half-side from the prediction
GROW_MIN_AMPLITUDE = 0.3  # ... and must have the right polarity, at least this x the median amplitude


def _grow(grey: np.ndarray, board: Board, pids: np.ndarray, pts: np.ndarray, amp_ref: float,
          rounds: int = 4) -> tuple[np.ndarray, np.ndarray, int]:
    """Board points the markers did not give: predicted from the local homography of the
    detected points around them (ids from the checked markers), kept when a saddle of the
    right polarity is fitted there (module docstring). Returns (ids, px, n_added)."""
    obj = board.object_points()
    h, w = grey.shape
    have = {int(i): p for i, p in zip(pids, pts)}
    pitch = _marker_pitch_mm(board)
    step = board.pitch_mm  # charuco: the square; aprilgrid: the tag side (the gap is smaller)
    tried: set[int] = set()
    n0 = len(have)
    for _ in range(rounds):
        ids_h = np.array(sorted(have), int)
        px_h = np.stack([have[i] for i in ids_h])
        cand, Hs, preds = [], [], []
        for i in range(board.n_points):
            if i in have or i in tried:
                continue
            dist = np.linalg.norm(obj[ids_h, :2] - obj[i, :2], axis=1)
            if dist.min() > 1.05 * step:  # one step out from the points found: no long extrapolation
                continue
            near = np.flatnonzero(dist <= GROW_RADIUS * pitch)
            if len(near) < 4 or not _spread_ok(np.vstack([obj[ids_h[near]]] * 2), board):
                continue
            H = _homography(obj[ids_h[near], :2], px_h[near])
            if H is None:
                continue
            p = _apply(H, obj[i:i + 1, :2])[0]
            if not (2.0 <= p[0] <= w - 3.0 and 2.0 <= p[1] <= h - 3.0):
                continue
            cand.append(i)
            Hs.append(H)
            preds.append(p)
        if not cand:
            break
        tried.update(cand)
        preds_a = np.array(preds)
        ref, done, q = _refine(grey, preds_a, obj[cand], Hs, board)
        moved = np.linalg.norm(ref - preds_a, axis=1)
        ok = (done & (moved <= GROW_MAX_MOVE * q["box_px"])
              & (q["amplitude"] >= GROW_MIN_AMPLITUDE * amp_ref))
        for k in np.flatnonzero(ok):
            have[cand[k]] = ref[k]
        if not ok.any():
            break
    ids_o = np.array(sorted(have), int)
    return ids_o, np.stack([have[i] for i in ids_o]), len(have) - n0


def detect_coded(image: np.ndarray, board: Board, *, camera: str = "rgb", view: str = "",
                 upsample: float | None = None, fast_large: bool | None = None, refine: str = "saddle",
                 enhance: str = "percentile", image_path: str = "", image_sha256: str = "") -> Detection:
    """Detect a ChArUco board or an AprilGrid in one RGB or IR image (module docstring).

    image : (h, w) or (h, w, 3) BGR, uint8 / uint16 / float. camera : ``"rgb"`` or ``"ir"``.
    upsample, fast_large : as :func:`tofcal.detect.checkerboard.detect_checkerboard`.
    refine : ``"saddle"`` (default) or ``"none"`` (OpenCV's corners as they are).
    Returns a :class:`Detection` whose ids index ``board.object_points()`` (any subset: a
    partial view), ascending, points in original-image px; found when the points constrain
    a pose (>= MIN_POINTS, not collinear). Never raises for bad image content.
    quality: method, scale, prep, n_markers (layout-consistent), rejected_markers,
    corners_off_prediction, refined (saddle-refined corners), saddle_box_px (median window
    half-side), sigma_px, grown (corners added by growing), time_s.
    """
    import cv2

    from .checkerboard import (_lcn_sigma, _resample, _scale_of, grid_attempts, local_contrast, prepare_image,
                               start_detection)

    if not board.coded:
        raise InputError(f"detect_coded needs a charuco or aprilgrid board, got a {board.kind} board")
    source, t0, a, det = start_detection(image, camera=camera, refine=refine, view=view, image_path=image_path,
                                         image_sha256=image_sha256)
    try:
        grey, g8, stats = prepare_image(a, camera=camera, source=source, enhance=enhance)
    except InputError as e:
        det.error = str(e)
        return det
    det.quality.update(stats)
    h, w = grey.shape
    attempts: list[tuple[str, float]] = []
    for _, prep, f in grid_attempts(w, h, camera, upsample, fast_large, half_first=(refine == "saddle")):
        if (prep, f) not in attempts:
            attempts.append((prep, f))
    if camera == "ir":
        # ToF IR is noisy: upsampled, its shot noise makes speckles that the marker
        # thresholding joins to the marker outlines (no quadrilateral is found); a Gaussian
        # of IR_SMOOTH_PX original px first. Measured on 320x240 synth IR, an AprilGrid 3x2
        # view: 6 of 6 tags against 1 of 6 (3x, sigma 1.2 px). Both versions are searched.
        attempts = [x for a in attempts for x in (a, (a[0] + "+smooth", a[1]))]
    n_all = board.n_markers
    prepared: dict[str, np.ndarray] = {"stretch": g8}
    best = None
    found: dict[int, np.ndarray] = {}   # union over the attempts: id -> corners (original px)
    for prep, f in attempts:
        base = prep.split("+")[0]
        if base not in prepared:
            prepared[base] = local_contrast(g8, _lcn_sigma(h, base))
        img = _resample(prepared[base], f)
        if prep.endswith("+smooth"):
            img = cv2.GaussianBlur(img, (0, 0), IR_SMOOTH_PX * f)
        aruco = _aruco_detector(board, camera, scale=f, side_px=max(img.shape))
        ids, corners = _markers(aruco, img, board)
        if len(ids) == 0:
            continue
        fx, fy = _scale_of(g8, img)
        c_orig = np.stack([(corners[..., 0] + 0.5) / fx - 0.5, (corners[..., 1] + 0.5) / fy - 0.5], axis=-1)
        keep, n_rej = consistent_markers(board, ids, c_orig)
        for i, c in zip(ids[keep], c_orig[keep]):
            found.setdefault(int(i), c)
        if best is None or keep.sum() > best[0]:
            best = (int(keep.sum()), prep, f, img, n_rej)
        if len(found) >= n_all:
            break
    if best is not None and len(found) > best[0]:
        # the union of the attempts, checked once more as a whole
        ids_u = np.array(sorted(found), int)
        c_u = np.stack([found[i] for i in ids_u])
        keep, _ = consistent_markers(board, ids_u, c_u)
        ids_u, c_u = ids_u[keep], c_u[keep]
    elif best is not None:
        ids_u = np.array(sorted(found), int)
        c_u = np.stack([found[i] for i in ids_u]) if len(ids_u) else np.zeros((0, 4, 2))
    if best is None or len(ids_u) < 2:
        n = 0 if best is None else len(ids_u)
        det.error = (f"{source}: no {board.kind} board found ({n} layout-consistent markers of {n_all}; "
                     "board not in view, too small, or too blurred)")
        det.quality["time_s"] = time.perf_counter() - t0
        return det
    _, prep, f, img, n_rej = best
    n_mk = len(ids_u)
    ids, c_orig = ids_u, c_u
    fx, fy = _scale_of(g8, img)
    corners = np.stack([(c_orig[..., 0] + 0.5) * fx - 0.5, (c_orig[..., 1] + 0.5) * fy - 0.5], axis=-1)
    lay_ids, lay_mm, _ = marker_layout(board)
    index = {int(i): k for k, i in enumerate(lay_ids)}
    mk_mm = np.stack([lay_mm[index[int(i)]] for i in ids])
    mk_centres = mk_mm.mean(axis=1)
    obj_all = board.object_points()
    if board.kind == "charuco":
        cd = cv2.aruco.CharucoDetector(cv2_charuco_board(board))
        cc, ci, _, _ = cd.detectBoard(img, markerCorners=tuple(c.reshape(1, 4, 2).astype(np.float32) for c in corners),
                                      markerIds=ids.reshape(-1, 1).astype(np.int32))
        if ci is None or len(ci) == 0:
            pids, pts = np.zeros(0, int), np.zeros((0, 2))
        else:
            pids = np.asarray(ci, int).reshape(-1)
            p = np.asarray(cc, float).reshape(-1, 2)
            pts = np.column_stack([(p[:, 0] + 0.5) / fx - 0.5, (p[:, 1] + 0.5) / fy - 0.5])
        side_mm = board.pitch_mm
    else:
        pids = board.tag_corner_ids(ids).reshape(-1)
        pts = c_orig.reshape(-1, 2)
        side_mm = board.pitch_mm
    # every corner near its prediction from the markers around it
    keep = np.ones(len(pids), bool)
    Hs: list[np.ndarray] = []
    pitch = _marker_pitch_mm(board)
    for k, (i, p) in enumerate(zip(pids, pts)):
        H = _local_fit(obj_all[i, :2], mk_centres, mk_mm, c_orig, pitch)
        if H is None:
            keep[k] = False
            Hs.append(np.eye(3))
            continue
        Hs.append(H)
        pred = _apply(H, obj_all[i:i + 1, :2])[0]
        scale = np.linalg.norm(_apply(H, obj_all[i:i + 1, :2] + [side_mm, 0])[0] - pred)
        keep[k] = np.linalg.norm(p - pred) <= CORNER_TOL * scale + 0.5
    n_off = int((~keep).sum())
    pids, pts = pids[keep], pts[keep]
    Hs = [H for H, k in zip(Hs, keep) if k]
    inside = (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= h - 0.5)
    pids, pts, Hs = pids[inside], pts[inside], [H for H, k in zip(Hs, inside) if k]
    method = f"aruco{'' if prep == 'stretch' else '-' + prep}" + ("" if f == 1.0 else f"@{f:.3g}x")
    quality: dict[str, Any] = {"method": method, "scale": f, "prep": prep, "n_markers": n_mk,
                               "rejected_markers": n_rej, "corners_off_prediction": n_off}
    flags: list[str] = []
    if n_rej:
        flags.append(f"{n_rej} markers not consistent with the board layout (wrong or foreign ids) left out")
    if refine == "saddle" and len(pts):
        pts, done, q = _refine(grey, pts, obj_all[pids], Hs, board)
        amp, _ = q.pop("amplitude"), q.pop("box_px")
        quality.update(q)
        quality["refined"] = int(done.sum())
        if done.any():
            method += "+saddle"
            good_amp = amp[done & (amp > 0)]
            if len(good_amp) >= 2 and len(pids) >= 4:
                pids, pts, n_grown = _grow(grey, board, pids, pts, float(np.median(good_amp)))
                quality["grown"] = n_grown
    order = np.argsort(pids, kind="stable")
    pids, pts = pids[order], pts[order]
    quality["method"] = method
    quality["time_s"] = time.perf_counter() - t0
    det.ids, det.points_px, det.method = pids, pts, method
    det.quality.update(quality)
    det.flags = flags
    if not _spread_ok(obj_all[pids], board):
        det.error = (f"{source}: {board.kind} board seen with {len(pids)} corners from {n_mk} markers: too few "
                     f"(or all on one line) to constrain a pose (need >= {MIN_POINTS})")
        return det
    det.found = True
    return det


def detect_opencv_only(image: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: OpenCV's detector alone on the image as it is (16-bit / float scaled
    min-max to 8 bit, no enhancement, no upsampling, no layout check): ChArUco through
    ``cv2.aruco.CharucoDetector.detectBoard``, AprilGrid through ``ArucoDetector`` with its
    default parameters (but Kalibr's 2-bit tag border) and SUBPIX corner refinement.
    Returns (ids (N,), px (N, 2))."""
    import cv2

    g = np.asarray(image)
    if g.ndim == 3:
        g = cv2.cvtColor(g, cv2.COLOR_BGR2GRAY)
    if g.dtype != np.uint8:
        g = g.astype(np.float64)
        lo, hi = float(g.min()), float(g.max())
        g = np.clip((g - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255).astype(np.uint8)
    if board.kind == "charuco":
        cd = cv2.aruco.CharucoDetector(cv2_charuco_board(board))
        cc, ci, _, _ = cd.detectBoard(g)
        if ci is None or len(ci) == 0:
            return np.zeros(0, int), np.zeros((0, 2))
        return np.asarray(ci, int).reshape(-1), np.asarray(cc, float).reshape(-1, 2)
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.markerBorderBits = marker_border_bits(board)  # Kalibr's print: 2
    d = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(_dictionary_id(board.dictionary)), p)
    corners, ids, _ = d.detectMarkers(g)
    if ids is None:
        return np.zeros(0, int), np.zeros((0, 2))
    ids = np.asarray(ids, int).reshape(-1)
    ok = ids < board.cols * board.rows
    c = np.asarray(corners, float).reshape(-1, 4, 2)[ok]
    return board.tag_corner_ids(ids[ok]).reshape(-1), c.reshape(-1, 2)
