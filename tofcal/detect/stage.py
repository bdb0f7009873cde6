"""The detection stage: every view of a capture set, in parallel, cached on disk.

:func:`detect_set` runs the board detector on each (view, camera) image -- RGB and IR for a
checkerboard, a ChArUco board or an AprilGrid; RGB, IR and depth for a hole board -- over a process pool, and returns a
:class:`DetectionSet`. With ``cache=path`` the previous ``detections.json`` is read first:
a detection whose image file still has the same sha256 (and was made with the same board
and options) is reused, a changed or new image is detected again.

Bad input never stops the stage: an empty, truncated or wrong-dtype file, an all-zero or
saturated IR image, or a board that is not in view gives an undetected Detection whose
``error`` is one line naming the file; the other views continue.

File layout (``detections.json``)::

    {"schema": "tofcal.detections", "schema_version": 1, "board": Board.to_dict(),
     "root": capture-set folder, "options": {...}, "provenance": {...},
     "detections": [Detection.to_dict(), ...]}
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from . import Detection
from ..board import Board
from ..errors import InputError

SCHEMA = "tofcal.detections"
SCHEMA_VERSION = 1
CAMERAS = ("rgb", "ir", "depth")


@dataclass
class DetectionSet:
    """All detections of one capture set (one per view and camera that has a file)."""

    board: Board
    detections: list[Detection] = field(default_factory=list)
    root: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    reused: int = 0  # how many came from the cache in the run that made this set

    def get(self, view: str, camera: str) -> Detection | None:
        for d in self.detections:
            if d.view == view and d.camera == camera:
                return d
        return None

    def found(self, camera: str) -> list[Detection]:
        """The detections of ``camera`` with the board found, in view order."""
        return [d for d in self.detections if d.camera == camera and d.found]

    def of(self, camera: str) -> list[Detection]:
        return [d for d in self.detections if d.camera == camera]

    @property
    def views(self) -> list[str]:
        seen: dict[str, None] = {}
        for d in self.detections:
            seen.setdefault(d.view, None)
        return list(seen)

    @property
    def cameras(self) -> list[str]:
        """Stream keys with detections (``rgb``, ``ir``, ``depth`` first, then named ones)."""
        seen = dict.fromkeys(d.camera for d in self.detections)
        return [c for c in CAMERAS if c in seen] + [c for c in seen if c not in CAMERAS]

    def to_dict(self, *, provenance: dict[str, Any] | None = None) -> dict[str, Any]:
        d = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "board": self.board.to_dict(),
             "root": self.root, "options": self.options,
             "detections": [x.to_dict() for x in self.detections]}
        if provenance is not None:
            d["provenance"] = provenance
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = "detections") -> "DetectionSet":
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise InputError(f"{source}: not a tofcal detections file (schema is "
                             f"{d.get('schema') if isinstance(d, dict) else None!r}, expected {SCHEMA!r})")
        if d.get("schema_version") != SCHEMA_VERSION:
            raise InputError(f"{source}: detections schema version {d.get('schema_version')!r} "
                             f"is not supported (expected {SCHEMA_VERSION})")
        try:
            dets = [Detection.from_dict(x) for x in d.get("detections", [])]
            board = Board.from_dict(d["board"])
            options = dict(d.get("options", {}))
        except InputError as e:
            raise InputError(f"{source}: field 'board': {e}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as e:
            raise InputError(f"{source}: malformed detections file ({type(e).__name__}: {e})") from None
        _check_detections(dets, board, source)
        return cls(board=board, detections=dets, root=str(d.get("root", "")), options=options)

    def save(self, path: str | os.PathLike, *, force: bool = True, argv: list[str] | None = None) -> Path:
        from ..formats.results import provenance, write_json_atomic

        prov = provenance(board=self.board, options=self.options, argv=argv)
        return write_json_atomic(path, self.to_dict(provenance=prov), force=force)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DetectionSet":
        from ..formats.results import read_json

        return cls.from_dict(read_json(path), source=str(path))


def _check_detections(dets: list[Detection], board: Board, source: str) -> None:
    """InputError naming ``source`` unless every detection is usable by a solve: text
    fields, finite points, one id per point, ids of ``board``'s points (no repeats)."""
    n_board = board.n_points
    for i, x in enumerate(dets):
        what = f"{source}: detection {i} (view {x.view!r}, camera {x.camera!r})"
        if not all(isinstance(v, str) for v in (x.view, x.camera, x.method, x.error, x.image_path,
                                                 x.image_sha256)):
            raise InputError(f"{what}: view, camera, method, error, image_path and image_sha256 must be text")
        if not isinstance(x.quality, dict) or not all(isinstance(f, str) for f in x.flags):
            raise InputError(f"{what}: quality must be an object and flags a list of text")
        if len(x.ids) != len(x.points_px):
            raise InputError(f"{what}: {len(x.ids)} ids for {len(x.points_px)} points")
        if not np.all(np.isfinite(x.points_px)):
            raise InputError(f"{what}: points must be finite numbers (NaN or inf found)")
        if len(x.ids) and (x.ids.min() < 0 or x.ids.max() >= n_board or len(set(x.ids.tolist())) != len(x.ids)):
            raise InputError(f"{what}: ids must be distinct point indices of board {board.spec} (0..{n_board - 1})")
        if min(x.image_size) < 0:
            raise InputError(f"{what}: image_size must be positive, got {x.image_size}")


def merge_previous(new: DetectionSet, previous: DetectionSet | None, capture_set) -> list[Detection]:
    """The one detection-cache policy: the detections of a run (``new``) plus those of the
    cache file it replaces (``previous``) that this run did not make (another camera, a view
    detected before) for views still in ``capture_set``, when both were made with the same
    board and options; in view order, then stream order. Returns the Detections; the
    caller saves them."""
    merged = list(new.detections)
    if previous is not None and previous.board.spec == new.board.spec and previous.options == new.options:
        have = {(d.view, d.camera) for d in merged}
        stems = {v.stem for v in capture_set.views}
        merged += [d for d in previous.detections if (d.view, d.camera) not in have and d.view in stems]
    order = {v.stem: i for i, v in enumerate(capture_set.views)}
    streams = list(getattr(capture_set, "folders", {}) or CAMERAS)
    return sorted(merged, key=lambda d: (order.get(d.view, len(order)),
                                         streams.index(d.camera) if d.camera in streams else len(streams)))


# --- one task ------------------------------------------------------------------------------

def _holes_detector(camera: str):
    try:
        from . import holes
    except ImportError as e:
        raise InputError(f"hole-board detection is not available ({e})") from None
    name = {"rgb": "detect_holes_rgb", "ir": "detect_holes_ir", "depth": "detect_holes_depth"}[camera]
    fn = getattr(holes, name, None)
    if fn is None:
        raise InputError(f"hole-board detection is not available (tofcal.detect.holes has no {name})")
    return fn


def detect_array(data: np.ndarray, camera: str, board: Board, *, view: str = "",
                 options: dict[str, Any] | None = None, amplitude: np.ndarray | None = None,
                 image_path: str = "") -> Detection:
    """The board in one decoded image: the checkerboard, coded-board (charuco, aprilgrid:
    tofcal.detect.charuco) or hole-board detector the board kind and camera call for (what the stage runs per file; capture-check reuses it).

    data : an image (rgb / ir) or a depth map in mm (depth, hole boards only).
    options : the stage options (upsample, fast_large, refine; see :func:`detect_set`).
    amplitude : for depth holes, the IR amplitude of the same view (same shape) or None.
    Raises InputError for a camera the board cannot be seen in (a checkerboard in depth).
    """
    options = options or {}
    if board.coded:
        if camera == "depth":
            raise InputError(f"{image_path or 'depth'}: a {board.kind} board cannot be detected in depth")
        from .charuco import detect_coded

        return detect_coded(data, board, camera=camera, view=view, upsample=options.get("upsample"),
                            fast_large=options.get("fast_large"), refine=options.get("refine", "saddle"),
                            image_path=image_path)
    if board.kind == "checkerboard":
        if camera == "depth":
            raise InputError(f"{image_path or 'depth'}: a checkerboard cannot be detected in depth")
        from .checkerboard import detect_checkerboard

        return detect_checkerboard(
            data, board, camera=camera, view=view, upsample=options.get("upsample"),
            fast_large=options.get("fast_large"), refine=options.get("refine", "saddle"),
            image_path=image_path)
    if camera == "depth":
        return _holes_detector("depth")(data, board, view=view, amplitude=amplitude)
    return _holes_detector(camera)(data, board, view=view)


def detect_one(path: str, camera: str, view: str, board_spec: str, options: dict[str, Any],
               amplitude_path: str | None = None, kind: str | None = None) -> dict[str, Any]:
    """Detect the board in one file; returns Detection.to_dict(). Never raises: any failure
    becomes an undetected Detection whose error names the file (a process-pool task).

    camera : the stream key the detection is filed under; kind : what the file holds,
        ``rgb``, ``ir`` or ``depth`` (default: ``camera``; a named colour camera's stream
        is kind ``rgb``).
    amplitude_path : for depth holes, the IR amplitude of the same view; with it mixed
        pixels at hole edges are weighted linearly (docs/holeboard.md).
    """
    stream, camera = camera, kind or camera
    _crash_hook(path)
    from ..capture import read_depth, read_image, image_size_of
    from ..formats.results import sha256_file

    board = Board.parse(board_spec)
    det = Detection(view=view, camera=camera, found=False, image_path=path)
    try:
        det.image_sha256 = sha256_file(path)
        if camera == "depth":
            if board.kind != "holes":
                raise InputError(f"{path}: a {board.kind} board cannot be detected in depth")
            data = read_depth(path, unit_mm=float(options.get("depth_unit_mm", 1.0)))
            amp, amp_sha = None, ""
            if amplitude_path:
                try:
                    amp = read_image(amplitude_path, grey=True).astype(float)
                    amp_sha = sha256_file(amplitude_path)
                    if amp.shape != data.shape:
                        amp = None
                except InputError:
                    amp = None  # the IR file's own task reports it
            det = detect_array(data, "depth", board, view=view, options=options, amplitude=amp,
                               image_path=path)
            if amp is not None:
                det.quality["amplitude_sha256"] = amp_sha
        else:
            img = read_image(path)
            det = detect_array(img, camera, board, view=view, options=options, image_path=path)
            if det.image_size == (0, 0):
                det.image_size = image_size_of(img)
        det.image_path, det.view = path, view
        det.image_sha256 = sha256_file(path)
    except InputError as e:
        det.found, det.error = False, _name_file(str(e), path)
    except MemoryError:
        det.found, det.error = False, f"{path}: out of memory while detecting"
    except Exception as e:  # a detector bug must not stop the other views
        det.found, det.error = False, f"{path}: detector failed ({type(e).__name__}: {e})"
    if not det.found and det.error and path not in det.error:
        det.error = _name_file(det.error, path)
    det.camera = stream
    return det.to_dict()


#: test hook: a detection worker process (never the main one) given this file name dies
#: as a crashing decoder would (SIGSEGV), so the tests can check how the stage survives it
CRASH_ENV = "TOFCAL_TEST_WORKER_CRASH"


def _crash_hook(path: str) -> None:
    name = os.environ.get(CRASH_ENV)
    if name and Path(path).name == name:
        import multiprocessing as mp

        if mp.parent_process() is not None:
            import signal

            os.kill(os.getpid(), signal.SIGSEGV)


def _name_file(msg: str, path: str) -> str:
    msg = " ".join(msg.split())
    return msg if msg.startswith(path) else f"{path}: {msg}"


# --- the stage ------------------------------------------------------------------------------

def _stream_types(capture_set) -> dict[str, str]:
    return getattr(capture_set, "stream_types", None) or {c: c for c in CAMERAS}


def _tasks(capture_set, board: Board, cameras: Iterable[str] | None) -> list[tuple[str, str, str]]:
    types = _stream_types(capture_set)
    allowed_kinds = CAMERAS if board.kind == "holes" else ("rgb", "ir")
    streams = list(types) if cameras is None else list(cameras)
    for c in cameras or ():
        if c not in types:
            raise InputError(f"unknown camera {c!r}; expected some of {', '.join(types)}")
    cams = [c for c in streams if types[c] in allowed_kinds]
    out = []
    for v in capture_set.views:
        for c in cams:
            p = v.path(c)
            if p is not None:
                out.append((str(p), c, v.stem))
    return out


def _load_cache(cache: str | os.PathLike | None, board: Board, options: dict[str, Any]) -> dict:
    if cache is None or not Path(cache).is_file():
        return {}
    try:
        old = DetectionSet.load(cache)
    except InputError:
        return {}  # an unreadable cache is rebuilt, not an error
    if old.board.spec != board.spec or old.options != options:
        return {}
    return {(d.view, d.camera, d.image_path): d for d in old.detections}


def detect_set(capture_set, board: Board, *, cameras: Iterable[str] | None = None,
               cache: str | os.PathLike | None = None, jobs: int | None = None,
               progress: bool = True, upsample: float | None = None, fast_large: bool | None = None,
               refine: str = "saddle") -> DetectionSet:
    """Detect the board in every view of ``capture_set`` (a tofcal.capture.CaptureSet).

    cameras : stream keys to detect in (``rgb``, ``ir``, ``depth`` or a named camera's;
        default: every stream the board kind can be seen in).
    cache : path of a previous detections.json to reuse (unchanged images are not
        detected again); the caller saves the result (DetectionSet.save).
    jobs : processes detecting at once (default os.cpu_count()): this one and jobs - 1
        spawned workers; 1 runs everything in this process.
    progress : a rich progress bar on stderr.
    upsample, fast_large, refine : passed to the checkerboard detector.
    Returns a DetectionSet in view order, one Detection per file.
    """
    from ..formats.results import sha256_file

    options: dict[str, Any] = {"upsample": upsample, "fast_large": fast_large, "refine": refine,
                               "depth_unit_mm": float(capture_set.config.depth_unit_mm)}
    tasks = _tasks(capture_set, board, cameras)
    kinds = _stream_types(capture_set)
    cached = _load_cache(cache, board, options)
    results: dict[tuple[str, str], Detection] = {}
    todo = []
    for path, cam, view in tasks:
        old = cached.get((view, cam, path))
        if old is not None:
            try:
                same = sha256_file(path) == old.image_sha256
            except OSError:
                same = False
            if same:
                results[(view, cam)] = old
                continue
        todo.append((path, cam, view))
    reused = len(results)
    # depth holes use the IR amplitude of the same view: a changed IR file re-detects them
    amp_for = {v.stem: str(v.ir) for v in capture_set.views if v.ir is not None} \
        if board.kind == "holes" else {}
    for key, det in list(results.items()):
        if key[1] == "depth" and key[0] in amp_for:
            try:
                fresh = sha256_file(amp_for[key[0]]) == det.quality.get("amplitude_sha256")
            except OSError:
                fresh = False
            if not fresh:
                del results[key]
                todo.append((det.image_path, "depth", key[0]))
                reused -= 1
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, os.cpu_count() or 1, len(todo) or 1))
    bar = _progress(progress)
    with bar:
        tid = bar.add_task("detecting", total=len(todo))

        def run_here(task: tuple[str, str, str]) -> None:
            path, cam, view = task
            results[(view, cam)] = Detection.from_dict(
                detect_one(path, cam, view, board.spec, options, amp_for.get(view) if cam == "depth" else None,
                           kinds.get(cam)))
            bar.advance(tid)

        if n_jobs == 1 or len(todo) <= 1:
            for task in todo:
                run_here(task)
        else:
            _detect_parallel(todo, n_jobs, board, options, amp_for, results, run_here,
                             lambda: bar.advance(tid), kinds)
    dets = [results[(view, cam)] for path, cam, view in tasks]
    if board.kind == "holes":
        from .holes import cross_check

        for v in capture_set.views:
            ir_det, depth_det = results.get((v.stem, "ir")), results.get((v.stem, "depth"))
            if ir_det is not None and depth_det is not None:
                cross_check(ir_det, depth_det)
                for d in (ir_det, depth_det):  # a reused detection already holds its flags
                    d.flags = list(dict.fromkeys(d.flags))
    return DetectionSet(board=board, detections=dets, root=str(capture_set.root), options=options,
                        reused=reused)


def _detect_parallel(todo: list[tuple[str, str, str]], n_jobs: int, board: Board,
                     options: dict[str, Any], amp_for: dict[str, str | None],
                     results: dict[tuple[str, str], Detection], run_here, advance,
                     kinds: dict[str, str]) -> None:
    """Detect ``todo`` with ``n_jobs - 1`` spawned workers and this process.

    The workers take tasks from the front of the list, this process from the back, so it
    works while the workers start (a spawned worker imports numpy, scipy and OpenCV first:
    about 0.5-1 s). A worker that fails a task marks that view undetected.

    A pool breaks when a worker process dies (a decoder that crashes on one file, the OOM
    killer) or when workers cannot start at all (a script without the ``__main__`` guard
    that spawn needs). The tasks that were in the pool then are run again one by one, each
    in a worker of its own: a task whose worker dies again is that file's fault and becomes
    an undetected Detection whose error names the file and the view; the others are
    detected, and the rest go on in a new pool. When workers cannot start at all, this
    process does the rest.
    """
    from collections import deque
    import multiprocessing as mp

    queue = deque(todo)
    ctx = mp.get_context("spawn")  # no fork of a threaded parent (OpenCV, rich)
    n_workers = n_jobs - 1
    ahead = 2 * n_workers  # tasks queued in the pool, so a worker never waits for this one

    def submit_args(task):
        path, cam, view = task
        return (path, cam, view, board.spec, options, amp_for.get(view) if cam == "depth" else None,
                kinds.get(cam))

    import cv2

    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # this process is one of the n_jobs detecting at once, like each worker
    try:
        _pool_loop(queue, ctx, n_workers, ahead, submit_args, run_here, results, advance)
    finally:
        cv2.setNumThreads(n_threads)


def _pool_loop(queue, ctx, n_workers, ahead, submit_args, run_here, results, advance) -> None:
    """The pool part of :func:`_detect_parallel` (see there)."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    workers_start: bool | None = None  # unknown until a worker has returned a result
    while queue:
        futs: dict[Any, tuple[str, str, str]] = {}
        try:
            with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_worker_init) as ex:
                while queue or futs:
                    while queue and len(futs) < ahead:
                        task = queue.popleft()
                        try:
                            fut = ex.submit(detect_one, *submit_args(task))
                        except BrokenProcessPool:
                            queue.appendleft(task)
                            raise
                        futs[fut] = task
                    if queue:
                        run_here(queue.pop())
                        done = [f for f in list(futs) if f.done()]
                    elif futs:
                        done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
                    else:
                        done = []
                    for fut in done:
                        path, cam, view = futs[fut]
                        try:
                            results[(view, cam)] = Detection.from_dict(fut.result())
                            workers_start = True
                        except BrokenProcessPool:
                            raise
                        except Exception as e:  # a failed task: that view only
                            results[(view, cam)] = Detection(
                                view=view, camera=cam, found=False, image_path=path,
                                error=f"{path}: detection worker failed ({type(e).__name__}: {e})")
                        del futs[fut]
                        advance()
        except BrokenProcessPool:
            suspects = [t for t in futs.values() if (t[2], t[1]) not in results]
            if workers_start is None:
                workers_start = _workers_start(ctx)
            if not workers_start:  # no worker can run: this process does the rest
                for task in suspects + list(queue):
                    if (task[2], task[1]) not in results:
                        run_here(task)
                return
            for task in suspects:  # each alone: the one that kills its worker again is the culprit
                path, cam, view = task
                d, died = _detect_isolated(ctx, submit_args(task))
                results[(view, cam)] = Detection.from_dict(d) if d is not None else Detection(
                    view=view, camera=cam, found=False, image_path=path,
                    error=f"{path}: the detection worker crashed on this file ({died}; view {view}, "
                          f"camera {cam}); the other views go on")
                advance()


def _ping() -> bool:
    return True


def _workers_start(ctx) -> bool:
    """Whether a spawned worker can run at all (a script without the ``__main__`` guard: no)."""
    from concurrent.futures import ProcessPoolExecutor

    try:
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
            return bool(ex.submit(_ping).result(timeout=120))
    except Exception:
        return False


def _isolated_main(conn, args) -> None:
    _worker_init()
    conn.send(detect_one(*args))
    conn.close()


def _detect_isolated(ctx, args) -> tuple[dict[str, Any] | None, str]:
    """detect_one(*args) in a process of its own: (Detection dict, "") or (None, how it died)."""
    import signal

    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_isolated_main, args=(send, args), daemon=True)
    proc.start()
    send.close()
    out = None
    try:
        out = recv.recv()
    except (EOFError, OSError):
        pass
    proc.join()
    if out is not None:
        return out, ""
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return None, f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return None, f"killed by signal {-code}"
    return None, f"exit code {code}"


def _worker_init() -> None:
    """One OpenCV thread per worker process: the pool already uses every core."""
    import cv2

    cv2.setNumThreads(1)


class _NoProgress:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False

    def add_task(self, *a, **k):
        return 0

    def advance(self, *a, **k):
        pass


def _progress(enabled: bool):
    if not enabled:
        return _NoProgress()
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=Console(stderr=True), transient=True)
