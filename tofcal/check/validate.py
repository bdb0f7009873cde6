"""Validate a calibration on views it never saw: predict each camera from the other.

For every view and every ordered pair of cameras (src, dst) that both found the board:
the board pose from src's corners (PnP with src's model), moved into dst with the
calibration's extrinsics and projected into dst's image, against dst's detected corners
(px). For every ToF camera with depth maps: the board plane (pose from each other camera,
and from the ToF camera's own IR corners as a diagnostic) along each ToF pixel's ray,
against the measured depth corrected with the calibration's depth model (mm: median
absolute error and bias = median of corrected - predicted).

No ground truth is needed: this is how two calibrations of the same rig are compared
(ours against the one that came with the sensor). Views the calibration used are left out
by default (its provenance lists the images it read, with hashes); ``views="all"``
evaluates every view (in-sample: optimistic). Frames and units: docs/conventions.md.
Entry point: :func:`validate`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import InputError

#: depth samples per view (the solve uses 500; the check can afford more)
VALIDATE_DEPTH_SAMPLES = 2000


@dataclass
class ValidationResult:
    """What :func:`validate` measured.

    views : the views evaluated; in_sample : True when the calibration used some of them.
    transfer : one summary per direction {src, dst, n_views, n_points, rms_px, median_px,
    worst_view, worst_rms_px}; transfer_views : one row per view and direction {view, src,
    dst, n_points, rms_px, median_px, mean_dx_px, mean_dy_px, relabelled}.
    depth : one summary per (pose source, ToF camera) {src, tof, n_views, n_samples,
    median_abs_mm, bias_mm, rms_mm}; depth_views : the same per view.
    notes : what was skipped and why.
    """

    calibration: str
    capture_set: str
    views: list[str]
    in_sample: bool
    transfer: list[dict[str, Any]] = field(default_factory=list)
    transfer_views: list[dict[str, Any]] = field(default_factory=list)
    depth: list[dict[str, Any]] = field(default_factory=list)
    depth_views: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "validation", "calibration": self.calibration, "capture_set": self.capture_set,
                "views": list(self.views), "in_sample": self.in_sample, "transfer": self.transfer,
                "transfer_views": self.transfer_views, "depth": self.depth, "depth_views": self.depth_views,
                "notes": list(self.notes)}

    def summary(self, src: str, dst: str) -> dict[str, Any] | None:
        """The transfer summary src -> dst, or None."""
        return next((s for s in self.transfer if s["src"] == src and s["dst"] == dst), None)

    def depth_summary(self, src: str, tof: str) -> dict[str, Any] | None:
        return next((s for s in self.depth if s["src"] == src and s["tof"] == tof), None)


# --- the calibration as cameras and poses ---------------------------------------------------------
@dataclass
class _Cal:
    cameras: dict[str, Any]          # name -> CameraModel
    kinds: dict[str, str]
    R_ref: dict[str, np.ndarray]     # X_ref = R_ref[c] X_c + t_ref[c]
    t_ref: dict[str, np.ndarray]
    depth: dict[str, tuple[Any, np.ndarray, str | None]]  # tof -> (DepthCorrection, params, kind)

    def transform(self, dst: str, src: str) -> tuple[np.ndarray, np.ndarray]:
        """(R_dst_src, t_dst_src_mm)."""
        Rd, td, Rs, ts = self.R_ref[dst], self.t_ref[dst], self.R_ref[src], self.t_ref[src]
        return Rd.T @ Rs, Rd.T @ (ts - td)


def _calibration(d: dict[str, Any], source: str, notes: list[str]) -> _Cal:
    from ..camera import CameraModel
    from ..depth_model import get_model
    from ..formats.results import rig_view

    rv = rig_view(d)
    cams, kinds, R, t, depth = {}, {}, {}, {}, {}
    for name, b in rv["cameras"].items():
        if "image_size" not in b or "K" not in b or "dist" not in b:
            notes.append(f"camera {name}: no image size / K / dist in {source}: not validated")
            continue
        if "extrinsics" not in b:
            notes.append(f"camera {name}: {source} holds no pose for it: not validated")
            continue
        cams[name] = CameraModel.from_K(np.asarray(b["K"], float), b["dist"], tuple(b["image_size"]),
                                        b.get("lens_model"), name=name)
        kinds[name] = b["kind"]
        R[name] = np.asarray(b["extrinsics"]["R"], float)
        t[name] = np.asarray(b["extrinsics"]["t_mm"], float)
        if b["kind"] == "tof":
            dm = b.get("depth_model")
            if isinstance(dm, dict) and dm.get("kind"):
                m = get_model(str(dm["kind"]))
                depth[name] = (m, m.params_from_dict(dm), b.get("depth_kind"))
            else:
                m = get_model("scale_offset")
                notes.append(f"camera {name}: {source} has no depth model: the measured depth is used as it is")
                depth[name] = (m, np.array(m.identity, float), b.get("depth_kind"))
    if len(cams) < 2:
        raise InputError(f"{source}: validation needs two cameras with intrinsics and a pose between them, "
                         f"found {len(cams)} ({', '.join(cams) or 'none'})")
    return _Cal(cams, kinds, R, t, depth)


def _used_views(d: dict[str, Any], cs) -> tuple[set[str], bool]:
    """(stems of ``cs`` whose images the calibration read, whether the file says at all)."""
    from ..formats.results import sha256_file

    inputs = ((d.get("provenance") or {}).get("inputs")) or []
    hashes = {e.get("sha256") for e in inputs if isinstance(e, dict) and e.get("sha256")}
    if not hashes:
        return set(), False
    # views the solve itself left out (no detection, too few points) did not shape it either
    not_used: dict[str, int] = {}
    n_cams = 0
    for b in (d.get("cameras") or {}).values():
        rows = b.get("per_view") if isinstance(b, dict) else None
        if not rows:
            continue
        n_cams += 1
        for r in rows:
            if r.get("excluded"):
                not_used[r["view"]] = not_used.get(r["view"], 0) + 1
    used = set()
    for v in cs.views:
        if not_used.get(v.stem, 0) == n_cams and n_cams:
            continue
        for p in v.files.values():
            if p is not None and Path(p).is_file() and sha256_file(p) in hashes:
                used.add(v.stem)
                break
    return used, True


# --- the measurements -----------------------------------------------------------------------------
def _turns(board) -> tuple[int, ...]:
    """Relabellings of a detected grid that name the same physical picture (corner order is
    ambiguous for a checkerboard: a half turn, and quarter turns when square)."""
    if board.kind != "checkerboard":
        return (0,)
    return (0, 1, 2, 3) if board.cols == board.rows else (0, 2)


def _pose(obj: np.ndarray, px: np.ndarray, cam) -> tuple[np.ndarray, np.ndarray] | None:
    from ..errors import SolveError
    from ..solve.rig import pnp

    try:
        return pnp(obj, px, cam)
    except (SolveError, Exception):  # cv2.error: a degenerate view is skipped, not fatal
        return None


def transfer_errors(obj_src: np.ndarray, px_src: np.ndarray, cam_src, obj_dst: np.ndarray, px_dst: np.ndarray,
                    cam_dst, R_dst_src: np.ndarray, t_dst_src_mm: np.ndarray) -> np.ndarray | None:
    """(N, 2) detected - predicted px in camera dst of the board posed from camera src's corners.

    obj_* : (N, 3) board points (mm) of each camera's detections; px_* : (N, 2) detected px.
    None when PnP in src fails.
    """
    from ..geometry import project_points

    p = _pose(obj_src, px_src, cam_src)
    if p is None:
        return None
    R_sb, t_sb = p
    X_dst = (R_dst_src @ (R_sb @ obj_dst.T + t_sb[:, None]) + t_dst_src_mm[:, None]).T
    if np.any(X_dst[:, 2] <= 0):
        return None
    return np.asarray(px_dst, float) - project_points(X_dst, cam_dst)


def plane_depth_along_rays(pixels_px: np.ndarray, cam, R_cam_board: np.ndarray, t_cam_board_mm: np.ndarray, *,
                           depth_kind: str) -> np.ndarray:
    """(N,) depth (z or radial, mm) of the board plane along each pixel's ray."""
    from ..geometry import rays_from_pixels

    rays = rays_from_pixels(pixels_px, cam)  # z = 1
    n = R_cam_board[:, 2]
    z = float(n @ t_cam_board_mm) / (rays @ n)
    return z * np.linalg.norm(rays, axis=1) if depth_kind == "radial" else z


def _err_row(e: np.ndarray) -> dict[str, float]:
    d = np.hypot(e[:, 0], e[:, 1])
    return {"n_points": int(len(d)), "rms_px": float(np.sqrt(np.mean(d ** 2))), "median_px": float(np.median(d)),
            "mean_dx_px": float(np.mean(e[:, 0])), "mean_dy_px": float(np.mean(e[:, 1]))}


def _depth_row(r: np.ndarray) -> dict[str, float]:
    return {"n_samples": int(len(r)), "median_abs_mm": float(np.median(np.abs(r))), "bias_mm": float(np.median(r)),
            "rms_mm": float(np.sqrt(np.mean(r ** 2)))}


def validate(calib: str | os.PathLike | dict[str, Any], capture_set, *, board=None, detections=None,
             views: str | Sequence[str] = "unseen", depth_kind: str | None = None, jobs: int | None = None,
             seed: int = 0) -> ValidationResult:
    """Transfer errors of a calibration on a capture set (see the module docstring).

    calib : a calibration file (any format tofcal reads) or a results dict (any schema
    version, any number of cameras). capture_set : a folder or a loaded CaptureSet.
    board : a Board, a spec, or None for the set's rig.toml. detections : a DetectionSet or
    a detections.json to reuse (else the set is detected now). views : ``"unseen"`` (the
    views the calibration did not read; every view when it does not say), ``"all"``, or a
    list of stems. depth_kind : what the depth maps hold (default: the calibration's, else
    the set's rig.toml). Raises InputError when nothing can be validated.
    """
    from ..board import Board
    from ..capture import board_for
    from ..capture import CaptureSet, load_capture_set, read_depth
    from ..detect.stage import DetectionSet, detect_set
    from ..formats import load_any

    notes: list[str] = []
    if isinstance(calib, dict):
        d, source = calib, "calibration"
    else:
        source = str(calib)
        d = load_any(calib)
    cal = _calibration(d, source, notes)
    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    brd = board if isinstance(board, Board) else board_for(board, cs.root)

    specs = {c.name: c for c in cs.rig}
    names = [n for n in cal.cameras if n in specs]
    for n in cal.cameras:
        if n not in specs:
            notes.append(f"camera {n} of the calibration is not in {cs.root} "
                         f"(cameras: {', '.join(specs) or 'none'}): not validated")
    if len(names) < 2:
        raise InputError(f"{cs.root}: fewer than two of the calibration's cameras ({', '.join(cal.cameras)}) "
                         f"are in the set (it has {', '.join(specs) or 'none'})")
    for n in names:
        if specs[n].kind != cal.kinds[n]:
            notes.append(f"camera {n}: {cal.kinds[n]} in the calibration, {specs[n].kind} in the set")

    # --- which views ------------------------------------------------------------------------------
    all_stems = [v.stem for v in cs.views]
    if isinstance(views, str):
        if views == "all":
            stems = all_stems
        elif views == "unseen":
            used, says = _used_views(d, cs)
            if not says:
                notes.append(f"{source} does not list the images it was made from: every view is treated as unseen")
            stems = [s for s in all_stems if s not in used]
            if not stems:
                raise InputError(f"{cs.root}: the calibration used every view of this set; validate on another "
                                 f"capture, calibrate with --holdout K, or pass --all-views (in-sample: optimistic)")
        else:
            raise InputError(f"views must be 'unseen', 'all' or a list of stems, got {views!r}")
    else:
        unknown = [s for s in views if s not in all_stems]
        if unknown:
            raise InputError(f"{cs.root}: no view {', '.join(unknown)}")
        stems = list(views)
    used_any = set()
    if not (isinstance(views, str) and views == "unseen"):
        used_any = _used_views(d, cs)[0] & set(stems)

    streams = [specs[n].image_stream for n in names if specs[n].image_stream in cs.folders]
    if isinstance(detections, DetectionSet):
        ds = detections
    elif detections is not None:
        ds = DetectionSet.load(detections)
        if ds.board.spec != brd.spec:
            raise InputError(f"{detections}: detections are for board {ds.board.spec}, not {brd.spec}")
    else:
        ds = detect_set(cs, brd, cameras=streams, jobs=jobs)

    pts: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {n: {} for n in names}
    for n in names:
        s = specs[n].image_stream
        for stem in stems:
            det = ds.get(stem, s)
            if det is not None and det.found and det.n_points >= 6:
                pts[n][stem] = (np.asarray(det.ids, int), np.asarray(det.points_px, float).reshape(-1, 2))
    views_by_stem = {v.stem: v for v in cs.views}

    def depth_of(tof: str, stem: str):
        dstream = specs[tof].streams.get("depth")
        p = views_by_stem[stem].path(dstream) if dstream else None
        return None if p is None else read_depth(p, unit_mm=cs.config.depth_unit_mm)

    for tof in [n for n in names if cal.kinds[n] == "tof"]:
        dstream = specs[tof].streams.get("depth")
        if not dstream or dstream not in cs.folders:
            notes.append(f"camera {tof}: no depth maps in {cs.root}: depth not validated")
    res = _measure(cal, names, brd, pts, stems, depth_of, depth_kind or None, cs.config.depth_kind, seed, notes)
    res.calibration, res.capture_set, res.in_sample = source, str(cs.root), bool(used_any)
    return res


def validate_points(calib: dict[str, Any], board, points: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]], *,
                    depth_maps: dict[str, dict[str, np.ndarray]] | None = None, depth_kind: str = "z",
                    seed: int = 0) -> ValidationResult:
    """:func:`validate` on observations in memory (no capture set, no detector).

    calib : a results dict (any version). points : {view: {camera: (ids (N,) int indices
    into ``board.object_points()``, px (N, 2) detected px)}}; depth_maps : {view: {ToF
    camera: (h, w) depth, mm, NaN or 0 invalid}}; depth_kind : the maps' kind when the
    calibration does not say.
    """
    notes: list[str] = []
    cal = _calibration(calib, "calibration", notes)
    names = list(cal.cameras)
    stems = list(points)
    pts = {n: {v: (np.asarray(p[n][0], int), np.asarray(p[n][1], float).reshape(-1, 2))
               for v, p in points.items() if n in p and len(p[n][0]) >= 6} for n in names}
    dm = depth_maps or {}
    res = _measure(cal, names, board, pts, stems, lambda tof, stem: (dm.get(stem) or {}).get(tof), None,
                   depth_kind, seed, notes)
    res.calibration = "calibration"
    return res


def _measure(cal: _Cal, names: list[str], brd, pts, stems: list[str], depth_of, depth_kind: str | None,
             default_kind: str, seed: int, notes: list[str]) -> ValidationResult:
    """The transfer and depth measurements of :func:`validate` (see there)."""
    from ..solve.depth_samples import extract_depth_samples
    from ..solve.rig import rotated_ids

    obj_all = brd.object_points()

    # --- reprojection transfer --------------------------------------------------------------------
    rows: list[dict[str, Any]] = []
    errs: dict[tuple[str, str], list[np.ndarray]] = {}
    for src in names:
        for dst in names:
            if src == dst:
                continue
            R_ds, t_ds = cal.transform(dst, src)
            for stem in stems:
                if stem not in pts[src] or stem not in pts[dst]:
                    continue
                ids_s, px_s = pts[src][stem]
                ids_d, px_d = pts[dst][stem]
                best, best_turn = None, 0
                for turn in _turns(brd):
                    ids = rotated_ids(ids_d, brd.cols, brd.rows, turn) if turn else ids_d
                    e = transfer_errors(obj_all[ids_s], px_s, cal.cameras[src], obj_all[ids], px_d,
                                        cal.cameras[dst], R_ds, t_ds)
                    if e is not None and (best is None or np.sqrt(np.mean(e ** 2)) < np.sqrt(np.mean(best ** 2))):
                        best, best_turn = e, turn
                if best is None:
                    notes.append(f"view {stem}: {src} -> {dst}: no pose (PnP failed or board behind {dst})")
                    continue
                rows.append({"view": stem, "src": src, "dst": dst, **_err_row(best),
                             "relabelled": best_turn * 90})
                errs.setdefault((src, dst), []).append(best)
    transfer = []
    for (src, dst), es in errs.items():
        allr = np.concatenate(es)
        s = _err_row(allr)
        vr = [r for r in rows if r["src"] == src and r["dst"] == dst]
        worst = max(vr, key=lambda r: r["rms_px"])
        transfer.append({"src": src, "dst": dst, "n_views": len(es), "n_points": s["n_points"],
                         "rms_px": s["rms_px"], "median_px": s["median_px"],
                         "median_view_rms_px": float(np.median([r["rms_px"] for r in vr])),
                         "worst_view": worst["view"], "worst_rms_px": worst["rms_px"]})
    if not transfer:
        notes.append("no view has the board found by two cameras: no transfer errors")

    from ..depth_model import normalized_pixel

    # --- depth ------------------------------------------------------------------------------------
    depth_rows: list[dict[str, Any]] = []
    dres: dict[tuple[str, str], list[np.ndarray]] = {}
    rng = np.random.default_rng(seed)
    for tof in [n for n in names if cal.kinds[n] == "tof"]:
        model, params, kind_cal = cal.depth[tof]
        kind = depth_kind or kind_cal or default_kind
        cam_t = cal.cameras[tof]
        for stem in stems:
            dmap = None
            loaded = False
            for src in [n for n in names if n != tof] + [tof]:
                if stem not in pts[src]:
                    continue
                ids_s, px_s = pts[src][stem]
                pose = _pose(obj_all[ids_s], px_s, cal.cameras[src])
                if pose is None:
                    continue
                R_ts, t_ts = cal.transform(tof, src)
                R_tb, t_tb = R_ts @ pose[0], R_ts @ pose[1] + t_ts
                if not loaded:
                    dmap, loaded = depth_of(tof, stem), True
                    if dmap is not None and (dmap.shape[1], dmap.shape[0]) != tuple(cam_t.image_size):
                        notes.append(f"view {stem}: depth map is {dmap.shape[1]}x{dmap.shape[0]}, the {tof} camera "
                                     f"{cam_t.image_size[0]}x{cam_t.image_size[1]}: skipped")
                        dmap = None
                if dmap is None:
                    break
                s = extract_depth_samples(dmap, brd, cam_t, R_tb, t_tb, depth_kind=kind, view=stem,
                                          max_samples=VALIDATE_DEPTH_SAMPLES, rng=rng)
                if s.n == 0:
                    continue
                pred = plane_depth_along_rays(s.pixels_px, cam_t, R_tb, t_tb, depth_kind=kind)
                r = model.apply(params, s.measured_mm, pix_n=normalized_pixel(s.pixels_px, cam_t.image_size)) - pred
                depth_rows.append({"view": stem, "src": src, "tof": tof, **_depth_row(r),
                                   "distance_mm": float(np.median(pred))})
                dres.setdefault((src, tof), []).append(r)
    depth = []
    for (src, tof), rs in dres.items():
        depth.append({"src": src, "tof": tof, "own_pose": src == tof, "n_views": len(rs),
                      **_depth_row(np.concatenate(rs))})
    return ValidationResult(calibration="", capture_set="", views=list(stems), in_sample=False, transfer=transfer,
                            transfer_views=rows, depth=depth, depth_views=depth_rows, notes=notes)


def holdout_views(stems: Sequence[str], k: int) -> list[str]:
    """``k`` views spread evenly over ``stems`` (deterministic: the same set gives the same views)."""
    n = len(stems)
    if not 0 < k < n:
        raise InputError(f"--holdout {k}: needs 0 < K < the {n} views")
    idx = np.unique(np.round((np.arange(k) + 0.5) * n / k - 0.5).astype(int))
    return [stems[i] for i in idx]


def folds(stems: Sequence[str], k: int) -> list[list[str]]:
    """``k`` folds of ``stems``, each view in exactly one (every k-th view: interleaved, so each
    fold spans the whole capture)."""
    n = len(stems)
    if not 2 <= k <= n:
        raise InputError(f"--folds {k}: needs 2 <= K <= the {n} views")
    return [list(stems[i::k]) for i in range(k)]


def merge(results: Sequence[ValidationResult], *, calibration: str = "cross-validation") -> ValidationResult:
    """One ValidationResult of several (the folds of a cross-validation): rows concatenated,
    summaries recomputed from the per-view rows (rms pooled by points; medians of view values)."""
    if not results:
        raise InputError("nothing to merge")
    rows = [r for v in results for r in v.transfer_views]
    drows = [r for v in results for r in v.depth_views]
    transfer = []
    for key in dict.fromkeys((r["src"], r["dst"]) for r in rows):
        vr = [r for r in rows if (r["src"], r["dst"]) == key]
        n = sum(r["n_points"] for r in vr)
        worst = max(vr, key=lambda r: r["rms_px"])
        transfer.append({"src": key[0], "dst": key[1], "n_views": len(vr), "n_points": n,
                         "rms_px": float(np.sqrt(sum(r["rms_px"] ** 2 * r["n_points"] for r in vr) / n)),
                         "median_px": float(np.median([r["median_px"] for r in vr])),
                         "median_view_rms_px": float(np.median([r["rms_px"] for r in vr])),
                         "worst_view": worst["view"], "worst_rms_px": worst["rms_px"]})
    depth = []
    for key in dict.fromkeys((r["src"], r["tof"]) for r in drows):
        vr = [r for r in drows if (r["src"], r["tof"]) == key]
        n = sum(r["n_samples"] for r in vr)
        depth.append({"src": key[0], "tof": key[1], "own_pose": key[0] == key[1], "n_views": len(vr),
                      "n_samples": n, "median_abs_mm": float(np.median([r["median_abs_mm"] for r in vr])),
                      "bias_mm": float(np.median([r["bias_mm"] for r in vr])),
                      "rms_mm": float(np.sqrt(sum(r["rms_mm"] ** 2 * r["n_samples"] for r in vr) / n))})
    return ValidationResult(calibration=calibration, capture_set=results[0].capture_set,
                            views=[s for v in results for s in v.views], in_sample=any(v.in_sample for v in results),
                            transfer=transfer, transfer_views=rows, depth=depth, depth_views=drows,
                            notes=[n for v in results for n in v.notes])
