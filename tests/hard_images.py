"""Hard IR views made from the real sets, and "a careful person with OpenCV's tools" (issue 16).

The made views (:func:`make_view`), from one real IR image and the corners tofcal detects
in it (the reference), all seeded and deterministic:

- ``hot_inside``: a saturated illumination hot spot on the board. The image is multiplied
  by a Gaussian gain ``1 + (k - 1) exp(-r^2 / (2 s^2))`` centred on the board (s = the
  board's inner-corner extent) and clipped at the sensor's top code (65535): ``k`` is
  chosen so that the white squares at the board's outer corners come out at 1.3-2x the top
  code, so every white square and the board's margin merge into one saturated wall; the
  black squares stay below it.
- ``hot_beside``: the same spot centred one board extent beside the board (a random side):
  half the board in the clipped wall, half outside it, a strong gain gradient across it.
- ``crop``: the image cut on one side (random) so that a quarter to a half of the board's
  inner-corner extent is out of the image. The only transform that moves pixels: the
  reference corners shift by the crop's origin, and those left inside are the reference.
- ``dark``: the exposure divided by 8..32 (log-uniform), read noise (``READ_NOISE_DN``,
  Gaussian) added and quantised to 16 bits, clipped at 0: what a dark or distant target
  gives. Pixels stay where they are.
- combinations: ``hot_inside+crop``, ``hot_beside+crop``, ``dark+crop`` (the photometric
  transform first, then the crop).

The baseline (:func:`careful_person`): what a careful person does with OpenCV alone to find
the board in such an image. 8-bit conversions: a 1-99 % and a 0.5-99.5 % percentile stretch,
min-max, CLAHE on the 1-99 % stretch, a square-root (gamma 2) and a square (gamma 0.5)
stretch; each at 1x and upsampled 2x (cubic; corners mapped back by (u + 0.5) / 2 - 0.5).
On each, ``cv2.findChessboardCornersSB`` with NORMALIZE_IMAGE | EXHAUSTIVE | ACCURACY, then
``cv2.findChessboardCorners`` (ADAPTIVE_THRESH | NORMALIZE_IMAGE) + ``cornerSubPix``. A view
counts as found when ANY attempt gives the full board. For a board partly out of the image
(a plain checkerboard has no markers, so CALIB_CB_MARKER does not apply), the person runs
``cv2.findChessboardCornersSBWithMeta`` with CALIB_CB_LARGER and a 3x3 minimum on the same
conversions and keeps the largest grid; the person then labels the corners by hand, which
:func:`score` models generously: each corner takes the id of the nearest reference corner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TOP = 65535.0
READ_NOISE_DN = 2.0          # read noise of the darkened exposure, 16-bit DN (1 sigma)
DARK_GAIN = (1 / 32, 1 / 8)  # exposure factor range (log-uniform)
HOT_WHITE_OVER = (1.3, 2.0)  # white squares at the board's outer corners: this x the top code
CROP_OUT = (0.25, 0.5)       # fraction of the board's inner-corner extent cut off
MATCH_PX = 1.5               # a detected corner farther than this from every reference corner is wrong

SETS = {  # name -> (board spec, IR folder)
    "kinect2-alberttjc": ("checkerboard:5x7:30", "ir"),
    "poveryang-tof100": ("checkerboard:5x4:40", "ir"),
    "digua-tof-rgb": ("checkerboard:11x8:30", "ir"),
}
CONDITIONS = ("hot_inside", "hot_beside", "crop", "dark", "hot_inside+crop", "hot_beside+crop", "dark+crop")


@dataclass
class MadeView:
    """One made view: the image, the reference corners in its pixels (ids into the board, the
    ones inside the image), whether the whole board is in view, and what was done."""

    image: np.ndarray
    ref_ids: np.ndarray
    ref_px: np.ndarray
    whole: bool
    condition: str
    params: dict = field(default_factory=dict)


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, sum(ord(c) * (i + 1) for i, c in enumerate(name))])


def board_levels(image: np.ndarray, ref_px: np.ndarray) -> tuple[float, float]:
    """(black, white) level of the board: 5th / 95th percentile inside the inner-corner hull."""
    import cv2

    hull = cv2.convexHull(np.asarray(ref_px, np.float32).reshape(-1, 1, 2)).astype(np.int32)
    m = np.zeros(image.shape[:2], np.uint8)
    cv2.fillConvexPoly(m, hull, 1)
    v = image[m > 0].astype(np.float64)
    return float(np.percentile(v, 5)), float(np.percentile(v, 95))


def hot_spot(image: np.ndarray, ref_px: np.ndarray, *, beside: bool, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """The Gaussian gain hot spot, clipped at the top code (see the module docstring)."""
    a = image.astype(np.float64)
    p = np.asarray(ref_px, float)
    c = p.mean(0)
    ext = float(np.max(p.max(0) - p.min(0)))
    s = ext
    if beside:
        ang = rng.uniform(0, 2 * np.pi)
        c = c + ext * np.array([np.cos(ang), np.sin(ang)])
    _, white = board_levels(image, p)
    over = rng.uniform(*HOT_WHITE_OVER)
    # the gain at the reference corner nearest the spot's centre (beside) or farthest from it
    # (inside) brings the white level there to `over` x the top code
    r = np.linalg.norm(p - c, axis=1)
    r_at = float(r.min() if beside else r.max())
    g_at = over * TOP / max(white, 1.0)
    k = 1.0 + (g_at - 1.0) / np.exp(-r_at ** 2 / (2 * s * s))
    h, w = a.shape
    yy, xx = np.mgrid[0:h, 0:w]
    gain = 1.0 + (k - 1.0) * np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * s * s))
    out = np.clip(np.rint(a * gain), 0, TOP).astype(np.uint16)
    return out, {"centre_px": c.round(1).tolist(), "sigma_px": round(s, 1), "peak_gain": round(float(k), 1),
                 "white_over_top": round(over, 2), "saturated_fraction": round(float((out >= TOP).mean()), 4)}


def darken(image: np.ndarray, *, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Exposure / 8..32, read noise, 16-bit quantisation (see the module docstring)."""
    g = float(np.exp(rng.uniform(np.log(DARK_GAIN[0]), np.log(DARK_GAIN[1]))))
    a = image.astype(np.float64) * g + rng.normal(0.0, READ_NOISE_DN, image.shape)
    return np.clip(np.rint(a), 0, TOP).astype(np.uint16), {"gain": round(g, 4), "read_noise_dn": READ_NOISE_DN}


def crop(image: np.ndarray, ref_px: np.ndarray, *, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Cut one side so that CROP_OUT of the board's inner-corner extent leaves the image.
    Returns (image, the crop origin (x0, y0) px, params)."""
    p = np.asarray(ref_px, float)
    h, w = image.shape[:2]
    side = ["left", "right", "top", "bottom"][int(rng.integers(4))]
    f = float(rng.uniform(*CROP_OUT))
    lo, hi = p.min(0), p.max(0)
    x0, y0, x1, y1 = 0, 0, w, h
    if side == "left":
        x0 = int(np.ceil(lo[0] + f * (hi[0] - lo[0])))
    elif side == "right":
        x1 = int(np.floor(hi[0] - f * (hi[0] - lo[0]))) + 1
    elif side == "top":
        y0 = int(np.ceil(lo[1] + f * (hi[1] - lo[1])))
    else:
        y1 = int(np.floor(hi[1] - f * (hi[1] - lo[1]))) + 1
    return (np.ascontiguousarray(image[y0:y1, x0:x1]), np.array([x0, y0], float),
            {"side": side, "out_fraction": round(f, 3), "box": [x0, y0, x1, y1]})


def make_view(image: np.ndarray, ref_px: np.ndarray, condition: str, *, seed: int) -> MadeView:
    """One made view of ``condition`` (CONDITIONS, or "original") from a real IR image and its
    reference corners ((N, 2) px, ids 0..N-1). Deterministic for (image, condition, seed)."""
    rng = _rng(seed, condition)
    ref_px = np.asarray(ref_px, float)
    img = np.asarray(image)
    params: dict = {}
    parts = condition.split("+") if condition != "original" else []
    for part in parts:
        if part in ("hot_inside", "hot_beside"):
            img, params[part] = hot_spot(img, ref_px, beside=part == "hot_beside", rng=rng)
        elif part == "dark":
            img, params[part] = darken(img, rng=rng)
        elif part != "crop":
            raise ValueError(f"unknown condition part {part!r}")
    ids = np.arange(len(ref_px))
    px = ref_px
    whole = True
    if "crop" in parts:
        img, origin, params["crop"] = crop(img, ref_px, rng=rng)
        px = ref_px - origin
        h, w = img.shape[:2]
        inside = (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)
        ids, px, whole = ids[inside], px[inside], bool(inside.all())
    return MadeView(img, ids, px, whole, condition, params)


# --- the baseline ---------------------------------------------------------------------------

def conversions(image: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The careful person's 8-bit conversions of a 16-bit (or 8-bit) IR image."""
    import cv2

    a = image.astype(np.float64)

    def pct(lo, hi):
        pl, ph = np.percentile(a, [lo, hi])
        return np.clip((a - pl) / max(ph - pl, 1e-9), 0, 1)

    p1 = pct(1, 99)
    out = [("pct1-99", p1), ("pct0.5-99.5", pct(0.5, 99.5)), ("minmax", pct(0, 100)),
           ("sqrt", np.sqrt(p1)), ("square", p1 ** 2)]
    out = [(n, np.rint(x * 255).astype(np.uint8)) for n, x in out]
    out.append(("clahe", cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(out[0][1])))
    return out


def _up(img8: np.ndarray, f: int) -> np.ndarray:
    import cv2

    return img8 if f == 1 else cv2.resize(img8, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)


def careful_person(image: np.ndarray, pattern_size: tuple[int, int], *, partial: bool = False) -> tuple[np.ndarray | None, str]:
    """(corners (N, 2) px in the image, attempt name) of the first attempt that finds the full
    board (``partial``: the largest grid of at least 3x3 found with CALIB_CB_LARGER), or
    (None, "")."""
    import cv2

    cv2.setRNGSeed(1234)
    best, best_name = None, ""
    sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    for name, g8 in conversions(image):
        for f in (1, 2):
            img = _up(g8, f)
            back = lambda c: (c.reshape(-1, 2).astype(float) + 0.5) / f - 0.5  # noqa: E731
            if not partial:
                ok, c = cv2.findChessboardCornersSB(img, pattern_size, flags=sb_flags)
                if ok and c is not None:
                    return back(c), f"sb {name} {f}x"
                ok, c = cv2.findChessboardCorners(img, pattern_size,
                                                  flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
                if ok and c is not None:
                    c = c.astype(np.float32)
                    cv2.cornerSubPix(img, c, (3 * f, 3 * f), (-1, -1),
                                     (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3))
                    return back(c), f"classic {name} {f}x"
            else:
                ok, c, meta = cv2.findChessboardCornersSBWithMeta(img, (3, 3), sb_flags | cv2.CALIB_CB_LARGER)
                if ok and c is not None and (best is None or len(c) > len(best)):
                    best, best_name = back(c), f"sb-larger {name} {f}x"
    return best, best_name


# --- scoring --------------------------------------------------------------------------------

@dataclass
class Score:
    found: bool
    n_matched: int = 0
    n_wrong: int = 0
    rms_px: float = float("nan")
    max_px: float = float("nan")
    ids_ok: bool = False


def score(view: MadeView, pts: np.ndarray | None, ids: np.ndarray | None = None, *, need: float = 0.9) -> Score:
    """Found: no detected corner is farther than MATCH_PX from a reference corner, and at least
    ``need`` of the reference corners one spacing inside the image are matched (all of them
    for a whole board). ``ids`` None: each corner takes the nearest reference corner's id (a
    person labelling by hand); given, they must be the reference ids (``ids_ok``)."""
    if pts is None or len(pts) == 0:
        return Score(False)
    p = np.asarray(pts, float).reshape(-1, 2)
    d = np.linalg.norm(p[:, None, :] - view.ref_px[None], axis=2)
    nn = d.argmin(1)
    dn = d[np.arange(len(p)), nn]
    wrong = int((dn > MATCH_PX).sum())
    matched = set(view.ref_ids[nn[dn <= MATCH_PX]].tolist())
    if view.whole:
        needed = set(view.ref_ids.tolist())
        ok_cover = needed <= matched
    else:
        sp = np.median(np.min(np.where(np.eye(len(view.ref_px), dtype=bool), np.inf,
                                       np.linalg.norm(view.ref_px[:, None] - view.ref_px[None], axis=2)), axis=1))
        h, w = view.image.shape[:2]
        q = view.ref_px
        deep = (q[:, 0] >= sp) & (q[:, 0] <= w - 1 - sp) & (q[:, 1] >= sp) & (q[:, 1] <= h - 1 - sp)
        needed = set(view.ref_ids[deep].tolist())
        ok_cover = len(needed & matched) >= need * max(len(needed), 1)
    ids_ok = True
    if ids is not None:
        ids = np.asarray(ids, int).reshape(-1)
        ids_ok = bool(np.all(view.ref_ids[nn] == ids))
        # the error against the reference corner of the same id
        ref = dict(zip(view.ref_ids.tolist(), view.ref_px))
        e = np.array([np.linalg.norm(pp - ref[i]) if i in ref else np.inf for pp, i in zip(p, ids)])
    else:
        e = dn
    good = e[np.isfinite(e)]
    return Score(bool(wrong == 0 and ok_cover and ids_ok), len(matched), wrong,
                 float(np.sqrt(np.mean(good ** 2))) if len(good) else float("nan"),
                 float(good.max()) if len(good) else float("nan"), ids_ok)


def grid_noise_px(pts: np.ndarray, cols: int, rows: int) -> float:
    """Per-axis corner noise of a detected grid from its own smoothness: each inner point
    against the midpoint of its two neighbours along a row and along a column. For independent
    noise sigma per axis the midpoint residual has variance sigma^2 (1 + 1/2); perspective adds
    only a second-order term over two spacings (the lens a little more), so this is an upper
    estimate. Returns sigma_px."""
    G = np.asarray(pts, float).reshape(rows, cols, 2)
    r = np.concatenate([(G[:, 1:-1] - 0.5 * (G[:, :-2] + G[:, 2:])).reshape(-1, 2),
                        (G[1:-1] - 0.5 * (G[:-2] + G[2:])).reshape(-1, 2)])
    return float(np.sqrt(np.mean(r ** 2) / 1.5))


def load_set(root: Path, name: str, n: int, *, stride: int = 1):
    """[(stem, image)] of the first n*stride IR images of a set, every stride-th."""
    from tofcal.capture import read_image

    files = sorted((root / name / SETS[name][1]).iterdir(), key=lambda p: (len(p.stem), p.stem))
    return [(f.stem, read_image(f)) for f in files[::stride][:n]]


def image_noise_dn(image: np.ndarray) -> float:
    """Sensor noise (1 sigma, image units) of one image, Immerkaer's estimator with a median:
    the image convolved with [[1, -2, 1], [-2, 4, -2], [1, -2, 1]] (the difference of two
    Laplacians: zero on any locally linear signal; on white noise its output has std 6 sigma,
    the root of the sum of the squared weights). Edges add to it, so this is an upper
    estimate; only pixels away from the top code are used."""
    import cv2

    a = image.astype(np.float64)
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)
    r = cv2.filter2D(a, -1, k, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    ok = cv2.erode((image < TOP).astype(np.uint8), np.ones((3, 3), np.uint8))[1:-1, 1:-1] > 0
    v = np.abs(r[ok])
    # for Gaussian noise r ~ N(0, 36 sigma^2): the median of |r| is 0.6745 * 6 sigma (the median
    # instead of the mean keeps most of the edges out)
    return float(np.median(v) / (0.6745 * 6.0)) if v.size else 0.0


def noise_ratio(view: MadeView, sigma0_dn: float) -> float:
    """How much noisier a made view's corners are than the original's, to first order (corner
    noise is proportional to image noise over the square contrast, and to 1 / sqrt(pixels in
    the window)): dark, sqrt(1 + (read^2 + 1/12) / (gain^2 sigma0^2)) (the read noise and the
    quantisation step back in the original's units, against its own noise); a hot spot, at
    most sqrt(2) (the gain scales signal and noise alike; the clipped pixels, at most half
    of a window, get no weight in the saddle fit); a crop, sqrt(2) (windows cut by the image
    edge, at most half for a corner kept). Combinations multiply."""
    r = 1.0
    for part, p in view.params.items():
        if part == "dark":
            r *= float(np.sqrt(1.0 + (p["read_noise_dn"] ** 2 + 1.0 / 12.0) / (p["gain"] ** 2 * max(sigma0_dn, 1e-9) ** 2)))
        elif part in ("hot_inside", "hot_beside", "crop"):
            r *= float(np.sqrt(2.0))
    return r
