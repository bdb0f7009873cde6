"""Capture-check of a whole set: parallel rows, the set summary, text and JSON, --watch."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..board import Board
from ..camera import CameraModel
from ..capture import CameraSpec, CaptureSet, file_signature, load_capture_set
from ..errors import InputError
from .setlevel import detection_stream, summarize
from .thresholds import CheckThresholds
from .view import ISSUE_TEXT, ViewCheck, check_view, split_code

SCHEMA = "tofcal.capture_check"
SCHEMA_VERSION = 1


@dataclass
class CheckReport:
    """The capture-check of a set: rows (one per view), the set summary and the verdict.

    cameras : the stream keys; rig : the named cameras of a rig (rig.toml [cameras.*]),
    None for the default layout; priors : where each camera's rough intrinsics came from
    (by detection stream ``rgb`` / ``ir`` for the default layout, by camera name on a rig).
    """

    root: Path
    board: Board
    cameras: tuple[str, ...]
    rows: list[ViewCheck]
    summary: dict[str, Any]
    thresholds: CheckThresholds
    priors: dict[str, str] = field(default_factory=dict)
    rig: list[CameraSpec] | None = None

    @property
    def verdict(self) -> str:
        return self.summary["verdict"]

    def to_dict(self) -> dict[str, Any]:
        from ..formats.results import strict_jsonable

        d = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "set": str(self.root),
             "board": self.board.to_dict(), "cameras": list(self.cameras)}
        if self.rig is not None:
            d["rig"] = [{"name": c.name, "kind": c.kind, "streams": dict(c.streams),
                         "lens_model": c.lens_model or "opencv5"} for c in self.rig]
        d.update({"verdict": self.verdict, "priors": self.priors,
                  "thresholds": self.thresholds.to_dict(), "summary": strict_jsonable(self.summary),
                  "views": [r.to_dict() for r in self.rows]})
        return d


# ---------------------------------------------------------------------------------------
# priors
# ---------------------------------------------------------------------------------------
def load_prior(spec: str | os.PathLike | dict[str, Any], *, camera: str, root: Path | None = None) -> CameraModel:
    """Rough intrinsics from a file or a rig.toml ``[priors.<camera>]`` table: the one prior
    loader, tofcal.priors.prior_camera."""
    from ..priors import prior_camera

    return prior_camera(spec, camera=camera, root=root)


GUESSED = "guessed: f = width / (2 tan 35 deg), centre principal point"
GUESSED_FISHEYE = "guessed: equidistant fisheye, f = width / (2 x 60 deg in radians), centre principal point"


def resolve_priors(cs: CaptureSet, *, rgb_prior: str | None = None, tof_prior: str | None = None
                   ) -> tuple[dict[str, CameraModel | None], dict[str, str]]:
    """Priors by detection stream ("rgb", "ir"; a named colour camera's name) and a note of
    where each came from (by stream for the default layout, by camera name on a rig).

    On a rig of named cameras every camera takes rig.toml [priors.<name>]; ``rgb_prior``
    is the reference (first colour) camera's and ``tof_prior`` the first ToF camera's (the
    file's camera of that name, or its only camera), before rig.toml."""
    if cs.named:
        return _rig_priors(cs, rgb_prior=rgb_prior, tof_prior=tof_prior)
    out: dict[str, CameraModel | None] = {"rgb": None, "ir": None}
    notes: dict[str, str] = {}
    toml = cs.config.priors or {}
    for cam, key, opt in (("rgb", "rgb", rgb_prior), ("ir", "tof", tof_prior)):
        if opt:
            out[cam] = load_prior(opt, camera=key)
            notes[cam] = str(opt)
        else:
            t = toml.get(key) or (toml.get("ir") if key == "tof" else None)
            if isinstance(t, dict) and t:
                out[cam] = load_prior(t, camera=key, root=cs.root)
                notes[cam] = f"rig.toml [priors.{key}]"
            else:
                notes[cam] = GUESSED
    return out, notes


def _rig_priors(cs: CaptureSet, *, rgb_prior: str | None, tof_prior: str | None
                ) -> tuple[dict[str, CameraModel | None], dict[str, str]]:
    toml = cs.config.priors or {}
    first = {k: next((c for c in cs.rig if c.kind == k), None) for k in ("color", "tof")}
    out: dict[str, CameraModel | None] = {}
    notes: dict[str, str] = {}
    for c in cs.rig:
        s = detection_stream(c)
        opt = rgb_prior if c is first["color"] else tof_prior if c is first["tof"] else None
        t = toml.get(c.name)
        if opt:
            out[s], notes[c.name] = load_prior(opt, camera=c.name), str(opt)
        elif isinstance(t, dict) and t:
            out[s], notes[c.name] = load_prior(t, camera=c.name, root=cs.root), f"rig.toml [priors.{c.name}]"
        else:
            out[s], notes[c.name] = None, GUESSED_FISHEYE if c.lens_model == "fisheye" else GUESSED
    return out, notes


# ---------------------------------------------------------------------------------------
# running the rows
# ---------------------------------------------------------------------------------------
PARALLEL_MIN_VIEWS = 8  # below this, worker start-up costs more than the rows (about 0.2 s each)


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)


def _row_job(args: tuple) -> ViewCheck:
    """check_view, with an unexpected failure on odd file content turned into the row's reason."""
    view, board, kw = args
    try:
        return check_view(view, board, **kw)
    except Exception as e:  # a bad file must be a row, never the end of the whole check
        row = ViewCheck(view=view.stem, files={c: (str(view.path(c)) if view.path(c) else None)
                                                for c in kw["cameras"]})
        row.found = {c: False for c in kw["cameras"]}
        row.sizes = {c: None for c in kw["cameras"]}
        row.figures = {"pose": {}, "ros": {}}
        row.add("check_error", f"could not be checked ({type(e).__name__}: {e})")
        return row


def detections_for(cs: CaptureSet, board: Board, views: list, *, cache: str | os.PathLike | None,
                   jobs: int, show_progress: bool = True):
    """The detection stage's DetectionSet for ``views`` (unchanged images come from the cache).

    With ``cache`` (a detections.json shared with ``tofcal detect`` / ``calibrate``), the
    file is updated in place: the new detections replace or join the ones it held for the
    views still in the set.
    """
    from ..detect.stage import DetectionSet, detect_set, merge_previous

    sub = CaptureSet(root=cs.root, views=views, config=cs.config, problems=[], folders=cs.folders,
                     rig=cs.rig, stream_types=cs.stream_types)
    ds = detect_set(sub, board, cache=cache, jobs=jobs, progress=show_progress)
    if cache is None:
        return ds
    path = Path(cache)
    try:
        old = DetectionSet.load(path) if path.is_file() else None
    except InputError:
        old = None
    DetectionSet(board=board, detections=merge_previous(ds, old, cs), root=str(cs.root),
                 options=ds.options).save(path, force=True)
    return ds


def check_rows(cs: CaptureSet, board: Board, views: list, *, thresholds: CheckThresholds,
               priors: dict[str, CameraModel | None], detection_set: Any = None, jobs: int = 1,
               advance: Callable[[], None] | None = None) -> list[ViewCheck]:
    """check_view over ``views`` (in parallel with jobs > 1), in the order given."""
    cams = tuple(cs.cameras)
    items = []
    for v in views:
        dets = {}
        if detection_set is not None:
            for c in cams:
                d = detection_set.get(v.stem, c)
                if d is not None:
                    dets[c] = d
        kw = dict(cameras=cams, thresholds=thresholds, detections=dets, priors=priors,
                  depth_unit_mm=cs.config.depth_unit_mm, depth_kind=cs.config.depth_kind,
                  rig=list(cs.rig) if cs.named else None)
        items.append((v, board, kw))
    rows: list[ViewCheck] = []
    if jobs <= 1 or len(items) < PARALLEL_MIN_VIEWS:
        for it in items:
            rows.append(_row_job(it))
            if advance:
                advance()
        return rows
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")  # as the detection stage: no fork of a threaded parent
    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=ctx,
                             initializer=_worker_init) as ex:
        for r in ex.map(_row_job, items, chunksize=1):
            rows.append(r)
            if advance:
                advance()
    return rows


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_check(root: str | os.PathLike | CaptureSet, board: Board, *,
              thresholds: CheckThresholds | None = None, rgb_prior: str | None = None,
              tof_prior: str | None = None, detections_cache: str | os.PathLike | None = None,
              jobs: int | None = None, progress: Callable[[int], Any] | None = None,
              row_cache: dict[str, tuple[tuple, ViewCheck]] | None = None,
              detection_set: Any = None, show_progress: bool = True) -> CheckReport:
    """Check a capture set. InputError for a missing folder / not a capture set.

    detections_cache : the detection stage's JSON cache (shared with calibrate);
    detection_set : detections already made (anything with ``.get(view, camera)``, e.g. a
    DetectionSet), used instead of detecting again. row_cache : {stem: (file signature,
    row)} reused for unchanged views and updated (what --watch keeps between polls).
    progress(n) : a context manager giving an ``advance()`` callable (a progress bar).
    """
    from .thresholds import resolve_thresholds

    cs = root if isinstance(root, CaptureSet) else load_capture_set(root)
    th = thresholds or resolve_thresholds(rig_check=cs.config.raw.get("check"))
    jobs = default_jobs() if jobs is None else max(1, int(jobs))
    priors, notes = resolve_priors(cs, rgb_prior=rgb_prior, tof_prior=tof_prior)
    cams = tuple(cs.cameras)
    cache = row_cache if row_cache is not None else {}
    sigs = {v.stem: file_signature(v, cams) for v in cs.views}
    todo = [v for v in cs.views if v.stem not in cache or cache[v.stem][0] != sigs[v.stem]]
    if todo:
        dset = detection_set if detection_set is not None else detections_for(
            cs, board, todo, cache=detections_cache, jobs=jobs, show_progress=show_progress)
        if progress is None:
            new = check_rows(cs, board, todo, thresholds=th, priors=priors, detection_set=dset, jobs=jobs)
        else:
            with progress(len(todo)) as advance:
                new = check_rows(cs, board, todo, thresholds=th, priors=priors, detection_set=dset,
                                 jobs=jobs, advance=advance)
        for v, r in zip(todo, new):
            cache[v.stem] = (sigs[v.stem], r)
    for stem in [s for s in cache if s not in sigs]:
        del cache[stem]
    rows = [cache[v.stem][1] for v in cs.views]
    problems = [p for p in cs.problems if "unpaired stem" not in p]  # unpaired: on the rows
    rig = list(cs.rig) if cs.named else None
    summary = summarize(rows, cameras=cams, board_kind=board.kind, thresholds=th, problems=problems, rig=rig)
    if not cs.views:
        summary["advice"].insert(0, {"level": "FAIL", "code": "empty", "views": [],
                                     "message": f"{cs.root}: no image files in the capture set"})
        summary["verdict"] = "FAIL"
    return CheckReport(root=cs.root, board=board, cameras=cams, rows=rows, summary=summary,
                       thresholds=th, priors=notes, rig=rig)


def watch(root: str | os.PathLike, board: Board, *, on_report: Callable[[CheckReport], None],
          interval_s: float = 1.0, iterations: int | None = None, sleep=time.sleep,
          **kw: Any) -> CheckReport | None:
    """Re-check as files arrive: poll every ``interval_s``, re-check only new or changed
    files, call ``on_report`` whenever something changed. Stops after ``iterations`` polls
    (None: until KeyboardInterrupt, which ends the loop quietly). Returns the last report."""
    cache: dict[str, tuple[tuple, ViewCheck]] = {}
    last: CheckReport | None = None
    last_key = None
    i = 0
    try:
        while iterations is None or i < iterations:
            cs = load_capture_set(root)
            key = tuple(sorted((v.stem, file_signature(v, tuple(cs.cameras))) for v in cs.views))
            if key != last_key:
                last = run_check(cs, board, row_cache=cache, **kw)
                last_key = key
                on_report(last)
            i += 1
            if iterations is None or i < iterations:
                sleep(interval_s)
    except KeyboardInterrupt:
        pass
    return last


# ---------------------------------------------------------------------------------------
# text output
# ---------------------------------------------------------------------------------------
def _f(x: Any, fmt: str, scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return format(x * scale, fmt)


def _found(row: ViewCheck, cam: str) -> str:
    if cam not in row.found:
        return ""
    v = row.found[cam]
    if v is None:
        return "-" if row.files.get(cam) is None else ""
    if row.files.get(cam) and row.sizes.get(cam) is None:
        return "ERR"
    return "yes" if v else "NO"


SHORT = {"missing_file": "unpaired", "unreadable": "unreadable", "size_mismatch": "size",
         "ir_dark": "ir-dark", "ir_low_range": "ir-range", "ir_saturated": "ir-sat",
         "ir_nosignal": "ir-nosig", "rgb_blurry": "rgb-blur", "ir_blurry": "ir-blur",
         "rgb_clipped": "rgb-clip", "depth_invalid": "depth-invalid", "depth_not_flat": "depth-bent",
         "duplicate": "dup", "check_error": "error", "ir_saturated_image": "ir-sat",
         "ir_no_image": "ir-nosig", "holes_disagree": "ir!=depth"}


def _short(code: str) -> str:
    """The note of an issue code on its row (``left-blur`` for a named camera's ``left_blurry``)."""
    if code in SHORT:
        return SHORT[code]
    sp = split_code(code)
    if sp is None or sp[1] not in SHORT:
        return code
    stream, generic = sp
    kind = "ir" if generic == "holes_disagree" else generic.partition("_")[0]
    return stream + SHORT[generic][len(kind):]


def _notes(row: ViewCheck) -> str:
    """The notes cell: the row's issues as short codes (not-found and INFO issues are in the
    found columns already)."""
    notes = []
    for i in row.issues:
        c = i["code"]
        if c.endswith("_not_found") or i.get("level") == "INFO":
            continue
        notes.append(_short(c) + (f"({i['message'].rsplit(' ', 1)[-1]})" if c == "duplicate" else ""))
    return ",".join(dict.fromkeys(notes)) or "ok"


def _table(table: list[list[str]], *, left: tuple[int, ...] = ()) -> list[str]:
    """Columns padded to their widest cell: the first, the last and ``left`` left-aligned,
    the rest right-aligned."""
    n = len(table[0])
    widths = [max(len(row[k]) for row in table) for k in range(n)]
    lcols = {0, n - 1, *left}
    out = []
    for row in table:
        cells = [row[k].ljust(widths[k]) if k in lcols else row[k].rjust(widths[k]) for k in range(n)]
        out.append("  ".join(cells).rstrip())
    return out


def format_rows(report: CheckReport) -> list[str]:
    """The per-view table (one line per view, under a header line)."""
    if report.rig is not None:
        return format_rows_rig(report)
    cams = report.cameras
    hole = report.board.kind == "holes"
    head = ["view"] + (["rgb"] if "rgb" in cams else []) + (["ir"] if "ir" in cams else []) \
        + (["holes-d"] if hole and "depth" in cams else [])
    if "ir" in cams:
        head += ["ir-rng%", "con-raw", "con-enh", "sat%", "nosig%", "sh-ir"]
    if "rgb" in cams:
        head += ["sh-rgb", "clip0%", "clip255%"]
    if "depth" in cams:
        head += ["d-valid%", "plane-mm", "inl%"]
    head += ["dist-mm", "tilt-x", "tilt-y", "notes"]
    table = [head]
    for r in report.rows:
        F = r.figures
        line = [r.view] + [_found(r, c) for c in ("rgb", "ir") if c in cams]
        if hole and "depth" in cams:
            line.append(_found(r, "depth"))
        if "ir" in cams:
            f = F.get("ir", {})
            line += [_f(f.get("range_used"), ".2f", 100), _f(f.get("contrast_raw"), ".4f"),
                     _f(f.get("contrast_enhanced"), ".2f"), _f(f.get("saturated_board"), ".1f", 100),
                     _f(f.get("nosignal_board"), ".1f", 100), _f(f.get("sharpness_px"), ".2f")]
        if "rgb" in cams:
            f = F.get("rgb", {})
            line += [_f(f.get("sharpness_px"), ".2f"), _f(f.get("clipped_low_board"), ".1f", 100),
                     _f(f.get("clipped_high_board"), ".1f", 100)]
        if "depth" in cams:
            f = F.get("depth", {})
            line += [_f(f.get("valid_fraction"), ".0f", 100), _f(f.get("plane_rms_mm"), ".1f"),
                     _f(f.get("inlier_fraction"), ".0f", 100)]
        pose = F.get("pose", {}).get("rgb") or F.get("pose", {}).get("ir")
        line += [_f(pose and pose["distance_mm"], ".0f"), _f(pose and pose["tilt_x_deg"], "+.0f"),
                 _f(pose and pose["tilt_y_deg"], "+.0f")]
        line.append(_notes(r))
        table.append(line)
    return _table(table)


IR_COLUMNS = ("ir-rng%", "con-raw", "con-enh", "sat%", "nosig%", "sh-ir")
DEPTH_COLUMNS = ("d-valid%", "plane-mm", "inl%")


def format_rows_rig(report: CheckReport) -> list[str]:
    """The per-view table of a rig of named cameras: board found per colour camera (its
    name) and per ToF camera (its IR stream), the ToF columns, each colour camera's
    sharpness and clipping, and the pose of the first camera (rig order) that has one."""
    cams = set(report.cameras)
    hole = report.board.kind == "holes"
    colour = [c for c in report.rig if c.kind == "color" and c.streams["image"] in cams]
    tofs = [c for c in report.rig if c.kind == "tof"]

    def sfx(c: CameraSpec) -> str:  # the single ToF camera's columns keep their names
        return "" if c.streams["ir"] == "ir" else f"-{c.name}"

    head = ["view"] + [c.name for c in colour] + [c.streams["ir"] for c in tofs if c.streams["ir"] in cams]
    head += [f"holes-d{sfx(c)}" for c in tofs if hole and c.streams["depth"] in cams]
    for c in tofs:
        if c.streams["ir"] in cams:
            head += [h + sfx(c) for h in IR_COLUMNS]
    for c in colour:
        head += [f"sh-{c.name}", f"clip0%-{c.name}", f"clip255%-{c.name}"]
    for c in tofs:
        if c.streams["depth"] in cams:
            head += [h + sfx(c) for h in DEPTH_COLUMNS]
    head += ["pose", "dist-mm", "tilt-x", "tilt-y", "notes"]
    table = [head]
    for r in report.rows:
        F = r.figures
        line = [r.view] + [_found(r, c.streams["image"]) for c in colour]
        line += [_found(r, c.streams["ir"]) for c in tofs if c.streams["ir"] in cams]
        line += [_found(r, c.streams["depth"]) for c in tofs if hole and c.streams["depth"] in cams]
        for c in tofs:
            if c.streams["ir"] in cams:
                f = F.get(c.streams["ir"], {})
                line += [_f(f.get("range_used"), ".2f", 100), _f(f.get("contrast_raw"), ".4f"),
                         _f(f.get("contrast_enhanced"), ".2f"), _f(f.get("saturated_board"), ".1f", 100),
                         _f(f.get("nosignal_board"), ".1f", 100), _f(f.get("sharpness_px"), ".2f")]
        for c in colour:
            f = F.get(c.streams["image"], {})
            line += [_f(f.get("sharpness_px"), ".2f"), _f(f.get("clipped_low_board"), ".1f", 100),
                     _f(f.get("clipped_high_board"), ".1f", 100)]
        for c in tofs:
            if c.streams["depth"] in cams:
                f = F.get(c.streams["depth"], {})
                line += [_f(f.get("valid_fraction"), ".0f", 100), _f(f.get("plane_rms_mm"), ".1f"),
                         _f(f.get("inlier_fraction"), ".0f", 100)]
        by = next(((c.name, F["pose"][detection_stream(c)]) for c in report.rig
                   if F.get("pose", {}).get(detection_stream(c))), ("-", None))
        pose = by[1]
        line += [by[0], _f(pose and pose["distance_mm"], ".0f"), _f(pose and pose["tilt_x_deg"], "+.0f"),
                 _f(pose and pose["tilt_y_deg"], "+.0f"), _notes(r)]
        table.append(line)
    return _table(table)


def _coverage_lines(label: str, cov: dict[str, Any], ros: dict[str, Any] | None) -> list[str]:
    q = ", ".join(f"{k} {100 * v:.0f}%" for k, v in cov["quadrants"].items())
    L = [f"{label} coverage {100 * cov['fraction']:.0f}% of {len(cov['grid'][0])}x{len(cov['grid'])} cells ({q}):"]
    L += ["  " + h for h in cov["heatmap"]]
    if ros:
        L.append("  ROS  " + "  ".join(
            f"{k} {_f(v['min'], '.2f')}..{_f(v['max'], '.2f')} ({100 * v['progress']:.0f}%)" for k, v in ros.items()))
    return L


def _tilt_text(t: dict[str, Any]) -> str:
    return (f"max {t['max_deg']:.0f} deg, about x {t['x_min_deg']:+.0f}..{t['x_max_deg']:+.0f}, "
            f"about y {t['y_min_deg']:+.0f}..{t['y_max_deg']:+.0f}")


def _views_list(views: list[str], limit: int = 6) -> str:
    return ", ".join(views[:limit]) + (f" (+{len(views) - limit})" if len(views) > limit else "")


def format_rig_summary(report: CheckReport) -> list[str]:
    """The set figures of a rig of named cameras: one line per camera, the views each pair
    shares, each camera's coverage, ROS ranges and tilt."""
    S = report.summary
    per = S.get("cameras", {})
    dups = ", ".join(f"{a}~{b}" for a, b in S.get("duplicates", {}).items())
    L = [f"views {S['n_views']}, usable {S.get('n_usable', 0)} (in at least one camera), distinct "
         f"{S.get('n_distinct', 0)}" + (f", near-duplicates: {dups}" if dups else "")]
    table = [["camera", "kind", "lens", "files", "found", "usable", "distinct", "no board in"]]
    for name, p in per.items():
        missed = _views_list(p["not_found_views"]) or "-"
        if p["missing_views"]:
            missed += f"; no file: {_views_list(p['missing_views'])}"
        table.append([name, p["kind"], p["lens_model"], str(p["n_files"]), str(p["n_found"]), str(p["n_usable"]),
                      str(p["n_distinct"]), missed])
    L += _table(table, left=(1, 2))
    shared = S.get("shared", {})
    if len(shared) > 1:
        L.append("views shared (usable in both cameras):")
        names = list(shared)
        L += ["  " + x for x in _table([[""] + names + [""]] + [[a] + [str(shared[a][b]) for b in names] + [""]
                                                                for a in names])]
    for name, p in per.items():
        if p.get("coverage"):
            L += _coverage_lines(name, p["coverage"], p.get("ros"))
        if p.get("tilt"):
            L.append(f"  tilt {_tilt_text(p['tilt'])}")
    return L


def format_report(report: CheckReport) -> str:
    """The whole capture-check as text: the table, the set figures, advice and verdict."""
    S = report.summary
    if report.rig is not None:
        names = [c.name + (f" ({c.lens_model})" if c.lens_model == "fisheye" else "") for c in report.rig]
        L = [f"capture-check {report.root}  board {report.board.spec}  cameras {', '.join(names)}", ""]
        L += format_rows(report) + [""] + format_rig_summary(report)
        return "\n".join(L + _distance_and_verdict(report))
    L = [f"capture-check {report.root}  board {report.board.spec}  cameras {', '.join(report.cameras)}", ""]
    L += format_rows(report)
    L.append("")
    pair = S.get("n_distinct", 0)
    L.append(f"views {S['n_views']}, usable {S.get('n_usable', 0)}, distinct {pair}"
             + (f", near-duplicates: {', '.join(f'{a}~{b}' for a, b in S['duplicates'].items())}"
                if S.get("duplicates") else ""))
    for cam, cov in S.get("coverage", {}).items():
        L += _coverage_lines("RGB" if cam == "rgb" else "ToF", cov, S.get("ros", {}).get(cam))
    t = S.get("tilt")
    if t:
        L.append(f"tilt ({'RGB' if t['camera'] == 'rgb' else 'ToF'}): {_tilt_text(t)}")
    return "\n".join(L + _distance_and_verdict(report))


def _distance_and_verdict(report: CheckReport) -> list[str]:
    """The distance line, the advice and the verdict (the end of every report)."""
    S = report.summary
    L = []
    d = S.get("distance")
    if d:
        how = "measured depth" if d["source"] == "depth" else \
            f"PnP, {d['intrinsics']} intrinsics" + (" (scales with the guessed focal length)" if d["intrinsics"] == "guessed" else "")
        L.append(f"distance: {d['min_mm']:.0f}..{d['max_mm']:.0f} mm (x{d['ratio']:.2f}; {how})")
    L.append("")
    for a in S["advice"]:
        L.append(f"{a['level']}: {a['message']}")
    L.append(f"verdict: {report.verdict}")
    return L


__all__ = ["CheckReport", "run_check", "watch", "format_report", "format_rows", "format_rows_rig",
           "format_rig_summary", "load_prior", "resolve_priors", "check_rows", "ISSUE_TEXT"]
