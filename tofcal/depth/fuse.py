"""Dense depth in a colour camera: the registered ToF depth, filled and fused with stereo
(``tofcal fuse``).

For one frame (:func:`fuse_depth`, pure on arrays) the registered ToF depth of LEFT
(:func:`tofcal.depth.register.register_depth`: NaN where the ToF gave nothing) is made dense
with the colour images of LEFT and RIGHT, by one of two methods:

- ``recipe``, the robot's four steps, each selectable: bilinear interpolation inside surfaces
  (along rows and columns, only between two samples of one surface), fill from stereo
  (:func:`stereo_depth`: the calibrated pair rectified, StereoSGBM, a left-right consistency
  check, the disparity turned into LEFT's z-depth at LEFT's own pixels), fill of the remaining
  holes with the median depth of their colour segment (mean-shift filtering, connected
  segments) and a median filter.
- ``guided`` (the default): every hole is filled from the sample it is nearest to along a
  colour-weighted geodesic path (:func:`geodesic_fill`), so a hole pixel takes a surface
  from its own side of a colour edge and never a mix of two surfaces; a stereo depth is a
  seed only where the ToF has no data for far around (the dark patch, outside the ToF's
  field of view) and agrees with its LR check.

The confidence (uint8, higher = more trusted) says where each value came from and how far it
is from what was measured (docs/fuse.md). :func:`score_depth` measures a depth map against
the truth as the tests and docs/fuse.md do. Frames and units: docs/conventions.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..camera import CameraModel
from ..errors import InputError

METHODS = ("recipe", "guided")
RECIPE_STAGES = ("registered", "interpolated", "stereo", "segment", "median")
#: FusedDepth.source codes
NONE, TOF, INTERPOLATED, STEREO, SEGMENT, PROPAGATED_TOF, PROPAGATED_STEREO = range(7)
SOURCE_NAMES = {NONE: "none", TOF: "tof", INTERPOLATED: "interpolated", STEREO: "stereo", SEGMENT: "segment",
                PROPAGATED_TOF: "propagated from tof", PROPAGATED_STEREO: "propagated from stereo"}


@dataclass(frozen=True)
class StereoPair:
    """The two colour cameras of a calibration: X_right = R_right_left X_left + t_right_left_mm."""

    left: str
    right: str
    left_model: CameraModel
    right_model: CameraModel
    R_right_left: np.ndarray
    t_right_left_mm: np.ndarray

    @classmethod
    def from_calib(cls, calib: dict[str, Any], *, left: str | None = None, right: str | None = None,
                   source: str = "calibration") -> "StereoPair":
        """left : default the reference; right : default the first other colour camera. InputError
        naming ``source`` for a camera it lacks, one without extrinsics or not a colour camera."""
        from ..formats.results import rig_view

        rv = rig_view(calib)
        cams = rv["cameras"]
        left = rv["reference"] if left is None else left
        if right is None:
            others = [n for n, c in cams.items() if c.get("kind") == "color" and n != left]
            if not others:
                raise InputError(f"{source}: no second colour camera for stereo (cameras: {', '.join(cams)})")
            right = others[0]
        for name in (left, right):
            if name not in cams:
                raise InputError(f"{source}: no camera {name!r} (cameras: {', '.join(cams)})")
            if cams[name].get("kind") != "color":
                raise InputError(f"{source}: camera {name!r} is not a colour camera")
            if "extrinsics" not in cams[name]:
                raise InputError(f"{source}: camera {name!r} has no extrinsics (pose in the rig)")
        if left == right:
            raise InputError(f"{source}: the stereo camera must differ from {left!r}")
        try:
            lm = CameraModel.from_dict(cams[left], name=left)
            rm = CameraModel.from_dict(cams[right], name=right)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None
        if lm.lens_model == "fisheye" or rm.lens_model == "fisheye":
            raise InputError(f"{source}: stereo rectification of fisheye cameras is not supported")
        e_l, e_r = cams[left]["extrinsics"], cams[right]["extrinsics"]
        R_ref_l, t_ref_l = np.asarray(e_l["R"], float), np.asarray(e_l["t_mm"], float)
        R_ref_r, t_ref_r = np.asarray(e_r["R"], float), np.asarray(e_r["t_mm"], float)
        return cls(left, right, lm, rm, R_ref_r.T @ R_ref_l, R_ref_r.T @ (t_ref_l - t_ref_r))


@dataclass(frozen=True)
class FuseOptions:
    """method : ``guided`` (default) or ``recipe``; stages : the recipe's stages to run after
    ``registered`` (any of interpolated, stereo, segment, median; default all), or for
    ``guided`` whether stereo seeds are used (``stereo`` in stages);
    edge_threshold : relative depth difference above which two samples are different surfaces
    (as tofcal register's, 3 %); max_gap_px : the longest run the recipe's interpolation bridges;
    num_disparities / block_size : StereoSGBM's; lr_max_px : left-right consistency tolerance;
    stereo_min_hole_px : guided: a stereo depth is a seed only this far (px) from any ToF
    sample, stereo_sigma_px its disparity noise, stereo_disagree how many of its depth sigmas
    it must differ from the ToF propagated there, stereo_min_area_px the smallest region of
    such pixels; color_weight : guided: geodesic cost of one unit of colour difference (Lab,
    per step) relative to one pixel of distance; median_px : the recipe's median filter size (3 or 5)."""

    method: str = "guided"
    stages: tuple[str, ...] = ("interpolated", "stereo", "segment", "median")
    edge_threshold: float = 0.03
    max_gap_px: int = 24
    num_disparities: int = 64
    block_size: int = 5
    lr_max_px: float = 1.0
    stereo_min_hole_px: float = 12.0
    stereo_sigma_px: float = 0.5
    stereo_disagree: float = 5.0
    stereo_min_area_px: int = 200
    color_weight: float = 8.0
    median_px: int = 5

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"fuse: method must be one of {', '.join(METHODS)}, got {self.method!r}")
        bad = [s for s in self.stages if s not in RECIPE_STAGES[1:]]
        if bad:
            raise InputError(f"fuse: unknown stage {bad[0]!r}; stages: {', '.join(RECIPE_STAGES[1:])}")
        if not 0 < float(self.edge_threshold) < 1:
            raise InputError(f"fuse: edge threshold must be in (0, 1), got {self.edge_threshold}")
        if int(self.num_disparities) < 16 or int(self.num_disparities) % 16:
            raise InputError(f"fuse: num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        if int(self.block_size) < 1 or int(self.block_size) % 2 == 0:
            raise InputError(f"fuse: block size must be odd, got {self.block_size}")
        if int(self.median_px) not in (3, 5):
            raise InputError(f"fuse: median filter size must be 3 or 5, got {self.median_px}")
        if float(self.color_weight) < 0:
            raise InputError(f"fuse: colour weight must be >= 0, got {self.color_weight}")


@dataclass
class FusedDepth:
    """One dense depth map of LEFT.

    depth_mm : (h, w) float64 z-depth in LEFT's frame, NaN = no value; confidence : (h, w)
    uint8, 0 = no value, higher = more trusted (docs/fuse.md); source : (h, w) uint8, where each
    value came from (``SOURCE_NAMES``); stages : the depth after each stage, by name, in order.
    """

    depth_mm: np.ndarray
    confidence: np.ndarray
    source: np.ndarray
    stages: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def coverage(self) -> float:
        return float(np.isfinite(self.depth_mm).mean())


# --- stereo -------------------------------------------------------------------------------------


@dataclass
class StereoDepth:
    """depth_mm : (h, w) LEFT's z-depth from stereo at LEFT's pixels, NaN where the match failed
    or the LR check rejected it; lr_px : (h, w) |left disparity - right disparity| there (px)."""

    depth_mm: np.ndarray
    lr_px: np.ndarray


def _grey8(img: np.ndarray) -> np.ndarray:
    import cv2

    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(a if a.dtype == np.uint8 else cv2.normalize(a, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8),
                         cv2.COLOR_BGR2GRAY)
    if a.dtype != np.uint8:
        a = cv2.normalize(a, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return a


def stereo_depth(left_img: np.ndarray, right_img: np.ndarray, pair: StereoPair, *,
                 options: FuseOptions = FuseOptions()) -> StereoDepth:
    """LEFT's z-depth from the calibrated pair at LEFT's own pixels.

    The pair is rectified with ``cv2.stereoRectify`` (both cameras' intrinsics and
    ``R_right_left, t_right_left``), matched with StereoSGBM both ways (the right disparity by
    cv2.ximgproc's right matcher), a disparity kept where the two agree within ``lr_max_px``;
    each LEFT pixel is mapped to its rectified position (``cv2.undistortPoints`` with R1, P1),
    the disparity sampled there (nearest), triangulated in the rectified frame and rotated back
    into LEFT's frame (its z is the depth). left_img, right_img : (h, w[, 3]) of each camera's size.
    """
    import cv2

    lm, rm = pair.left_model, pair.right_model
    for img, m in ((left_img, lm), (right_img, rm)):
        if np.asarray(img).shape[:2] != (m.height, m.width):
            raise InputError(f"image of {m.name!r} is {np.asarray(img).shape[1]}x{np.asarray(img).shape[0]} px; "
                             f"the calibration's is {m.width}x{m.height}")
    size = lm.image_size
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(lm.K, lm.dist_array, rm.K, rm.dist_array, size,
                                                pair.R_right_left, pair.t_right_left_mm.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    m1 = cv2.initUndistortRectifyMap(lm.K, lm.dist_array, R1, P1, size, cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(rm.K, rm.dist_array, R2, P2, size, cv2.CV_32FC1)
    gl = cv2.remap(_grey8(left_img), m1[0], m1[1], cv2.INTER_LINEAR)
    gr = cv2.remap(_grey8(right_img), m2[0], m2[1], cv2.INTER_LINEAR)
    # a horizontal baseline: rectified right sees LEFT's points shifted left (positive disparity)
    nd, bs = int(options.num_disparities), int(options.block_size)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
                                 disp12MaxDiff=-1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    dl = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    right_matcher = cv2.ximgproc.createRightMatcher(sgbm)
    dr = -right_matcher.compute(gr, gl).astype(np.float32) / 16.0
    h, w = dl.shape
    with np.errstate(invalid="ignore"):
        ok = dl > 0
        xs = np.arange(w)[None, :] - dl
        xi = np.rint(np.where(ok, xs, -1)).astype(int)
        inside = ok & (xi >= 0) & (xi < w)
        rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
        lr = np.full((h, w), np.inf, np.float32)
        lr[inside] = np.abs(dl[inside] - dr[rows[inside], xi[inside]])
        good = inside & (lr <= float(options.lr_max_px))
    # LEFT's pixels -> rectified pixels; sample the disparity there
    from ..geometry import pixel_grid

    px = pixel_grid(w, h).astype(np.float64)
    rect = cv2.undistortPoints(px.reshape(-1, 1, 2), lm.K, lm.dist_array, R=R1, P=P1).reshape(h, w, 2)
    ui = np.rint(rect[..., 0]).astype(int)
    vi = np.rint(rect[..., 1]).astype(int)
    inn = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    uc, vc = np.clip(ui, 0, w - 1), np.clip(vi, 0, h - 1)
    d = np.where(inn & good[vc, uc], dl[vc, uc], np.nan)
    lr_at = np.where(inn, lr[vc, uc], np.inf)
    # triangulate in the rectified frame: X_rect = Q (u, v, d, 1); back to LEFT: X = R1^T X_rect
    hom = np.stack([rect[..., 0], rect[..., 1], d, np.ones_like(d)], -1) @ Q.T
    with np.errstate(invalid="ignore", divide="ignore"):
        X_rect = hom[..., :3] / hom[..., 3:4]
    z = (X_rect @ R1)[..., 2]  # row-vector form of R1^T X_rect
    with np.errstate(invalid="ignore"):
        z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    return StereoDepth(z, np.where(np.isfinite(z), lr_at, np.inf))


# --- the recipe's stages ----------------------------------------------------------------------------


def _runs(valid: np.ndarray, axis: int):
    """For each pixel, the index along ``axis`` of the nearest valid pixel before / after it
    (-1 / n when none)."""
    v = np.moveaxis(valid, axis, -1)
    n = v.shape[-1]
    idx = np.arange(n)
    before = np.maximum.accumulate(np.where(v, idx, -1), axis=-1)
    after = np.minimum.accumulate(np.where(v, idx, n)[..., ::-1], axis=-1)[..., ::-1]
    return np.moveaxis(before, -1, axis), np.moveaxis(after, -1, axis)


def interpolate_inside(depth_mm: np.ndarray, *, edge_threshold: float = 0.03, max_gap_px: int = 24) -> np.ndarray:
    """Bilinear interpolation inside surfaces: a hole pixel between two samples of its row
    (column) that lie within ``edge_threshold`` of each other and at most ``max_gap_px`` apart
    gets the linear interpolation between them; the row and column values are averaged,
    weighted by the inverse of their gap. Never across a depth edge (two samples more than the
    threshold apart) or into a hole wider than the gap. (h, w) in, (h, w) out, NaN = no value."""
    d = np.asarray(depth_mm, float)
    valid = np.isfinite(d)
    out = d.copy()
    total = np.zeros(d.shape)
    weight = np.zeros(d.shape)
    h, w = d.shape
    for axis, n in ((1, w), (0, h)):
        b, a = _runs(valid, axis)
        pos = np.arange(n).reshape((1, n) if axis == 1 else (n, 1))
        ok = ~valid & (b >= 0) & (a < n) & (a - b <= max_gap_px)
        bi, ai = np.clip(b, 0, n - 1), np.clip(a, 0, n - 1)
        if axis == 1:
            rows = np.arange(h)[:, None]
            zb, za = d[rows, bi], d[rows, ai]
        else:
            cols = np.arange(w)[None, :]
            zb, za = d[bi, cols], d[ai, cols]
        with np.errstate(invalid="ignore", divide="ignore"):
            ok &= np.abs(za - zb) <= edge_threshold * np.fmin(za, zb)
            t = (pos - b) / np.maximum(a - b, 1)
            val = zb + t * (za - zb)
            wt = 1.0 / np.maximum(a - b, 1)
        total += np.where(ok, val * wt, 0.0)
        weight += np.where(ok, wt, 0.0)
    fill = ~valid & (weight > 0)
    out[fill] = total[fill] / weight[fill]
    return out


def color_segments(image: np.ndarray, *, spatial_px: int = 8, color_radius: float = 16.0,
                   max_step: float = 6.0) -> np.ndarray:
    """(h, w) int32 segment labels: the image mean-shift filtered (``cv2.pyrMeanShiftFiltering``,
    ``spatial_px``, ``color_radius``), then 4-connected regions whose neighbouring filtered
    colours differ by at most ``max_step`` (per channel, max)."""
    import cv2
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = img if img.dtype == np.uint8 else cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    f = cv2.pyrMeanShiftFiltering(img, spatial_px, color_radius).astype(np.int16)
    h, w = f.shape[:2]
    idx = np.arange(h * w).reshape(h, w)
    src, dst = [], []
    for a, b, fa, fb in ((idx[:, :-1], idx[:, 1:], f[:, :-1], f[:, 1:]), (idx[:-1], idx[1:], f[:-1], f[1:])):
        same = np.abs(fa - fb).max(-1) <= max_step
        src.append(a[same])
        dst.append(b[same])
    s, t = np.concatenate(src), np.concatenate(dst)
    g = coo_matrix((np.ones(len(s), np.int8), (s, t)), shape=(h * w, h * w))
    _, labels = connected_components(g, directed=False)
    return labels.reshape(h, w).astype(np.int32)


def segment_fill(depth_mm: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Each hole pixel gets the median depth of its colour segment's samples; a segment
    without samples takes the nearest sample (Euclidean), so nothing stays empty."""
    from scipy import ndimage

    d = np.asarray(depth_mm, float)
    valid = np.isfinite(d)
    out = d.copy()
    if not valid.any():
        return out
    n = int(labels.max()) + 1
    lab_valid = np.where(valid, labels, n)  # samples keep their label, holes go to a dummy one
    med = np.full(n + 1, np.nan)
    present = np.unique(labels[valid])
    med[present] = ndimage.median(d, labels=lab_valid, index=present)
    hole = ~valid
    out[hole] = med[labels[hole]]
    rest = ~np.isfinite(out)
    if rest.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
        out[rest] = d[iy[rest], ix[rest]]
    return out


def median_filter(depth_mm: np.ndarray, size: int = 5) -> np.ndarray:
    """cv2.medianBlur of the depth (float32; holes stay holes)."""
    import cv2

    d = np.asarray(depth_mm, float)
    valid = np.isfinite(d)
    m = cv2.medianBlur(np.where(valid, d, 0).astype(np.float32), int(size)).astype(float)
    return np.where(valid & (m > 0), m, np.where(valid, d, np.nan))


# --- the guided method ---------------------------------------------------------------------------


def _lab(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    f = img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else float(max(img.max(), 1)))
    f = cv2.GaussianBlur(f, (3, 3), 0)
    return cv2.cvtColor(f, cv2.COLOR_BGR2Lab)


def geodesic_fill(depth_mm: np.ndarray, image: np.ndarray, *, color_weight: float = 8.0,
                  sweeps: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every hole takes the value of the sample nearest to it along a geodesic path whose step
    cost is ``1 + color_weight * |delta Lab|`` per 8-neighbour step (sqrt(2) + ... diagonally):
    a hole pixel gets a surface from its own side of a colour edge, one sample's value, never a
    mix of two. Forward / backward raster sweeps (rows, then columns), ``sweeps`` times.

    depth_mm : (h, w), NaN = hole; image : (h, w[, 3]) the colour image. Returns (filled
    (h, w), cost (h, w): the geodesic cost to the sample, 0 at samples, seed (h, w) int64: the
    flat index of the sample each pixel took, -1 none)."""
    d = np.asarray(depth_mm, float)
    lab = _lab(image).astype(np.float64)
    h, w = d.shape
    valid = np.isfinite(d)
    dist = np.where(valid, 0.0, np.inf)
    seed = np.where(valid, np.arange(h * w).reshape(h, w), -1)
    cw = float(color_weight)
    # step costs to the previous row / column, per direction (dy or dx = -1, 0, 1)
    def cost(a: np.ndarray, b: np.ndarray, diag: bool) -> np.ndarray:
        return (np.sqrt(2.0) if diag else 1.0) + cw * np.sqrt(((a - b) ** 2).sum(-1))

    def relax(tgt_d, tgt_s, src_d, src_s, c):
        cand = src_d + c
        better = cand < tgt_d
        tgt_d[better] = cand[better]
        tgt_s[better] = src_s[better]

    for _ in range(int(sweeps)):
        for forward in (True, False):
            for r in (range(1, h) if forward else range(h - 2, -1, -1)):
                p = r - 1 if forward else r + 1
                relax(dist[r], seed[r], dist[p], seed[p], cost(lab[r], lab[p], False))
                for dx in (-1, 1):
                    tg, sr = slice(max(0, -dx), w - max(0, dx)), slice(max(0, dx), w - max(0, -dx))
                    relax(dist[r, tg], seed[r, tg], dist[p, sr], seed[p, sr], cost(lab[r, tg], lab[p, sr], True))
        for forward in (True, False):
            for c in (range(1, w) if forward else range(w - 2, -1, -1)):
                p = c - 1 if forward else c + 1
                relax(dist[:, c], seed[:, c], dist[:, p], seed[:, p], cost(lab[:, c], lab[:, p], False))
                for dy in (-1, 1):
                    tg, sr = slice(max(0, -dy), h - max(0, dy)), slice(max(0, dy), h - max(0, -dy))
                    relax(dist[tg, c], seed[tg, c], dist[sr, p], seed[sr, p], cost(lab[tg, c], lab[sr, p], True))
    filled = np.where(seed >= 0, d.ravel()[np.maximum(seed, 0)], np.nan)
    return filled, dist, seed


# --- one frame --------------------------------------------------------------------------------------


def _check_inputs(registered: np.ndarray, left_img: np.ndarray, right_img: np.ndarray | None,
                  pair: StereoPair | None) -> np.ndarray:
    d = np.asarray(registered, float)
    if d.ndim != 2:
        raise InputError(f"fuse: registered depth must be (h, w), got shape {d.shape}")
    li = np.asarray(left_img)
    if li.shape[:2] != d.shape:
        raise InputError(f"fuse: left image is {li.shape[1]}x{li.shape[0]} px; the registered depth is "
                         f"{d.shape[1]}x{d.shape[0]}")
    if pair is not None and (pair.left_model.height, pair.left_model.width) != d.shape:
        raise InputError(f"fuse: registered depth is {d.shape[1]}x{d.shape[0]} px; camera {pair.left!r} is "
                         f"{pair.left_model.width}x{pair.left_model.height}")
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(d) & (d > 0), d, np.nan)


def fuse_depth(registered_mm: np.ndarray, left_img: np.ndarray, right_img: np.ndarray | None = None,
               pair: StereoPair | None = None, *, options: FuseOptions = FuseOptions()) -> FusedDepth:
    """Dense depth of LEFT from its registered ToF depth and the colour images.

    registered_mm : (h, w) z-depth in LEFT's frame, NaN or <= 0 = no data (RegisteredDepth.depth_mm);
    left_img : (h, w[, 3]) LEFT's colour image of the same frame; right_img, pair : the stereo
    camera's image and the calibrated pair (:class:`StereoPair`), needed when ``stereo`` is in
    ``options.stages``. Returns a :class:`FusedDepth`; docs/fuse.md describes the methods.
    """
    d0 = _check_inputs(registered_mm, left_img, right_img, pair)
    use_stereo = "stereo" in options.stages
    if use_stereo and (right_img is None or pair is None):
        raise InputError("fuse: the stereo stage needs the right image and the calibrated pair")
    st = stereo_depth(left_img, right_img, pair, options=options) if use_stereo else None
    if options.method == "recipe":
        return _recipe(d0, left_img, st, options)
    return _guided(d0, left_img, st, options, pair)


def _recipe(d0, left_img, st, options) -> FusedDepth:
    stages = {"registered": d0}
    source = np.where(np.isfinite(d0), TOF, NONE).astype(np.uint8)
    d = d0
    for name in RECIPE_STAGES[1:]:
        if name not in options.stages:
            continue
        before = np.isfinite(d)
        if name == "interpolated":
            d = interpolate_inside(d, edge_threshold=options.edge_threshold, max_gap_px=options.max_gap_px)
            code = INTERPOLATED
        elif name == "stereo":
            d = np.where(before, d, st.depth_mm)
            code = STEREO
        elif name == "segment":
            d = segment_fill(d, color_segments(left_img))
            code = SEGMENT
        else:
            d = median_filter(d, options.median_px)
            code = None
        if code is not None:
            source[~before & np.isfinite(d)] = code
        stages[name] = d
    from scipy import ndimage

    near_tof = ndimage.distance_transform_edt(~np.isfinite(d0)) if np.isfinite(d0).any() else np.full(d0.shape, 1e9)
    conf = _confidence(source, near_tof, st, near_edge=_near_edges(d, options.edge_threshold))
    return FusedDepth(d, np.where(np.isfinite(d), conf, 0).astype(np.uint8), source, stages)


def _guided(d0, left_img, st, options, pair) -> FusedDepth:
    import cv2

    stages = {"registered": d0}
    tof = np.isfinite(d0)
    source = np.where(tof, TOF, NONE).astype(np.uint8)
    cw = float(options.color_weight)
    filled, cost, seed = geodesic_fill(d0, left_img, color_weight=cw)
    if st is not None and tof.any():
        # stereo where the ToF has nothing for far around and the propagated ToF is clearly
        # another surface: the stereo depth is locally consistent (within 1 % of its 5x5
        # median), differs from the propagation by more than stereo_disagree of its own sigma
        # (Z^2 / (f B) * stereo_sigma_px) and such pixels form a region of stereo_min_area_px
        far = cv2.distanceTransform((~tof).astype(np.uint8), cv2.DIST_L2, 5)
        s = st.depth_mm
        med = cv2.medianBlur(np.nan_to_num(s).astype(np.float32), 5).astype(float)
        f_b = pair.left_model.fx * float(np.linalg.norm(pair.t_right_left_mm))
        sigma = s ** 2 / f_b * float(options.stereo_sigma_px)
        with np.errstate(invalid="ignore"):
            cand = (~tof & np.isfinite(s) & (far > float(options.stereo_min_hole_px)) & (np.abs(s - med) < 0.01 * s)
                    & (np.abs(s - filled) > float(options.stereo_disagree) * sigma))
        _, lab, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
        big = np.nonzero(stats[:, cv2.CC_STAT_AREA] >= int(options.stereo_min_area_px))[0]
        use = cand & np.isin(lab, big[big > 0])
        if use.any():
            seeds = d0.copy()
            seeds[use] = med[use]
            source[use] = STEREO
            stages["stereo"] = seeds
            filled, cost, seed = geodesic_fill(seeds, left_img, color_weight=cw)
    hole = (source == NONE) & (seed >= 0)
    kind = source.ravel()[np.maximum(seed, 0)]
    source[hole & (kind == TOF)] = PROPAGATED_TOF
    source[hole & (kind == STEREO)] = PROPAGATED_STEREO
    stages["guided"] = filled
    conf = _confidence(source, cost / max(1.0, cw), st, near_edge=_near_edges(filled, options.edge_threshold))
    return FusedDepth(filled, np.where(np.isfinite(filled), conf, 0).astype(np.uint8), source, stages)


def _near_edges(depth_mm: np.ndarray, threshold: float, radius_px: int = 5) -> np.ndarray:
    """(h, w) bool: within ``radius_px`` of a depth edge of the map itself."""
    import cv2

    from .register import edge_pixels

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(edge_pixels(depth_mm, threshold).astype(np.uint8), k).astype(bool)


def _confidence(source: np.ndarray, dist_px: np.ndarray, st: StereoDepth | None,
                near_edge: np.ndarray | None = None) -> np.ndarray:
    """uint8 trust: the source sets the band (ToF 200-255, interpolated / propagated from ToF
    100-199, stereo 60-99, segment fill / propagated from stereo 1-59) and within it the value
    falls with ``dist_px`` (the distance to the nearest ToF sample, or the geodesic cost to the
    seed in px-equivalents) with a scale of 16 px and, for stereo, with the LR disagreement. A
    fill within 5 px of a depth edge of the result (``near_edge``: where a fill may have taken
    the wrong surface) is capped at the lower half of its band."""
    conf = np.zeros(source.shape, float)
    conf[source == TOF] = 255
    dist = np.asarray(dist_px, float)
    decay = np.exp(-np.nan_to_num(dist, nan=1e9, posinf=1e9) / 16.0)
    if near_edge is not None:
        decay = np.where(near_edge, 0.5 * decay, 0.5 + 0.5 * decay)
    m = (source == INTERPOLATED) | (source == PROPAGATED_TOF)
    conf[m] = 100 + 99 * decay[m]
    if st is not None:
        m = source == STEREO
        lr = np.nan_to_num(st.lr_px, posinf=2.0)
        conf[m] = 60 + 39 * np.clip(1 - lr[m] / 2.0, 0, 1)
    m = (source == SEGMENT) | (source == PROPAGATED_STEREO)
    conf[m] = 1 + 58 * decay[m]
    return np.clip(np.rint(conf), 0, 255).astype(np.uint8)


# --- measuring against the truth -------------------------------------------------------------------


def true_depth_edges(truth_mm: np.ndarray, *, threshold: float = 0.03, radius_px: int = 3) -> np.ndarray:
    """(h, w) bool: pixels within ``radius_px`` of a true depth edge (a 4-neighbour jump of more
    than ``threshold`` of the nearer depth)."""
    import cv2

    from .register import edge_pixels

    e = edge_pixels(np.asarray(truth_mm, float), threshold)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(e.astype(np.uint8), k).astype(bool)


def score_depth(depth_mm: np.ndarray, truth_mm: np.ndarray, *, edge_radius_px: int = 3,
                rel: float = 0.01) -> dict[str, float]:
    """coverage (share of pixels with a value), mae_mm and bad (share of the valued pixels more
    than ``rel`` of the true depth off), overall and within ``edge_radius_px`` of true depth
    edges (``edge_*``)."""
    d, t = np.asarray(depth_mm, float), np.asarray(truth_mm, float)
    ok = np.isfinite(d) & np.isfinite(t)
    edge = true_depth_edges(t, radius_px=edge_radius_px)
    err = np.abs(d - t)
    out = {}
    for key, m in (("", np.ones(d.shape, bool)), ("edge_", edge)):
        v = ok & m
        out[f"{key}coverage"] = float(v.sum() / max(m.sum(), 1))
        out[f"{key}mae_mm"] = float(err[v].mean()) if v.any() else float("nan")
        out[f"{key}bad"] = float((err[v] > rel * t[v]).mean()) if v.any() else float("nan")
    return out


# --- the job over a capture set -----------------------------------------------------------------


@dataclass(frozen=True)
class FuseJobOptions:
    """to : LEFT, the camera the dense depth is made for (default: the reference); stereo :
    RIGHT (default: the first other colour camera; unused when the stages have no stereo); tof :
    the ToF camera (default: the first); write_stages : also each stage's depth; fuse : the
    per-frame options; register : the registration's; refine : a
    :class:`tofcal.refine.job.RefineJobOptions` for a floating (OIS) camera: every view's
    camera ``refine.camera`` is refined first (:func:`tofcal.refine.shot.refine_shot`, from
    ``refine.bridge``) and the view registered and fused with that shot's calibration (a
    refused shot keeps the offline one, with a warning)."""

    to: str | None = None
    stereo: str | None = None
    tof: str | None = None
    write_stages: bool = False
    fuse: FuseOptions = FuseOptions()
    register: Any = None
    refine: Any = None


@dataclass
class FusedView:
    """One view's outputs, encoded: depth_png (uint16 mm), confidence_png (uint8), stage_pngs
    {stage: uint16 png} (with write_stages) and its numbers (coverage, shares per source, and
    ``truth`` scores when the set has ``truth/<LEFT>/<stem>.npy``)."""

    stem: str
    depth_png: bytes
    confidence_png: bytes
    stage_pngs: dict[str, bytes]
    stats: dict[str, Any]


@dataclass
class FuseJob:
    camera: str
    stereo: str | None
    tof: str
    views: list[dict[str, Any]]
    warnings: list[str] = field(default_factory=list)


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise InputError("fuse: could not encode a PNG")
    return buf.tobytes()


def _refined_geometry(calib, cs, view, depth, options, source, warnings, tof):
    """(Registration, StereoPair or None, the refine block) of one view with its floating
    camera refined (FuseJobOptions.refine); the offline ones, with a warning, when refused."""
    from ..capture import read_image
    from ..refine.shot import RefineError, refine_shot
    from .register import Registration

    ro = options.refine

    def stream(name: str):
        spec = cs.camera(name)
        return view.path(spec.streams["image" if spec.kind == "color" else "ir"])

    use_stereo = "stereo" in options.fuse.stages
    amp_path = view.path(cs.camera(tof).streams["ir"]) if "ir" in cs.camera(tof).streams else None
    try:
        res = refine_shot(calib, read_image(stream(ro.camera)), read_image(stream(ro.bridge)), depth,
                          amplitude=read_image(amp_path) if amp_path else None, camera=ro.camera, bridge=ro.bridge,
                          tof=tof, options=ro.refine, source=source)
        cal, block = res.calibration(calib), res.refine_block()
    except RefineError as e:
        warnings.append(f"{view.stem}: {e}; fused with the offline calibration")
        cal, block = calib, {"refused": e.reason}
    reg = Registration.from_calib(cal, tof=tof, to=options.to, source=source)
    pair = StereoPair.from_calib(cal, left=reg.camera, right=options.stereo, source=source) if use_stereo else None
    return reg, pair, block


class _SetFuser:
    """What every view of a set shares: the registration, the stereo pair, the streams; then
    :meth:`one` fuses a view (fuse_set over the whole set, watch_fuse as views arrive)."""

    def __init__(self, calib: dict[str, Any] | str | os.PathLike, cs: Any, options: FuseJobOptions,
                 source: str | None) -> None:
        from ..formats.results import read_results
        from .register import RegisterOptions, Registration

        source = source or "calibration"
        if not isinstance(calib, dict):
            source = str(calib)
            calib = read_results(calib)
        self.options, self.cs, self.calib, self.source = options, cs, calib, source
        self.warnings: list[str] = []  # per-view notes (a refused refinement)
        self.reg = Registration.from_calib(calib, tof=options.tof, to=options.to, source=source)
        use_stereo = "stereo" in options.fuse.stages
        self.pair = StereoPair.from_calib(calib, left=self.reg.camera, right=options.stereo,
                                          source=source) if use_stereo else None
        self.ropts = options.register or RegisterOptions()

    def streams(self, cs: Any) -> tuple[str, str, str | None]:
        """(depth, LEFT image, RIGHT image or None) stream keys of ``cs``."""
        def image_stream(name: str) -> str:
            spec = cs.camera(name)
            return spec.streams["image" if spec.kind == "color" else "ir"]

        return (cs.camera(self.reg.tof).streams["depth"], image_stream(self.reg.camera),
                image_stream(self.pair.right) if self.pair else None)

    def ready(self, cs: Any, view: Any) -> bool:
        """The view has every file the fusion needs."""
        return all(s is None or view.path(s) is not None for s in self.streams(cs))

    def views(self, cs: Any) -> list:
        views = [v for v in cs.views if self.ready(cs, v)]
        if not views:
            raise InputError(f"{cs.root}: no view with a depth map of {self.reg.tof!r} and the images of "
                             f"{self.reg.camera!r}{' and ' + repr(self.pair.right) if self.pair else ''}")
        return views

    def one(self, cs: Any, view: Any) -> tuple[FusedView, int | None]:
        """Fuse one view: (its outputs, the number of ToF pixels its confidence map left out or None)."""
        from ..capture import read_image
        from .register import depth_png, read_tof_depth, register_depth

        reg, pair = self.reg, self.pair
        depth_stream, left_stream, right_stream = self.streams(cs)
        dpath = view.path(depth_stream)
        depth, n_low = read_tof_depth(dpath, unit_mm=cs.config.depth_unit_mm)
        refined = None
        if self.options.refine is not None:  # this shot's calibration of the floating camera
            reg, pair, refined = _refined_geometry(self.calib, cs, view, depth, self.options, self.source,
                                                   self.warnings, reg.tof)
        r = register_depth(reg, depth, options=self.ropts, source=str(dpath))
        imgs = []
        for stream, m in ((left_stream, reg.camera_model), (right_stream, pair.right_model if pair else None)):
            if stream is None:
                imgs.append(None)
                continue
            p = view.path(stream)
            img = read_image(p)
            if img.shape[:2] != (m.height, m.width):
                raise InputError(f"{p}: image is {img.shape[1]}x{img.shape[0]} px; the calibration's camera "
                                 f"{m.name!r} is {m.width}x{m.height}")
            imgs.append(img)
        fd = fuse_depth(r.depth_mm, imgs[0], imgs[1], pair, options=self.options.fuse)
        stats: dict[str, Any] = {"view": view.stem, "coverage": fd.coverage,
                                 "sources": {SOURCE_NAMES[c]: float((fd.source == c).mean())
                                             for c in SOURCE_NAMES if c != NONE and (fd.source == c).any()}}
        if refined is not None:
            stats["refine"] = refined
        w, h = reg.camera_model.image_size
        truth = cs.root / "truth" / reg.camera / f"{view.stem}.npy"
        if truth.is_file():
            t = np.load(truth).astype(float)
            if t.shape == (h, w):
                stats["truth"] = {name: score_depth(d, t) for name, d in fd.stages.items()}
        stage_pngs = {name: depth_png(d) for name, d in fd.stages.items()} if self.options.write_stages else {}
        return FusedView(view.stem, depth_png(fd.depth_mm), _png(fd.confidence), stage_pngs, stats), n_low

    def job(self) -> FuseJob:
        return FuseJob(self.reg.camera, self.pair.right if self.pair else None, self.reg.tof, [])


def _gated_warning(low: list[int]) -> list[str]:
    return [f"ToF depth gated by its confidence maps: {sum(low)} pixels below confidence 0.5 left out "
            f"in {len(low)} view(s)"] if low else []


def fuse_set(calib: dict[str, Any] | str | os.PathLike, capture_set: Any, options: FuseJobOptions = FuseJobOptions(),
             *, on_view: Callable[[FusedView], None] | None = None, source: str | None = None) -> FuseJob:
    """Register and fuse every view of ``capture_set`` with a ToF depth map and a LEFT image.

    calib : a results dict or the path of a results file (or a synthetic set's truth.json);
    ``on_view(FusedView)`` gets each view in stem order (the CLI writes the files there).
    InputError for a calibration without the cameras, a set without their streams, an image or
    depth map whose size is not the calibration's (each names the file)."""
    from ..capture import CaptureSet, load_capture_set

    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    fuser = _SetFuser(calib, cs, options, source)
    job = fuser.job()
    low: list[int] = []
    for view in fuser.views(cs):
        fv, n_low = fuser.one(cs, view)
        if n_low is not None:
            low.append(n_low)
        job.views.append(fv.stats)
        if on_view is not None:
            on_view(fv)
    job.warnings += fuser.warnings + _gated_warning(low)
    return job


def watch_fuse(calib: dict[str, Any] | str | os.PathLike, root: str | os.PathLike,
               options: FuseJobOptions = FuseJobOptions(), *,
               on_view: Callable[[FusedView, float], None] | None = None, source: str | None = None,
               interval_s: float = 0.5, iterations: int | None = None, idle_stop_s: float | None = None,
               sleep=None) -> FuseJob:
    """Fuse views as they land in ``root``, as a robot does: a capture thread polls the folder
    every ``interval_s`` and queues each view once all its files are there and unchanged over two
    polls (written completely); the calling thread fuses the queue in arrival order and calls
    ``on_view(FusedView, fps)`` with the processing rate so far (frames per second of wall time
    since the first frame was taken up). A view whose files change later is fused again.

    Stops after ``iterations`` polls (the views queued by then are still fused), after
    ``idle_stop_s`` without a new view once one was fused, or on KeyboardInterrupt (quietly,
    after the view in hand). Returns the job (every fused view's numbers, in the order fused)."""
    import queue
    import threading
    import time

    from ..capture import file_signature, load_capture_set

    sleep = sleep or time.sleep
    first = load_capture_set(root)
    fuser = _SetFuser(calib, first, options, source)
    todo: "queue.Queue[tuple[Any, Any] | None]" = queue.Queue()
    stop = threading.Event()
    errors: list[BaseException] = []

    def poll() -> None:
        seen: dict[str, tuple] = {}  # stem -> signature fused (or queued)
        pending: dict[str, tuple] = {}  # stem -> signature at the last poll (not yet stable)
        i = 0
        try:
            while not stop.is_set() and (iterations is None or i < iterations):
                cs = load_capture_set(root) if i else first
                for v in cs.views:
                    if not fuser.ready(cs, v):
                        continue
                    sig = file_signature(v, tuple(s for s in fuser.streams(cs) if s))
                    if seen.get(v.stem) == sig:
                        continue
                    if pending.get(v.stem) == sig:  # unchanged since the last poll: complete
                        seen[v.stem] = sig
                        del pending[v.stem]
                        todo.put((cs, v))
                    else:
                        pending[v.stem] = sig
                i += 1
                sleep(interval_s)
        except BaseException as e:  # noqa: BLE001 - handed to the processing thread
            errors.append(e)
        finally:
            todo.put(None)

    capture = threading.Thread(target=poll, name="tofcal-fuse-capture", daemon=True)
    capture.start()
    job = fuser.job()
    low: list[int] = []
    t_start: float | None = None
    n = 0
    last_new = time.monotonic()
    try:
        while True:
            try:
                item = todo.get(timeout=0.05)
            except queue.Empty:
                if idle_stop_s is not None and n and time.monotonic() - last_new > idle_stop_s:
                    break
                continue
            if item is None:
                break
            if t_start is None:
                t_start = time.perf_counter()
            cs, view = item
            fv, n_low = fuser.one(cs, view)
            n += 1
            last_new = time.monotonic()
            if n_low is not None:
                low.append(n_low)
            fps = n / max(time.perf_counter() - t_start, 1e-9)
            fv.stats["fps"] = fps
            job.views.append(fv.stats)
            if on_view is not None:
                on_view(fv, fps)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        capture.join(timeout=5)
    if errors:
        raise errors[0]
    job.warnings += fuser.warnings + _gated_warning(low)
    return job
