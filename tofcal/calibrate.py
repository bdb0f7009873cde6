"""The calibration jobs on a capture set: load, detect (or reuse detections), solve, build
the results file. No terminal and no file writing here: ``tofcal.cli`` parses, calls these,
prints and writes.

Entry point for a rig of named cameras: :func:`calibrate_rig` (``tofcal calibrate rig``).
The pieces every calibration job shares are here too: one prior loader
(:func:`load_priors`), one detection-cache policy (:func:`detections_for`) and the image-size
check (:func:`check_image_sizes`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .board import Board
from .camera import LENS_MODELS, CameraModel
from .capture import CaptureSet, load_capture_set
from .errors import InputError, SolveError, UsageError


# --- shared by every calibration job ------------------------------------------------------------
def load_priors(priors: Sequence[str], config: Any, root: Path, cameras: Sequence[str]) -> dict[str, CameraModel]:
    """{camera: CameraModel} from ``--prior`` values ([CAM=]FILE, repeatable) and rig.toml
    [priors.<camera>] (file = ... or inline K / dist / image_size); an option overrides
    rig.toml, one camera given by two options is a UsageError. ``cameras``: the camera
    names the set has (a prior for another name is an InputError)."""
    from .formats import load_any

    def pick(d: dict, name: str, f: Path, where: str) -> CameraModel:
        cams = d.get("cameras", {})
        if name in cams:
            return CameraModel.from_dict(cams[name], name=name)
        if len(cams) == 1:
            return CameraModel.from_dict(next(iter(cams.values())), name=name)
        raise InputError(f"{f}: no camera {name!r} in the prior {where}")

    out: dict[str, CameraModel] = {}
    for name, entry in (getattr(config, "priors", None) or {}).items():
        if name not in cameras or not isinstance(entry, dict):
            continue
        if "file" in entry:
            f = Path(entry["file"])
            f = f if f.is_absolute() else root / f
            out[name] = pick(load_any(f, camera=name), name, f, f"named by rig.toml [priors.{name}]")
        elif "K" in entry:
            out[name] = CameraModel.from_dict(entry, name=name)
    given: dict[str, Path] = {}
    for text in priors or []:
        text = str(text)
        cam, sep, rest = text.partition("=")
        if sep and cam in cameras:
            path = Path(rest)
            found = {cam: pick(load_any(path, camera=cam), cam, path, f"given as --prior {text}")}
        elif sep and not Path(text).exists() and "/" not in cam:
            raise UsageError(f"--prior {text}: no camera {cam!r} in this set (cameras: {', '.join(cameras)})")
        else:
            path = Path(text)
            d = load_any(path)
            found = {k: CameraModel.from_dict(v, name=k) for k, v in d.get("cameras", {}).items() if k in cameras}
            if not found:
                raise InputError(f"{path}: no camera named {' or '.join(repr(c) for c in cameras)} in this "
                                 f"calibration (name the camera: --prior {cameras[-1]}={path})")
        for k, m in found.items():
            if k in given:
                raise UsageError(f"--prior: camera {k!r} is in both {given[k]} and {path}; give it once "
                                 f"(--prior {k}=FILE picks one camera of a file)")
            given[k] = path
            out[k] = m
    return out


def detections_for(cs: CaptureSet, board: Board, detections: str | os.PathLike | None,
                   streams: Sequence[str], *, progress: bool = False, jobs: int | None = None):
    """The DetectionSet of ``cs``: read from a detections.json (its board must be ``board``;
    its streams must cover ``streams``), else detected now (every stream in ``streams``)."""
    from .detect.stage import DetectionSet, detect_set

    if detections is not None:
        ds = DetectionSet.load(detections)
        if ds.board.spec != board.spec:
            raise InputError(f"{detections}: detections are for board {ds.board.spec}, not {board.spec}")
        return ds
    return detect_set(cs, board, cameras=list(streams), progress=progress, jobs=jobs)


def check_image_sizes(dets: Mapping[str, Any], label: str) -> None:
    """InputError naming the first file whose image size differs from most of ``label``'s.

    dets : {view stem: Detection or None}; unreadable images (size 0x0) are skipped.
    """
    from collections import Counter

    sizes = {stem: tuple(d.image_size) for stem, d in dets.items()
             if d is not None and tuple(d.image_size) != (0, 0)}
    if len(set(sizes.values())) <= 1:
        return
    common = Counter(sizes.values()).most_common(1)[0][0]
    for stem, size in sizes.items():
        if size != common:
            where = dets[stem].image_path or f"view {stem}"
            raise InputError(f"{where}: image size {size[0]}x{size[1]} differs from the {common[0]}x{common[1]} "
                             f"of the other {label} images (another camera?); remove it or pass --exclude {stem}")


def first_image_size(cs: CaptureSet, stream: str) -> tuple[int, int] | None:
    """(width, height) of the first image of ``stream`` in the set, or None."""
    from .capture import image_size_of, read_image

    first = next((v.path(stream) for v in cs.views if v.path(stream) is not None), None)
    return None if first is None else image_size_of(read_image(first))


def parse_camera_values(values: Sequence[str], option: str, cameras: Sequence[str]) -> dict[str, str]:
    """``CAM=VALUE`` options (repeatable) -> {camera: value}; UsageError naming the option."""
    out: dict[str, str] = {}
    for text in values or []:
        cam, sep, val = str(text).partition("=")
        if not sep or not cam or not val:
            raise UsageError(f"{option}: expected CAMERA=VALUE, got {text!r}")
        if cam not in cameras:
            raise UsageError(f"{option} {text}: no camera {cam!r} (cameras: {', '.join(cameras)})")
        if cam in out:
            raise UsageError(f"{option}: camera {cam!r} given twice")
        out[cam] = val
    return out


def parse_weights(text: str | None, keys: Sequence[str]) -> dict[str, float]:
    """``--weights`` (``key=1/sigma,...``) -> {block key: weight}; UsageError otherwise."""
    out: dict[str, float] = {}
    if not text:
        return out
    for part in text.split(","):
        key, sep, val = part.partition("=")
        key = key.strip()
        if not sep or key not in keys:
            raise UsageError(f"--weights: expected {','.join(k + '=..' for k in keys)}, got {part!r}")
        try:
            out[key] = float(val)
        except ValueError:
            raise UsageError(f"--weights: {key} must be a number, got {val!r}") from None
        if not out[key] > 0:
            raise UsageError(f"--weights: {key} must be positive, got {val}")
    return out


# --- tofcal calibrate rig ---------------------------------------------------------------------
@dataclass(frozen=True)
class RigJobOptions:
    """What ``tofcal calibrate rig`` may be told (CLI > rig.toml > these defaults).

    reference : the reference camera (default: the first colour camera).
    priors : ``--prior`` values ([CAM=]FILE); fix_intrinsics holds every camera that has one.
    lens_models : {camera: model} overriding rig.toml's (default opencv5).
    depth_kind : None = rig.toml's ``[depth] kind`` (z when not set).
    weights : {block key: 1 / sigma}; block keys are camera names and ``<tof>.depth``.
    detections : a detections.json to reuse instead of detecting.
    """

    reference: str | None = None
    use_depth: bool = True
    priors: tuple[str, ...] = ()
    fix_intrinsics: bool = False
    lens_models: Mapping[str, str] = field(default_factory=dict)
    depth_kind: str | None = None
    depth_model: str = "scale_offset"
    depth_samples: int = 500
    fix_k3: bool = False
    weights: Mapping[str, float] = field(default_factory=dict)
    exclude: tuple[str, ...] = ()
    detections: str | None = None
    jobs: int | None = None


@dataclass
class RigCalibration:
    """The outcome of :func:`calibrate_rig`: the solve, the results file to write (schema
    v2, kind ``rig``), the capture set and detections it used, and every message (loading
    problems, notes and the solver's warnings) for the caller to show."""

    result: Any  # tofcal.solve.rig.RigResult
    results: dict[str, Any]
    capture_set: CaptureSet
    detections: Any
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def calibrate_rig(capture_set: str | os.PathLike | CaptureSet, board: Board | str | None = None,
                  options: RigJobOptions = RigJobOptions(), *, progress: bool = False,
                  on_note: Callable[[str], None] | None = None) -> RigCalibration:
    """Calibrate every camera of a capture set jointly (tofcal.solve.rig).

    capture_set : the folder (or a loaded CaptureSet); its rig.toml may declare
    ``[cameras.<name>]`` (docs/capture-format.md), else rgb/ + ir/ + depth/ are cameras
    ``rgb`` and ``tof``. board : a Board, a spec, or None for rig.toml's.
    Raises InputError / UsageError / SolveError with one-line messages.
    """
    from .detect.stage import DetectionSet
    from .formats.results import provenance
    from .solve.depth_model import get_model
    from .solve.results_io import rig_results
    from .solve.rig import RigCamera, RigOptions, RigView
    from .solve.rig import calibrate_rig as solve_rig

    notes: list[str] = []

    def note(msg: str) -> None:
        notes.append(msg)
        if on_note is not None:
            on_note(msg)

    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    root = cs.root
    brd = board if isinstance(board, Board) else board_for(board, cs.root)
    names = [c.name for c in cs.rig]
    if not names:
        raise InputError(f"{root}: no camera folders found")
    opt = options
    if opt.reference is not None and opt.reference not in names:
        raise UsageError(f"--reference: no camera {opt.reference!r} in {root} (cameras: {', '.join(names)})")
    for cam, lm in opt.lens_models.items():
        if cam not in names:
            raise UsageError(f"--lens-model {cam}={lm}: no camera {cam!r} (cameras: {', '.join(names)})")
        if lm not in LENS_MODELS:
            raise UsageError(f"--lens-model {cam}={lm}: unknown lens model; known: {', '.join(LENS_MODELS)}")
    try:
        get_model(opt.depth_model)
    except InputError as e:
        raise UsageError(f"--depth-model: {e}") from None
    if opt.depth_kind is not None and opt.depth_kind not in ("z", "radial"):
        raise UsageError(f"--depth-kind must be z or radial, got {opt.depth_kind!r}")
    known_views = {v.stem for v in cs.views}
    unknown = [e for e in opt.exclude if e not in known_views]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {root}")
    tofs = [c for c in cs.rig if c.kind == "tof"]
    depth_kind = opt.depth_kind or cs.config.depth_kind
    use_depth = opt.use_depth and any(c.streams["depth"] in cs.folders for c in tofs)
    if use_depth and opt.depth_kind is None and not cs.config.depth_kind_given:
        where = (f"{root / 'rig.toml'}: [depth] kind not set" if (root / "rig.toml").is_file()
                 else f"{root}: no rig.toml giving the depth kind")
        note(f"warning: {where}; using z-depth (pass --depth-kind radial if the sensor reports radial distance)")
    priors = load_priors(list(opt.priors), cs.config, root, names)
    if opt.fix_intrinsics and not priors:
        raise UsageError("--fix-intrinsics needs intrinsics: pass --prior CAM=FILE or set rig.toml [priors.<camera>]")
    if opt.fix_intrinsics:
        for c in names:
            if c not in priors:
                note(f"warning: --fix-intrinsics: no prior for the {c} camera; its intrinsics are estimated "
                     f"(pass --prior {c}=FILE to hold them too)")

    # --- detections --------------------------------------------------------------------------------
    image_streams = [c.image_stream for c in cs.rig if c.image_stream in cs.folders]
    if opt.detections is None:
        note(f"detecting the board in {root} ({', '.join(image_streams)})")
    ds: DetectionSet = detections_for(cs, brd, opt.detections, image_streams, progress=progress, jobs=opt.jobs)
    kept = [v for v in cs.views if v.stem not in opt.exclude]
    sizes: dict[str, tuple[int, int]] = {}
    for c in cs.rig:
        s = c.image_stream
        if s in cs.folders:
            dets = {v.stem: ds.get(v.stem, s) for v in kept}
            check_image_sizes(dets, f"{cs.folders[s].name}/")
            found = [d for d in dets.values() if d is not None and d.found]
            if found:
                sizes[c.name] = tuple(found[0].image_size)
        if c.name not in sizes:
            for stream in c.streams.values():
                if stream in cs.folders and (size := first_image_size(cs, stream)) is not None:
                    sizes[c.name] = size
                    break
        if c.name not in sizes:
            raise InputError(f"{root}: camera {c.name} has no images")

    # --- views ---------------------------------------------------------------------------------------
    views = []
    for v in kept:
        rv = RigView(v.stem, depth_unit_mm=float(cs.config.depth_unit_mm))
        for c in cs.rig:
            d = ds.get(v.stem, c.image_stream)
            if d is not None and d.found:
                rv.points[c.name] = (np.asarray(d.ids, int), np.asarray(d.points_px, float).reshape(-1, 2))
            if c.kind == "tof" and use_depth and v.path(c.streams["depth"]) is not None:
                from .capture import read_depth

                p = v.path(c.streams["depth"])
                shape = read_depth(p, unit_mm=cs.config.depth_unit_mm).shape
                w, h = sizes[c.name]
                if (shape[1], shape[0]) != (w, h):
                    raise InputError(f"{p}: depth map is {shape[1]}x{shape[0]}, the {c.name} camera's images are "
                                     f"{w}x{h}; remove it or pass --exclude {v.stem}")
                rv.depth[c.name] = str(p)
        views.append(rv)

    cameras = []
    for c in cs.rig:
        lens = opt.lens_models.get(c.name) or c.lens_model or "opencv5"
        init = priors.get(c.name)
        if init is not None and tuple(init.image_size) != tuple(sizes[c.name]):
            raise InputError(f"prior for {c.name}: intrinsics are for {init.image_size[0]}x{init.image_size[1]} "
                             f"images, the {c.name} images are {sizes[c.name][0]}x{sizes[c.name][1]}")
        cameras.append(RigCamera(c.name, c.kind, sizes[c.name], lens, init,
                                 fix_intrinsics=bool(opt.fix_intrinsics and init is not None),
                                 depth_kind=depth_kind, depth_model=opt.depth_model))
    ropt = RigOptions(reference=opt.reference, use_depth=use_depth, fix_k3=opt.fix_k3,
                      weights=dict(opt.weights), depth_samples=opt.depth_samples)
    note(f"solving: {len(views)} views, cameras {', '.join(names)}, depth residuals {'on' if use_depth else 'off'}")
    try:
        res = solve_rig(views, brd, cameras, ropt)
    except (SolveError, InputError) as e:
        msg = str(e)
        raise type(e)(msg if msg.startswith(str(root)) else f"{root}: {msg}") from None
    inputs = [p for v in kept for k, p in v.files.items()
              if k in image_streams or (use_depth and any(k == c.streams.get("depth") for c in tofs))]
    prov = provenance(inputs=inputs, board=brd, options={
        "reference": res.reference, "no_depth": not opt.use_depth, "priors": list(opt.priors),
        "fix_intrinsics": opt.fix_intrinsics, "lens_models": {c.name: c.lens_model for c in cameras},
        "depth_kind": depth_kind, "depth_model": opt.depth_model, "depth_samples": opt.depth_samples,
        "fix_k3": opt.fix_k3, "weights": dict(opt.weights), "exclude": list(opt.exclude),
        "detections": opt.detections})
    d = rig_results(res, brd, all_views=[v.stem for v in cs.views], provenance=prov)
    d["solve"]["capture_set"] = str(root)
    d["solve"]["excluded_by_user"] = list(opt.exclude)
    return RigCalibration(res, d, cs, ds, notes, list(res.warnings))


def board_for(spec: str | None, capture_root: Path | None = None) -> Board:
    """The board from ``spec`` (--board), else from ``capture_root``/rig.toml; InputError if
    neither gives one (naming the rig.toml and any unknown keys in it)."""
    if spec:
        return Board.parse(spec)
    from .capture import read_rig_toml

    where = (Path(capture_root) / "rig.toml") if capture_root is not None else Path("SET/rig.toml")
    has = ""
    if capture_root is not None and where.is_file():
        cfg = read_rig_toml(where)
        if cfg.board:
            return Board.parse(cfg.board)
        typos = ", ".join(repr(k) for k in cfg.unknown)
        has = " (it has no 'board' key" + (f"; unknown keys: {typos}" if typos else "") + ")"
    raise InputError(f"no board given: pass --board SPEC (e.g. checkerboard:9x6:40) or set 'board' in "
                     f"{where}{has}")
