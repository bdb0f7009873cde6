"""Detection: rate per method and resolution, corner error and bias against the true
projections, and detection time per image against findChessboardCornersSB.

:func:`detection_stats` scores a DetectionSet of a synthetic set against truth.json (the
true projections of every board point). :func:`detect_speed` times tofcal's detector against
``cv2.findChessboardCornersSB`` with and without ``CALIB_CB_ACCURACY`` and the classic
detector + cornerSubPix, each with its median corner error against the truth, at 1280x960
and 12 MP, on tofcal.synth views (cached) and on the image bench/detect_speed.py (the
detection helper's standalone script) renders.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .common import log, read_truth, set_dir, summarize

#: a detection whose MEDIAN corner error exceeds this is a wrong grid (flipped, shifted,
#: misordered), excluded from the error statistics and counted
WRONG_PX = 1.0
#: a corner farther than this from the truth (in a grid that is right) is an outlier: counted,
#: kept in the error percentiles, left out of the bias fit
OUTLIER_PX = 1.0
_TRUTH_KEY = {"rgb": "rgb_points_px", "ir": "tof_points_px", "depth": "tof_points_px"}


def detection_stats(ds, truth: dict[str, Any], board) -> dict[str, Any]:
    """Per camera: found / total, methods used, corner error against the truth, bias split.

    Bias (tofcal.detect.checkerboard.corner_bias per view, detected = true + t + s (true - c)):
    ``pull_px`` = |mean s| x median half-extent (the consistent scale-like pull toward the
    board centre, at the outermost corner), ``shift_px`` = |mean t| over views (the
    consistent common shift), ``view_shift_median_px`` = median per-view |t| (includes the
    noise of one view's mean), ``random_rms_px`` = what the fit leaves.
    """
    from tofcal.detect.checkerboard import corner_bias

    tv = {v["view"]: v for v in truth["views"]}
    out: dict[str, Any] = {}
    for cam in ds.cameras:
        dets = ds.of(cam)
        found = [d for d in dets if d.found]
        methods: dict[str, int] = {}
        errs, scales, shifts, halves, resid, wrong = [], [], [], [], [], []
        n_out = 0
        for d in found:
            methods[d.method or "?"] = methods.get(d.method or "?", 0) + 1
            t = tv.get(d.view)
            if t is None or _TRUTH_KEY[cam] not in t:
                continue
            true = np.asarray(t[_TRUTH_KEY[cam]], float)[np.asarray(d.ids, int)]
            e = np.linalg.norm(d.points_px - true, axis=1)
            if np.median(e) > WRONG_PX:
                wrong.append(d.view)
                continue
            errs.append(e)
            good = e <= OUTLIER_PX
            n_out += int((~good).sum())
            if good.sum() >= 3:
                b = corner_bias(d.points_px[good], true[good])
                scales.append(b["scale"])
                shifts.append([b["shift_x_px"], b["shift_y_px"]])
                halves.append(b["half_extent_px"])
                resid.append(b["residual_rms_px"])
        allerr = np.concatenate(errs) if errs else np.zeros(0)
        entry: dict[str, Any] = {
            "found": len(found), "total": len(dets), "rate": len(found) / len(dets) if dets else None,
            "methods": methods, "wrong": wrong, "n_wrong": len(wrong), "n_outlier_corners": n_out,
            "n_corners": int(sum(len(e) for e in errs)),
            "median_err_px": float(np.median(allerr)) if len(allerr) else None,
            "p95_err_px": float(np.percentile(allerr, 95)) if len(allerr) else None,
            "time_per_image_s": summarize(d.quality.get("time_s") for d in dets).get("mean"),
        }
        if scales:
            sh = np.asarray(shifts)
            entry.update({
                "pull_px": float(abs(np.mean(scales)) * np.median(halves)),
                "pull_scale": float(np.mean(scales)),
                "shift_px": float(np.linalg.norm(sh.mean(axis=0))),
                "view_shift_median_px": float(np.median(np.linalg.norm(sh, axis=1))),
                "random_rms_px": float(np.median(resid)),
            })
            entry["systematic_px"] = max(entry["pull_px"], entry["shift_px"])
        out[cam] = entry
    return out


# --- detection speed ---------------------------------------------------------------------------

def _orderings(points: np.ndarray, cols: int, rows: int) -> list[np.ndarray]:
    g = np.asarray(points, float).reshape(rows, cols, 2)
    return [g.reshape(-1, 2), g[::-1, ::-1].reshape(-1, 2), g[::-1].reshape(-1, 2), g[:, ::-1].reshape(-1, 2)]


def _median_err(points: np.ndarray | None, true: np.ndarray, board) -> float | None:
    """Median corner error under the best of the grid's symmetric orderings (detector order
    is arbitrary; this scores the positions, not the order)."""
    if points is None or len(points) != len(true):
        return None
    return float(min(np.median(np.linalg.norm(p - true, axis=1)) for p in _orderings(points, board.cols, board.rows)))


def _sb(grey: np.ndarray, board, *, accuracy: bool) -> np.ndarray | None:
    import cv2

    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE
    if accuracy:
        flags |= cv2.CALIB_CB_ACCURACY
    ok, c = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=flags)
    return c.reshape(-1, 2).astype(float) if ok else None


def _classic(grey: np.ndarray, board) -> np.ndarray | None:
    import cv2

    ok, c = cv2.findChessboardCorners(grey, board.pattern_size,
                                      flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    # half-window 11 px (OpenCV's sample), smaller when the squares are small: a window
    # wider than ~0.8 squares reaches the neighbouring corners
    g = c.reshape(board.rows, board.cols, 2)
    spacing = float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=2)))
    r = int(np.clip(np.floor(0.4 * spacing), 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    c = c.astype(np.float32)
    cv2.cornerSubPix(grey, c, (r, r), (-1, -1), crit)
    return c.reshape(-1, 2).astype(float)


def _tofcal(grey: np.ndarray, board) -> np.ndarray | None:
    from tofcal.detect.checkerboard import detect_checkerboard

    d = detect_checkerboard(grey, board, camera="rgb")
    if not d.found or len(d.ids) != board.n_points:
        return None
    return d.points_px[np.argsort(d.ids)]


DETECTORS = {
    "tofcal": ("tofcal detect_checkerboard (default)", _tofcal),
    "sb": ("findChessboardCornersSB", lambda g, b: _sb(g, b, accuracy=False)),
    "sb_accuracy": ("findChessboardCornersSB + CALIB_CB_ACCURACY", lambda g, b: _sb(g, b, accuracy=True)),
    "classic": ("findChessboardCorners + cornerSubPix (half-window <= 11 px)", _classic),
}


def speed_sets(sizes: dict[str, tuple[int, int]], n_images: dict[str, int]):
    """SynthConfigs of the RGB images the speed benchmark renders (ToF small: unused)."""
    from .common import synth_config

    cfgs = {}
    for name, size in sizes.items():
        big = size[0] * size[1] > 4_000_000
        cfgs[name] = synth_config(n_views=n_images[name], seed=7, rgb_size=size, tof_size=(80, 60),
                                  supersample=2 if big else 4, tof_supersample=1)
    return cfgs


def _helper_render():
    """bench/detect_speed.py's render(size, seed=) (the detection helper's 12 MP test image:
    pinhole, 2x2 supersampled, 1.5 px blur), or None when that module is absent."""
    try:
        from . import detect_speed as helper
    except ImportError:
        return None
    return getattr(helper, "render", None)


def speed_images(sizes: dict[str, tuple[int, int]], n_images: dict[str, int]) -> dict[str, list[dict[str, Any]]]:
    """Per size: the images to time, each {source, name, bgr, grey, true (N, 2), board}.

    Sources: ``synth`` (tofcal.synth views, cached sets: lens distortion, 0.6 px blur) and,
    when bench/detect_speed.py exists, ``detect_speed.render`` (one view per size).
    """
    import cv2

    from tofcal.board import Board
    from tofcal.capture import load_capture_set, read_image

    helper = _helper_render()
    out: dict[str, list[dict[str, Any]]] = {}
    for name, cfg in speed_sets(sizes, n_images).items():
        imgs: list[dict[str, Any]] = []
        folder = set_dir(cfg)
        truth = read_truth(folder)
        tv = {v["view"]: np.asarray(v["rgb_points_px"], float) for v in truth["views"]}
        board = Board.parse(cfg.board)
        for v in load_capture_set(folder).views:
            bgr = read_image(v.rgb)
            imgs.append({"source": "synth", "name": v.stem, "bgr": bgr,
                         "grey": cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), "true": tv[v.stem], "board": board})
        if helper is not None:
            try:
                b, grey, bgr, true = helper(tuple(cfg.rgb_size), seed=0)
                imgs.append({"source": "detect_speed.render", "name": "0", "bgr": bgr, "grey": grey,
                             "true": np.asarray(true, float), "board": b})
            except Exception as e:  # noqa: BLE001 - the helper's API may change; say so
                log(f"  bench/detect_speed.py render() failed: {type(e).__name__}: {e}")
        out[name] = imgs
    return out


def detect_speed(sizes: dict[str, tuple[int, int]], n_images: dict[str, int], *,
                 detectors: tuple[str, ...] = tuple(DETECTORS)) -> dict[str, Any]:
    """Time each detector on the RGB images of each size; median corner error vs truth.

    Returns {size name: {"size": (w, h), "n_images": n, "sources": {...}, detector:
    {time_s (mean per image), times_s, found, median_err_px (median over images),
    by_source: {source: {time_s, median_err_px}}}}}. Each detector runs once per image:
    tofcal's on the colour image (its grey conversion included), OpenCV's on the grey
    image (conversion not timed), OpenCV at its default thread count.
    """
    out: dict[str, Any] = {}
    for name, imgs in speed_images(sizes, n_images).items():
        w, h = sizes[name]
        res: dict[str, Any] = {"size": [w, h], "n_images": len(imgs), "megapixels": w * h / 1e6,
                               "sources": sorted({i["source"] for i in imgs})}
        for key in detectors:
            label, fn = DETECTORS[key]
            per = []
            for im in imgs:
                x = im["bgr"] if key == "tofcal" else im["grey"]
                t0 = time.perf_counter()
                pts = fn(x, im["board"])
                dt = time.perf_counter() - t0
                per.append((im["source"], dt, _median_err(pts, im["true"], im["board"])))
            errs = [e for _, _, e in per if e is not None]
            by_source = {}
            for src in res["sources"]:
                t = [dt for s, dt, _ in per if s == src]
                e = [x for s, _, x in per if s == src and x is not None]
                by_source[src] = {"time_s": float(np.mean(t)), "median_err_px": float(np.median(e)) if e else None,
                                  "found": len(e), "n": len(t)}
            res[key] = {"label": label, "time_s": float(np.mean([dt for _, dt, _ in per])),
                        "times_s": [dt for _, dt, _ in per], "found": len(errs),
                        "median_err_px": float(np.median(errs)) if errs else None, "by_source": by_source}
            log(f"  detect speed {name}: {key} {res[key]['time_s']:.2f} s/image, err {res[key]['median_err_px']}")
        out[name] = res
    return out


# --- one core, per image kind (issue 16) ----------------------------------------------------------

def one_core_speed(folder, board_spec: str, *, n_views: int | None = None, repeats: int = 2) -> dict[str, Any]:
    """Seconds per image of tofcal's detector and of ``findChessboardCornersSB`` (EXHAUSTIVE |
    NORMALIZE_IMAGE on the min-max 8-bit image: the OpenCV-only user's first try) on the
    colour and IR images of one synthetic set, OpenCV at one thread (one core), best of
    ``repeats`` per image: wall time and CPU time (process_time: on a shared machine the
    work without the waiting for a core). Ratios tofcal / SB of the sums, found counts and
    tofcal's median / p95 corner error against the true projections.
    """
    import cv2

    from tofcal.board import Board
    from tofcal.capture import load_capture_set, read_image
    from tofcal.detect.checkerboard import detect_checkerboard

    from .solvers import _minmax8

    board = Board.parse(board_spec)
    cs = load_capture_set(folder)
    tv = {v["view"]: v for v in read_truth(folder)["views"]}
    views = cs.views[:n_views] if n_views else cs.views
    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)

    def best(fn):
        wall = cpu = float("inf")
        out = None
        for _ in range(max(1, repeats)):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
        return wall, cpu, out

    def sb(img8):
        cv2.setRNGSeed(0x7f4a)
        ok, c = cv2.findChessboardCornersSB(img8, board.pattern_size,
                                            flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE)
        return ok

    out: dict[str, Any] = {"set": str(folder), "n_views": len(views), "repeats": repeats}
    try:
        for cam, key in (("rgb", "rgb_points_px"), ("ir", "tof_points_px")):
            tw, tc, sw, sc, errs, n_sb, size = [], [], [], [], [], 0, None
            for v in views:
                p = v.path(cam)
                if p is None:
                    continue
                img = read_image(p)
                size = [int(img.shape[1]), int(img.shape[0])]
                w, c, det = best(lambda: detect_checkerboard(img, board, camera=cam, view=v.stem))
                tw.append(w)
                tc.append(c)
                if det.found:
                    true = np.asarray(tv[v.stem][key], float)[np.asarray(det.ids, int)]
                    errs.append(np.linalg.norm(det.points_px - true, axis=1))
                img8 = _minmax8(img)
                w, c, ok = best(lambda: sb(img8))
                sw.append(w)
                sc.append(c)
                n_sb += bool(ok)
            if not tw:
                continue
            e = np.concatenate(errs) if errs else np.zeros(0)
            out[cam] = {"size": size, "n": len(tw), "found": len(errs), "sb_found": n_sb,
                        "time_s": float(np.mean(tw)), "cpu_s": float(np.mean(tc)),
                        "sb_time_s": float(np.mean(sw)), "sb_cpu_s": float(np.mean(sc)),
                        "ratio_wall": float(np.sum(tw) / np.sum(sw)), "ratio_cpu": float(np.sum(tc) / np.sum(sc)),
                        "median_err_px": float(np.median(e)) if e.size else None,
                        "p95_err_px": float(np.percentile(e, 95)) if e.size else None}
            log(f"  one core {cam}: tofcal {out[cam]['time_s']:.3f} s/image (CPU {out[cam]['cpu_s']:.3f}), "
                f"SB {out[cam]['sb_time_s']:.3f} (CPU {out[cam]['sb_cpu_s']:.3f})")
    finally:
        cv2.setNumThreads(n_threads)
    return out
