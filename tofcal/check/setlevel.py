"""Set-level capture-check figures and the verdict: coverage, ROS ranges, pose spread.

All functions take the rows of :mod:`tofcal.check.view` (or plain arrays) and thresholds;
advice strings name the views and say what to retake.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Callable, Iterable

import numpy as np

from ..capture import CameraSpec
from ..geometry import rotation_angle_deg
from .thresholds import CheckThresholds
from .view import ViewCheck, issue_text

CAMERA_LABEL = {"rgb": "RGB", "ir": "ToF"}
ROS_NAMES = ("X", "Y", "size", "skew")
ROS_RANGES = (0.7, 0.7, 0.4, 0.5)  # ROS camera_calibration param_ranges
LEVELS = {"PASS": 0, "WARN": 1, "FAIL": 2}
SET_LEVEL_CODES = ("size_mismatch", "duplicate")


def coverage_grid(points_px: np.ndarray, image_size: tuple[int, int], *, cols: int = 8,
                  rows: int = 6) -> np.ndarray:
    """(rows, cols) int counts of (N, 2) points in an even grid of cells over the image."""
    w, h = float(image_size[0]), float(image_size[1])
    p = np.asarray(points_px, float).reshape(-1, 2)
    ok = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
    p = p[ok]
    ci = np.clip(((p[:, 0] + 0.5) / w * cols).astype(int), 0, cols - 1)
    ri = np.clip(((p[:, 1] + 0.5) / h * rows).astype(int), 0, rows - 1)
    grid = np.zeros((rows, cols), int)
    np.add.at(grid, (ri, ci), 1)
    return grid


def heatmap_lines(grid: np.ndarray) -> list[str]:
    """A small text heatmap: '.' for an empty cell, 1-9 for the count relative to the most."""
    m = grid.max() if grid.size else 0
    lines = []
    for r in grid:
        cells = ["." if c == 0 else str(max(1, int(np.ceil(9 * c / m)))) for c in r]
        lines.append("|" + "".join(cells) + "|")
    return lines


QUADRANTS = ("upper-left", "upper-right", "lower-left", "lower-right")


def quadrant_coverage(grid: np.ndarray) -> dict[str, float]:
    """Fraction of covered cells in each quarter of the grid (odd sizes: middle cells count in both)."""
    rows, cols = grid.shape
    rh, ch = (rows + 1) // 2, (cols + 1) // 2
    parts = {"upper-left": grid[:rh, :ch], "upper-right": grid[:rh, cols - ch:],
             "lower-left": grid[rows - rh:, :ch], "lower-right": grid[rows - rh:, cols - ch:]}
    return {k: float((v > 0).mean()) for k, v in parts.items()}


def ros_progress(params: list[list[float]]) -> dict[str, Any]:
    """ROS camera_calibration progress from per-view [X, Y, size, skew].

    min / max of each; size and skew count from 0 (small or unskewed boards are not
    rewarded); progress = min(range / (0.7, 0.7, 0.4, 0.5), 1).
    """
    if not params:
        return {n: {"min": None, "max": None, "progress": 0.0} for n in ROS_NAMES}
    P = np.asarray(params, float)
    lo, hi = P.min(axis=0), P.max(axis=0)
    lo_used = np.array([lo[0], lo[1], 0.0, 0.0])
    out = {}
    for k, n in enumerate(ROS_NAMES):
        out[n] = {"min": float(lo[k]), "max": float(hi[k]),
                  "progress": float(min((hi[k] - lo_used[k]) / ROS_RANGES[k], 1.0))}
    return out


def near_duplicates(poses: dict[str, dict[str, Any]], *, rotation_deg: float,
                    translation_frac: float) -> dict[str, str]:
    """{view: earlier view} for poses closer than both limits to an earlier one.

    poses : {view: {"R_cam_board", "centre_mm", "distance_mm"}} in view order. Translation
    is the board-centre shift over the mean distance of the two (scale-free, so it does not
    depend on a guessed focal length).
    """
    out: dict[str, str] = {}
    items = [(v, p) for v, p in poses.items() if p is not None]
    for i, (vi, pi) in enumerate(items):
        for vj, pj in items[:i]:
            if vj in out:
                continue
            rot = rotation_angle_deg(pi["R_cam_board"], pj["R_cam_board"])
            shift = np.linalg.norm(np.asarray(pi["centre_mm"]) - np.asarray(pj["centre_mm"]))
            scale = 0.5 * (pi["distance_mm"] + pj["distance_mm"])
            if rot < rotation_deg and shift / scale < translation_frac:
                out[vi] = vj
                break
    return out


def _views_text(views: Iterable[str], limit: int = 8) -> str:
    v = list(views)
    s = ", ".join(v[:limit])
    if len(v) > limit:
        s += f" (+{len(v) - limit} more)"
    return ("view " if len(v) == 1 else "views ") + s


def _mark_size_mismatch(rows: list[ViewCheck], streams: Iterable[str] = ("rgb", "ir", "depth")
                        ) -> tuple[dict[str, tuple[int, int]], set[tuple[str, str]]]:
    """Add a size_mismatch issue to rows whose image differs from its folder's majority.

    Returns ({stream: the common size}, {(view, stream) of the images that differ})."""
    common: dict[str, tuple[int, int]] = {}
    odd: set[tuple[str, str]] = set()
    for cam in streams:
        sizes = [r.sizes.get(cam) for r in rows if r.sizes.get(cam)]
        if not sizes:
            continue
        common[cam] = Counter(sizes).most_common(1)[0][0]
        for r in rows:
            s = r.sizes.get(cam)
            if s and s != common[cam]:
                odd.add((r.view, cam))
                r.add("size_mismatch", f"{cam}/ image size {s[0]}x{s[1]} differs from the "
                      f"{common[cam][0]}x{common[cam][1]} of the rest of {cam}/")
    return common, odd


def usable(row: ViewCheck, cameras: tuple[str, ...], board_kind: str) -> bool:
    """A view the calibration can use: the board seen in every camera of the pair."""
    if row.has("size_mismatch"):
        return False
    tof_cams = [c for c in ("ir", "depth") if c in cameras and (c == "ir" or board_kind == "holes")]
    need = []
    if "rgb" in cameras:
        need.append(bool(row.found.get("rgb")))
    if tof_cams:
        need.append(any(bool(row.found.get(c)) for c in tof_cams))
    return bool(need) and all(need)


def detection_stream(camera: CameraSpec) -> str:
    """The stream whose detections give a camera's coverage, ROS figures and poses."""
    return camera.streams["image"] if camera.kind == "color" else camera.streams["ir"]


def board_streams(camera: CameraSpec, board_kind: str) -> list[str]:
    """The streams the board may be found in: the colour image; the IR (and for a hole
    board the depth) of a ToF camera."""
    if camera.kind == "color":
        return [camera.streams["image"]]
    return [camera.streams["ir"]] + ([camera.streams["depth"]] if board_kind == "holes" else [])


def camera_usable(row: ViewCheck, camera: CameraSpec, board_kind: str, odd: set[tuple[str, str]]) -> bool:
    """The board found in one of the camera's streams and none of its images of another size."""
    if any((row.view, k) in odd for k in camera.streams.values()):
        return False
    return any(bool(row.found.get(k)) for k in board_streams(camera, board_kind))


# --- shared by the pair and the rig summaries -------------------------------------------------
Say = Callable[..., None]


def _views_advice(n: int, n_usable: int, noun: str, th: CheckThresholds, say: Say, *, who: str = "",
                  suffix: str = "", camera: str | None = None) -> None:
    """too_few_views (FAIL) / few_views (WARN) on ``n`` distinct usable views."""
    dup_note = f" ({n_usable - n} more are near-duplicates)" if n_usable > n else ""
    if n < th.pairs_fail:
        say("FAIL", "too_few_views" + suffix, f"{who}only {n} {noun}{dup_note}; {th.pairs_warn} or more "
            f"recommended, at least {th.pairs_fail} needed", camera=camera)
    elif n < th.pairs_warn:
        say("WARN", "few_views" + suffix, f"{who}only {n} {noun}{dup_note}; {th.pairs_warn} or more recommended",
            camera=camera)


def _grouped_issues(rows: list[ViewCheck], say: Say) -> None:
    """One WARN line per issue code naming its views (INFO issues are left on the rows)."""
    by_code: dict[str, list[str]] = {}
    first_msg: dict[str, str] = {}
    for r in rows:
        for i in r.issues:
            if i.get("level") == "INFO":
                continue
            by_code.setdefault(i["code"], [])
            first_msg.setdefault(i["code"], i["message"])
            if r.view not in by_code[i["code"]]:
                by_code[i["code"]].append(r.view)
    for code, views in by_code.items():
        # one view: its own message (names the file, the figure); several: the common text
        text = first_msg[code] if len(views) == 1 else issue_text(code)
        if len(views) > 1 and code in ("unreadable", "check_error"):
            text += f" (first: {first_msg[code]})"  # name a file and its problem
        say("WARN", code, f"{_views_text(views)}: {text}", views)


def _coverage(dets: list, size: tuple[int, int], params: list, th: CheckThresholds, say: Say, *,
              label: str, suffix: str, camera: str | None = None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(coverage figures, ROS progress or None) of one camera's usable detections, with
    the coverage_ / quadrant_ / board_size_ / ros_ advice (codes end in ``suffix``)."""
    pts = np.concatenate([d.points_px for d in dets]) if dets else np.zeros((0, 2))
    grid = coverage_grid(pts, size, cols=th.coverage_cols, rows=th.coverage_rows)
    frac = float((grid > 0).mean())
    quads = quadrant_coverage(grid)
    cov = {"grid": grid.tolist(), "fraction": frac, "quadrants": quads, "heatmap": heatmap_lines(grid)}
    if not dets:
        return cov, None
    if frac < th.coverage_fail:
        say("FAIL", f"coverage_{suffix}", f"board points cover only {100 * frac:.0f}% of the {label} "
            f"image; move the board into the empty cells", camera=camera)
    elif frac < th.coverage_warn:
        say("WARN", f"coverage_{suffix}", f"board points cover only {100 * frac:.0f}% of the {label} "
            f"image; move the board into the empty cells, especially the corners", camera=camera)
    for q in QUADRANTS:
        if quads[q] == 0:
            say("WARN", f"quadrant_{suffix}", f"no view covers the {q} quarter of the {label} image", camera=camera)
        elif quads[q] < th.quadrant_warn:
            say("WARN", f"quadrant_{suffix}", f"little coverage of the {q} quarter of the {label} image "
                f"({100 * quads[q]:.0f}% of its cells)", camera=camera)
    ros = ros_progress(params)
    big = ros["size"]["max"]
    if big is not None and big < th.board_size_fail:
        say("FAIL", f"board_size_{suffix}", f"boards are small in the {label} image (largest {big:.2f} of the "
            f"image size, ROS 'size'); bring the board closer so it spans at least {th.board_size_warn:g}",
            camera=camera)
    elif big is not None and big < th.board_size_warn:
        say("WARN", f"board_size_{suffix}", f"boards are small in the {label} image (largest {big:.2f} of the "
            f"image size, ROS 'size'); add some views with the board closer", camera=camera)
    slow = [f"{k} {100 * v['progress']:.0f}%" for k, v in ros.items() if v["progress"] < th.ros_progress_warn]
    if slow:
        say("WARN", f"ros_{suffix}", f"{label} pose variety (ROS-style progress) is low: " + ", ".join(slow),
            camera=camera)
    return cov, ros


def _tilt(P: list[dict[str, Any]], th: CheckThresholds, say: Say, *, camera_key: str, who: str = "",
          suffix: str = "", camera: str | None = None) -> dict[str, Any]:
    """Tilt range of the poses ``P`` with the no_tilt / little_tilt / tilt_axis advice."""
    tx = np.array([p["tilt_x_deg"] for p in P])
    ty = np.array([p["tilt_y_deg"] for p in P])
    tt = np.array([p["tilt_deg"] for p in P])
    out = {"camera": camera_key, "max_deg": float(tt.max()),
           "x_min_deg": float(tx.min()), "x_max_deg": float(tx.max()),
           "y_min_deg": float(ty.min()), "y_max_deg": float(ty.max())}
    if tt.max() < th.tilt_max_fail_deg:
        say("FAIL", "no_tilt" + suffix, f"{who}all boards within {th.tilt_max_fail_deg:g} degrees of fronto-parallel: "
            "focal length will be poorly determined; tilt the board 20-40 degrees", camera=camera)
    elif tt.max() < th.tilt_max_warn_deg:
        say("WARN", "little_tilt" + suffix, f"{who}largest board tilt is {tt.max():.0f} degrees: tilt some views "
            f"{th.tilt_max_warn_deg:g}-40 degrees so the focal length is well determined", camera=camera)
    for name, arr, how in (("horizontal", tx, "top/bottom edge away"), ("vertical", ty, "left/right edge away")):
        if np.ptp(arr) < th.tilt_axis_range_warn_deg and tt.max() >= th.tilt_max_fail_deg:
            say("WARN", "tilt_axis" + suffix, f"{who}tilt about the {name} image axis spans only {np.ptp(arr):.0f} "
                f"degrees; add views with the {how}", camera=camera)
    return out


def _distance(dd: list[float], n_use: int, P: list[dict[str, Any]], pnp_from: str, th: CheckThresholds,
              say: Say) -> dict[str, Any]:
    """Board distances: measured depth when most usable views have one (true mm), else PnP
    (scaled by the focal guess), with the distance_spread advice."""
    dd = [d for d in dd if d]
    if len(dd) >= max(2, n_use // 2):
        dist, src = np.array(dd), "depth"
    else:
        dist, src = np.array([p["distance_mm"] for p in P]), f"pnp-{pnp_from}"
    ratio = float(dist.max() / dist.min()) if dist.min() > 0 else float("inf")
    out = {"source": src, "min_mm": float(dist.min()), "max_mm": float(dist.max()), "ratio": ratio,
           "intrinsics": P[0].get("intrinsics") if src.startswith("pnp") else "measured"}
    if len(dist) >= 2 and ratio < th.distance_ratio_warn:
        say("WARN", "distance_spread", f"board distances span only {dist.min():.0f}-{dist.max():.0f} mm "
            f"(x{ratio:.2f}); a depth model needs a spread: add near and far views")
    return out


def _verdict(out: dict[str, Any], advice: list[dict[str, Any]]) -> dict[str, Any]:
    level = max((LEVELS[a["level"]] for a in advice), default=0)
    out["verdict"] = {0: "PASS", 1: "WARN", 2: "FAIL"}[level]
    out["advice"] = sorted(advice, key=lambda a: -LEVELS[a["level"]])
    return out


def _advice_list() -> tuple[list[dict[str, Any]], Say]:
    advice: list[dict[str, Any]] = []

    def say(level: str, code: str, message: str, views: list[str] = (), camera: str | None = None) -> None:
        a = {"level": level, "code": code, "message": message, "views": list(views)}
        if camera is not None:
            a["camera"] = camera
        advice.append(a)

    return advice, say


def summarize(rows: list[ViewCheck], *, cameras: tuple[str, ...], board_kind: str,
              thresholds: CheckThresholds, problems: list[str] = (),
              rig: list[CameraSpec] | None = None) -> dict[str, Any]:
    """Set-level figures, advice and the verdict.

    Returns {"verdict", "advice": [{"level", "code", "message", "views"}], "n_views",
    "n_usable", "n_distinct", "coverage": {cam: {...}}, "ros": {cam: {...}}, "tilt": {...},
    "distance": {...}, "duplicates": {...}, "size": {cam: [w, h]}}.
    rig : the named cameras of a rig (rig.toml [cameras.*]): every camera is summarized on
    its own instead (:func:`summarize_rig`); None: the default layout's pair or single camera.
    """
    if rig is not None:
        return summarize_rig(rows, rig=rig, cameras=cameras, board_kind=board_kind, thresholds=thresholds,
                             problems=problems)
    th = thresholds
    for r in rows:  # set-level issues are recomputed on every call (--watch re-summarizes)
        r.issues = [i for i in r.issues if i["code"] not in SET_LEVEL_CODES]
    advice, say = _advice_list()
    common, _ = _mark_size_mismatch(rows)
    out: dict[str, Any] = {"n_views": len(rows), "size": {k: list(v) for k, v in common.items()}}
    pair = "rgb" in cameras and ("ir" in cameras or (board_kind == "holes" and "depth" in cameras))
    # --- near duplicates (on the RGB poses, else the ToF ones) -----------------------
    pose_cam = "rgb" if "rgb" in cameras else "ir"
    poses = {r.view: r.figures.get("pose", {}).get(pose_cam) for r in rows}
    dups = near_duplicates(poses, rotation_deg=th.duplicate_rotation_deg,
                           translation_frac=th.duplicate_translation_frac)
    for r in rows:
        if r.view in dups:
            r.add("duplicate", f"near-duplicate of view {dups[r.view]}")
    out["duplicates"] = dups
    use = [r for r in rows if usable(r, cameras, board_kind)]
    distinct = [r for r in use if r.view not in dups]
    out["n_usable"], out["n_distinct"] = len(use), len(distinct)
    out["usable_views"] = [r.view for r in use]
    _views_advice(len(distinct), len(use), "usable pairs" if pair else "usable views", th, say)
    _grouped_issues(rows, say)
    for p in problems:
        say("WARN", "loading", p)
    # --- coverage and ROS ranges per camera -----------------------------------------------
    out["coverage"], out["ros"] = {}, {}
    # a coded board's view is used by each camera that found it (a partial view seen by one
    # camera only still adds its points: calibrate_rig uses it), so its coverage counts them
    coded = board_kind in ("charuco", "aprilgrid")
    for cam in ("rgb", "ir"):
        if cam not in cameras or cam not in common:
            continue
        cov_rows = [r for r in rows if not r.has("size_mismatch")] if coded else use
        dets = [r.detections[cam] for r in cov_rows if cam in r.detections and r.detections[cam].found]
        params = [r.figures["ros"][cam] for r in use if r.figures.get("ros", {}).get(cam)]
        cov, ros = _coverage(dets, common[cam], params, th, say, label=CAMERA_LABEL[cam], suffix=cam)
        out["coverage"][cam] = cov
        if ros is not None:
            out["ros"][cam] = ros
    # --- tilt and distance ----------------------------------------------------------------
    tilt_cam = "rgb" if "rgb" in cameras else "ir"
    P = [r.figures["pose"].get(tilt_cam) for r in use if r.figures.get("pose", {}).get(tilt_cam)]
    if P:
        out["tilt"] = _tilt(P, th, say, camera_key=tilt_cam)
        dd = [r.figures.get("depth", {}).get("median_mm") for r in use]
        out["distance"] = _distance(dd, len(use), P, tilt_cam, th, say)
    if pair and "ir" in common and "depth" in common and common["ir"] != common["depth"]:
        say("WARN", "ir_depth_size", f"IR images are {common['ir'][0]}x{common['ir'][1]} but depth maps "
            f"{common['depth'][0]}x{common['depth'][1]}: depth cannot be checked on the IR board region")
    return _verdict(out, advice)


#: a camera sharing fewer usable views than this with the other cameras cannot be tied into the rig
SHARED_VIEWS_MIN = 3


def shared_views(usable_by: dict[str, set[str]]) -> dict[str, dict[str, int]]:
    """{a: {b: number of views usable in both a and b}} from {camera: its usable views}
    (the diagonal: a's usable views)."""
    return {a: {b: len(va & vb) for b, vb in usable_by.items()} for a, va in usable_by.items()}


def _groups(names: list[str], shared: dict[str, dict[str, int]]) -> list[list[str]]:
    """The cameras in groups that share views (connected through one view or more)."""
    left, out = list(names), []
    while left:
        group = [left.pop(0)]
        todo = list(group)
        while todo:
            a = todo.pop()
            for b in [b for b in left if shared[a][b] > 0]:
                left.remove(b)
                group.append(b)
                todo.append(b)
        out.append([n for n in names if n in group])
    return out


def summarize_rig(rows: list[ViewCheck], *, rig: list[CameraSpec], cameras: tuple[str, ...],
                  board_kind: str, thresholds: CheckThresholds, problems: list[str] = ()) -> dict[str, Any]:
    """Set-level figures of a rig of named cameras: every camera on its own (usable views,
    near-duplicates, coverage, ROS ranges, tilt, with the single-camera limits), the views
    each pair of cameras shares, and the board distances.

    A camera that misses the board in a view, or has no file for it, is normal on a rig
    (INFO on the row); a camera with too few usable views of its own is a FAIL / WARN
    naming it, and one sharing fewer than :data:`SHARED_VIEWS_MIN` usable views with the
    other cameras a WARN (it cannot be tied in). Per-camera advice has a ``camera`` field
    and codes ending in ``_<name>``.

    Returns the keys of :func:`summarize` but ``coverage``, ``ros`` and ``tilt``, which are
    per camera: {"cameras": {name: {"kind", "lens_model", "stream", "streams", "n_files",
    "n_found", "n_usable", "n_distinct", "usable_views", "not_found_views", "missing_views",
    "duplicates", "coverage", "ros", "tilt"}}, "shared": {a: {b: n}}, "groups": [[name]]};
    n_usable / usable_views: views usable in at least one camera, n_distinct: those of them
    not a near-duplicate in every camera that can use them.
    """
    th = thresholds
    for r in rows:
        r.issues = [i for i in r.issues if i["code"] not in SET_LEVEL_CODES]
    advice, say = _advice_list()
    common, odd = _mark_size_mismatch(rows, cameras)
    out: dict[str, Any] = {"n_views": len(rows), "size": {k: list(v) for k, v in common.items()}}
    per: dict[str, dict[str, Any]] = {}
    usable_by: dict[str, set[str]] = {}
    dups_by: dict[str, dict[str, str]] = {}
    use_rows: dict[str, list[ViewCheck]] = {}
    for c in rig:
        s = detection_stream(c)
        use = [r for r in rows if camera_usable(r, c, board_kind, odd)]
        poses = {r.view: r.figures.get("pose", {}).get(s) for r in use}
        dups = near_duplicates(poses, rotation_deg=th.duplicate_rotation_deg,
                               translation_frac=th.duplicate_translation_frac)
        usable_by[c.name], dups_by[c.name], use_rows[c.name] = {r.view for r in use}, dups, use
        have = {r.view for r in rows if any(r.files.get(k) for k in c.streams.values())}
        found = {r.view for r in rows if any(r.found.get(k) for k in board_streams(c, board_kind))}
        per[c.name] = {"kind": c.kind, "lens_model": c.lens_model or "opencv5", "stream": s,
                       "streams": dict(c.streams), "n_files": len(have), "n_found": len(found),
                       "n_usable": len(use), "n_distinct": len([r for r in use if r.view not in dups]),
                       "usable_views": [r.view for r in use],
                       "not_found_views": [r.view for r in rows if r.view in have and r.view not in found],
                       "missing_views": [r.view for r in rows if r.view not in have], "duplicates": dups,
                       "coverage": None, "ros": None, "tilt": None}
    # a view is a near-duplicate when it is one in the first camera (rig order) that says so
    merged: dict[str, str] = {}
    for c in rig:
        for v, e in dups_by[c.name].items():
            merged.setdefault(v, e)
    for r in rows:
        if r.view in merged:
            r.add("duplicate", f"near-duplicate of view {merged[r.view]}")
    out["duplicates"] = merged
    any_use = [r for r in rows if any(r.view in usable_by[c.name] for c in rig)]
    distinct = [r for r in any_use if any(r.view in usable_by[c.name] and r.view not in dups_by[c.name]
                                          for c in rig)]
    out["n_usable"], out["n_distinct"] = len(any_use), len(distinct)
    out["usable_views"] = [r.view for r in any_use]
    for c in rig:
        p = per[c.name]
        _views_advice(p["n_distinct"], p["n_usable"], "usable views", th, say, who=f"camera {c.name}: ",
                      suffix=f"_{c.name}", camera=c.name)
    # --- which views the cameras share ------------------------------------------------------
    shared = shared_views(usable_by)
    out["shared"] = shared
    if len(rig) > 1:
        for c in rig:
            others = set().union(*[usable_by[o.name] for o in rig if o is not c])
            n = len(usable_by[c.name] & others)
            if n < SHARED_VIEWS_MIN:
                each = ", ".join(f"{o.name} {shared[c.name][o.name]}" for o in rig if o is not c)
                say("WARN", f"shared_views_{c.name}", f"camera {c.name} shares only {n} usable view"
                    f"{'' if n == 1 else 's'} with the other cameras ({each}); {SHARED_VIEWS_MIN} or more are "
                    f"needed to tie it into the rig: add views it sees together with another camera",
                    camera=c.name)
        groups = _groups([c.name for c in rig], shared)
        out["groups"] = groups
        if sum(len(g) > 1 for g in groups) > 1:  # a lone camera is named by its shared_views line
            say("WARN", "rig_split", "the cameras fall into groups that share no view: "
                + " | ".join(", ".join(g) for g in groups) + "; add views seen by cameras of two groups")
    _grouped_issues(rows, say)
    for p in problems:
        say("WARN", "loading", p)
    # --- per camera: coverage, ROS ranges, tilt ------------------------------------------------
    for c in rig:
        s, use = per[c.name]["stream"], use_rows[c.name]
        if s not in common:
            continue
        dets = [r.detections[s] for r in use if s in r.detections and r.detections[s].found]
        params = [r.figures["ros"][s] for r in use if r.figures.get("ros", {}).get(s)]
        per[c.name]["coverage"], per[c.name]["ros"] = _coverage(dets, common[s], params, th, say, label=c.name,
                                                                suffix=c.name, camera=c.name)
        P = [r.figures["pose"][s] for r in use if r.figures.get("pose", {}).get(s)]
        if P:
            per[c.name]["tilt"] = _tilt(P, th, say, camera_key=c.name, who=f"camera {c.name}: ",
                                        suffix=f"_{c.name}", camera=c.name)
    out["cameras"] = per
    # --- distances: the (first) ToF camera's measured depth, else PnP of the first camera with poses
    tof = next((c for c in rig if c.kind == "tof"), None)
    dd, n_use = [], 0
    if tof is not None:
        d_s = tof.streams["depth"]
        dd = [r.figures.get(d_s, {}).get("median_mm") for r in use_rows[tof.name]]
        n_use = len(use_rows[tof.name])
    for c in rig:
        s = per[c.name]["stream"]
        P = [r.figures["pose"][s] for r in use_rows[c.name] if r.figures.get("pose", {}).get(s)]
        if P:
            out["distance"] = _distance(dd, n_use, P, c.name, th, say)
            break
    for c in rig:
        if c.kind != "tof":
            continue
        ir_s, d_s = c.streams["ir"], c.streams["depth"]
        if ir_s in common and d_s in common and common[ir_s] != common[d_s]:
            who = "" if ir_s == "ir" else f"camera {c.name}: "
            say("WARN", "ir_depth_size" + ("" if ir_s == "ir" else f"_{c.name}"),
                f"{who}IR images are {common[ir_s][0]}x{common[ir_s][1]} but depth maps "
                f"{common[d_s][0]}x{common[d_s][1]}: depth cannot be checked on the IR board region",
                camera=c.name)
    return _verdict(out, advice)
