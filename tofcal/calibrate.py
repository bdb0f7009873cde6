"""The calibration jobs on a capture set: load, detect (or reuse detections), solve, build
the results file. No terminal and no file writing here: ``tofcal.cli`` parses, calls these,
prints and writes.

Entry points: :func:`calibrate_rig` (a rig of named cameras, ``tofcal calibrate rig``),
:func:`calibrate_pair` (the RGB-ToF pair, ``calibrate stereo``), :func:`calibrate_camera`
(one camera, ``calibrate single``); each returns the solve and the results file to write,
and reports its messages through ``on_note`` (warnings start with ``"warning: "``).
The pieces every calibration job shares are here too: the detections (:func:`detections_for`)
and the image-size check (:func:`check_image_sizes`); priors come from the one prior loader,
tofcal.priors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .board import Board
from .camera import LENS_MODELS
from .capture import CaptureSet, load_capture_set
from .errors import InputError, SolveError, UsageError
from .priors import load_priors


# --- shared by every calibration job ------------------------------------------------------------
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


@dataclass
class JobResult:
    """What a calibration job returns: the solve (``result``), the results file to write
    (``results``), the capture set and detections it used, and its messages (``notes``:
    progress and loading warnings, as sent to ``on_note``; ``warnings``: the solver's)."""

    result: Any
    results: dict[str, Any]
    capture_set: CaptureSet
    detections: Any
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


class _Notes(list):
    """The messages of a job, kept and passed on to ``on_note`` as they come."""

    def __init__(self, on_note: Callable[[str], None] | None):
        super().__init__()
        self._on_note = on_note

    def __call__(self, msg: str) -> None:
        self.append(msg)
        if self._on_note is not None:
            self._on_note(msg)


def _check_depth_options(depth_kind: str | None, depth_model: str) -> None:
    """UsageError (exit 2, before any work) for a depth kind or depth model tofcal does not know."""
    from .depth_model import get_model

    if depth_kind is not None and depth_kind not in ("z", "radial"):
        raise UsageError(f"--depth-kind must be z or radial, got {depth_kind!r}")
    try:
        get_model(depth_model)
    except InputError as e:
        raise UsageError(f"--depth-model: {e}") from None


def _depth_kind_note(cs: CaptureSet, depth_kind: str | None, note: Callable[[str], None]) -> None:
    """Warn that the depth kind is assumed (z) when neither the option nor rig.toml gives it."""
    if depth_kind is None and not cs.config.depth_kind_given:
        where = (f"{cs.root / 'rig.toml'}: [depth] kind not set" if (cs.root / "rig.toml").is_file()
                 else f"{cs.root}: no rig.toml giving the depth kind")
        note(f"warning: {where}; using z-depth (pass --depth-kind radial if the sensor reports radial distance)")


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


class RigCalibration(JobResult):
    """The outcome of :func:`calibrate_rig` (a JobResult): ``result`` is the
    tofcal.solve.rig.RigResult, ``results`` the schema-v2 file (kind ``rig``)."""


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
    from .solve.results_io import rig_results
    from .solve.rig import RigCamera, RigOptions, RigView
    from .solve.rig import calibrate_rig as solve_rig

    note = notes = _Notes(on_note)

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
    _check_depth_options(opt.depth_kind, opt.depth_model)
    known_views = {v.stem for v in cs.views}
    unknown = [e for e in opt.exclude if e not in known_views]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {root}")
    tofs = [c for c in cs.rig if c.kind == "tof"]
    depth_kind = opt.depth_kind or cs.config.depth_kind
    use_depth = opt.use_depth and any(c.streams["depth"] in cs.folders for c in tofs)
    if use_depth:
        _depth_kind_note(cs, opt.depth_kind, note)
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
                from .capture import confidence_path_for, read_depth

                p = v.path(c.streams["depth"])
                shape = read_depth(p, unit_mm=cs.config.depth_unit_mm).shape
                w, h = sizes[c.name]
                if (shape[1], shape[0]) != (w, h):
                    raise InputError(f"{p}: depth map is {shape[1]}x{shape[0]}, the {c.name} camera's images are "
                                     f"{w}x{h}; remove it or pass --exclude {v.stem}")
                rv.depth[c.name] = str(p)
                conf = confidence_path_for(p)
                if conf.is_file():
                    rv.confidence[c.name] = str(conf)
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
    return RigCalibration(res, d, cs, ds, list(notes), list(res.warnings))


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


# --- tofcal calibrate stereo ------------------------------------------------------------------
@dataclass(frozen=True)
class PairJobOptions:
    """What ``tofcal calibrate stereo`` may be told (CLI > rig.toml > these defaults).

    priors : ``--prior`` values ([rgb=|tof=]FILE); fix_intrinsics holds every camera with one.
    weights : {"rgb", "tof", "depth"} -> 1 / sigma. depth_kind : None = rig.toml's.
    pitch_match : detect the RGB corners on images resized to the ToF pixel pitch.
    """

    use_depth: bool = True
    priors: tuple[str, ...] = ()
    fix_intrinsics: bool = False
    weights: Mapping[str, float] = field(default_factory=dict)
    depth_kind: str | None = None
    depth_samples: int = 500
    depth_model: str = "scale_offset"
    fix_k3: bool = False
    pitch_match: bool = False
    exclude: tuple[str, ...] = ()
    detections: str | None = None
    jobs: int | None = None


class PairCalibration(JobResult):
    """The outcome of :func:`calibrate_pair` (a JobResult): ``result`` is the
    tofcal.solve.stereo.StereoResult, ``results`` the file of kind ``stereo``."""


def calibrate_pair(capture_set: str | os.PathLike | CaptureSet, board: Board | str | None = None,
                   options: PairJobOptions = PairJobOptions(), *, progress: bool = False,
                   on_note: Callable[[str], None] | None = None) -> PairCalibration:
    """Calibrate the RGB-ToF pair of a capture set jointly (tofcal.solve.stereo), including
    the registered-depth mode (no ir/: depth registered to the colour camera) and pitch
    matching. Messages go to ``on_note`` (warnings start with ``"warning: "``)."""
    from .formats.results import provenance
    from .solve.stereo import calibrate_stereo, results_dict, stereo_views

    note = notes = _Notes(on_note)

    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    root = cs.root
    brd = board if isinstance(board, Board) else board_for(board, root)
    opt = options
    exclude = tuple(opt.exclude)
    _check_depth_options(opt.depth_kind, opt.depth_model)
    has_depth = "depth" in cs.folders and opt.use_depth
    kind = opt.depth_kind or cs.config.depth_kind
    if has_depth:
        _depth_kind_note(cs, opt.depth_kind, note)
    if "rgb" not in cs.folders:
        raise InputError(f"{root}: no rgb/ folder: stereo calibration needs the colour camera")
    cams = load_priors(list(opt.priors), cs.config, root, ["rgb", "tof"])
    fix_intrinsics = opt.fix_intrinsics
    if fix_intrinsics and not cams:
        raise UsageError("--fix-intrinsics needs intrinsics: pass --prior FILE or set rig.toml [priors.rgb]/[priors.tof]")
    if fix_intrinsics:
        for name in ("rgb", "tof"):
            if name not in cams and not (name == "tof" and "ir" not in cs.folders):
                note(f"warning: --fix-intrinsics: no prior for the {name} camera; its intrinsics are estimated "
                     f"(pass --prior {name}=FILE to hold them too)")

    if opt.detections is None:
        note(f"detecting the board in {root}")
    ds = detections_for(cs, brd, opt.detections, [c for c in ("rgb", "ir") if c in cs.folders],
                        progress=progress, jobs=opt.jobs)
    kept = [v for v in cs.views if v.stem not in exclude]
    for cam, label in (("rgb", "rgb/"), ("ir", "ir/")):
        dets = {v.stem: ds.get(v.stem, cam) for v in kept}
        check_image_sizes(dets, label)
        for stem, d in dets.items():
            if d is not None and not d.found:
                note(f"{stem}: {cam} board not detected ({d.error or 'board not found'})")

    views, rgb_size, tof_size, depth_shapes = stereo_views(cs, ds, use_depth=has_depth, exclude=exclude)
    unknown = [e for e in exclude if e not in {v.stem for v in cs.views}]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {root}")
    # no detection says the size: read it from the first image of the folder
    rgb_size = rgb_size or first_image_size(cs, "rgb")
    if rgb_size is None:
        raise InputError(f"{root}/rgb: no images")
    tof_size = tof_size or first_image_size(cs, "ir")
    if tof_size is None:
        raise InputError(f"{root}: no IR images and no depth maps: nothing to calibrate against the RGB camera")
    for path, (dh, dw) in depth_shapes.items():
        if (dw, dh) != tuple(tof_size):
            raise InputError(f"{path}: depth map is {dw}x{dh}, the ToF camera's images are {tof_size[0]}x{tof_size[1]}; "
                             f"remove it or pass --exclude {path.stem}")

    rgb_init, tof_init = cams.get("rgb"), cams.get("tof")
    pitch_note = None
    if opt.pitch_match:
        pitch_note = pitch_matched_rgb(cs, brd, views, rgb_size, tof_size, rgb_init, tof_init)
        note(pitch_note)
    extr_init = None
    single_std = None  # intrinsics standard errors when they come from a single-camera solve
    registered = "ir" not in cs.folders and has_depth
    if registered and tof_init is None:
        # depth registered to the colour camera (no IR): same intrinsics, extrinsics ~ identity
        if tuple(tof_size) != tuple(rgb_size):
            raise SolveError(f"{root}: no ir/ folder and the depth maps ({tof_size[0]}x{tof_size[1]}) are not "
                             f"the RGB size ({rgb_size[0]}x{rgb_size[1]}): pass the ToF intrinsics with --prior")
        from .solve.single import calibrate_single

        obj = brd.object_points()
        used = [v for v in views if v.rgb_ids is not None and len(v.rgb_ids) >= 6]
        r = calibrate_single([obj[v.rgb_ids] for v in used], [v.rgb_px for v in used], rgb_size,
                             view_names=[v.view for v in used], fix_k3=opt.fix_k3, name="rgb")
        if rgb_init is None:
            rgb_init, single_std = r.camera, r.std
        tof_init = rgb_init.with_(name="tof")
        extr_init = (np.eye(3), np.zeros(3))
        fix_intrinsics = True  # one camera: its intrinsics come from the corners alone
        for k, why in r.excluded.items():
            note(f"warning: view {k}: RGB detection not used ({why})")
            for v in views:
                if v.view == k:
                    v.rgb_ids = v.rgb_px = None
        note("no ir/ folder: depth treated as registered to the RGB camera (checking the registration; "
             "RGB intrinsics from the single-camera calibration, held fixed)")
    note(f"solving: {len(views)} views, depth residuals {'on' if has_depth else 'off'}")
    try:
        res = calibrate_stereo(views, brd, rgb_size=rgb_size, tof_size=tof_size, rgb_init=rgb_init, tof_init=tof_init,
                               fix_rgb_intrinsics=fix_intrinsics and rgb_init is not None,
                               fix_tof_intrinsics=fix_intrinsics and tof_init is not None,
                               use_depth=has_depth, depth_kind=kind, depth_model=opt.depth_model,
                               weights=dict(opt.weights), depth_samples=opt.depth_samples, fix_k3=opt.fix_k3,
                               extrinsics_init=extr_init)
    except (SolveError, InputError) as e:
        raise _in(root, e) from None
    inputs = [p for v in kept for p in (v.rgb, v.ir, v.depth) if p is not None and (p != v.depth or has_depth)]
    prov = provenance(inputs=inputs, board=brd, options={
        "no_depth": not opt.use_depth, "fix_intrinsics": opt.fix_intrinsics,
        "prior": list(opt.priors) or None, "weights": dict(opt.weights), "depth_kind": kind,
        "depth_samples": opt.depth_samples, "depth_model": opt.depth_model, "fix_k3": opt.fix_k3,
        "pitch_match": opt.pitch_match, "detections": opt.detections, "exclude": list(exclude),
        "registered_depth": registered, "pitch_note": pitch_note})
    d = results_dict(res, brd, provenance=prov, all_views=[v.stem for v in cs.views])
    d["solve"]["excluded_by_user"] = list(exclude)
    if single_std is not None:
        # held fixed in the joint solve, so their uncertainty is the single-camera solve's;
        # the extrinsics and depth-model std do not include it (docs/stereo.md, Modes)
        std = {k: float(single_std[k]) for k in ("fx", "fy", "cx", "cy")}
        std["dist"] = [float(x) for x in single_std["dist"]]
        for cam in ("rgb", "tof"):
            d["cameras"][cam]["std"] = dict(std, dist=list(std["dist"]))
        d["solve"]["intrinsics_std_from"] = "single-camera calibration of the RGB corners"
    return PairCalibration(res, d, cs, ds, list(notes), list(res.warnings))


def _in(root: Path, e: Exception) -> Exception:
    """The same error with the capture set named first (solver messages name views, not folders)."""
    msg = str(e)
    return e if msg.startswith(str(root)) else type(e)(f"{root}: {msg}")


def pitch_matched_rgb(cs: CaptureSet, brd: Board, views: list, rgb_size, tof_size, rgb_cam, tof_cam) -> str:
    """Replace the RGB detections of ``views`` (StereoView) by ones made on RGB images
    resized to the ToF pixel pitch (tofcal.pitch), detected exactly as the IR is, mapped back
    to full-resolution px; returns a one-line note."""
    from .capture import read_image
    from .detect.stage import detect_array
    from .pitch import match_pitch
    from .solve.single import calibrate_single

    obj = brd.object_points()

    def first_guess(cam, key, size):
        if cam is not None:
            return cam
        ids = "rgb_ids" if key == "rgb" else "tof_ids"
        px = "rgb_px" if key == "rgb" else "tof_px"
        used = [v for v in views if getattr(v, ids) is not None and len(getattr(v, ids)) >= 6]
        if len(used) < 3:
            raise SolveError(f"--pitch-match: needs {key} intrinsics (a prior or >= 3 detected views), "
                             f"got {len(used)} views")
        return calibrate_single([obj[getattr(v, ids)] for v in used], [getattr(v, px) for v in used], size,
                                reject_outliers=False, name=key).camera

    rgb_cam = first_guess(rgb_cam, "rgb", rgb_size)
    tof_cam = first_guess(tof_cam, "tof", tof_size)
    paths = {v.stem: v.rgb for v in cs.views}
    n_found = 0
    for v in views:
        if paths.get(v.view) is None:
            continue
        img, pm = match_pitch(read_image(paths[v.view]), rgb_camera=rgb_cam, tof_camera=tof_cam)
        det = detect_array(img, "ir", brd, view=v.view)
        if det.found:
            v.rgb_ids, v.rgb_px = det.ids, pm.full_from_matched(det.points_px)
            n_found += 1
        else:
            v.rgb_ids = v.rgb_px = None
    return (f"--pitch-match: RGB detected at the ToF pitch (scale {tof_cam.fx / rgb_cam.fx:.4f}) in "
            f"{n_found} of {len(views)} views")


# --- tofcal calibrate single ------------------------------------------------------------------
@dataclass(frozen=True)
class CameraJobOptions:
    """What ``tofcal calibrate single`` may be told (see tofcal.solve.single.calibrate_single)."""

    lens_model: str = "opencv5"
    fix_k3: bool = False
    fix_tangential: bool = False
    fix_aspect: bool = False
    robust: str | None = None
    reject_outliers: bool = True
    exclude: tuple[str, ...] = ()
    detections: str | None = None
    jobs: int | None = None


class CameraCalibration(JobResult):
    """The outcome of :func:`calibrate_camera` (a JobResult): ``result`` is the
    tofcal.solve.single.SingleResult, ``results`` the file of kind ``single``."""


def calibrate_camera(capture_set: str | os.PathLike | CaptureSet, camera: str = "rgb",
                     board: Board | str | None = None, options: CameraJobOptions = CameraJobOptions(), *,
                     progress: bool = False, on_note: Callable[[str], None] | None = None) -> CameraCalibration:
    """Calibrate one camera of a capture set (tofcal.solve.single): ``camera`` is any camera
    of the set (``rgb``, ``tof`` or a name from rig.toml [cameras]); a ToF camera is
    calibrated from its IR images."""
    from .capture import read_image
    from .solve.results_io import single_results
    from .solve.single import calibrate_single

    note = notes = _Notes(on_note)

    opt = options
    exclude = tuple(opt.exclude)
    if opt.lens_model not in LENS_MODELS:
        raise UsageError(f"--lens-model must be one of {', '.join(LENS_MODELS)}, got {opt.lens_model!r}")
    if opt.robust not in (None, "huber", "soft_l1"):
        raise UsageError(f"--robust must be huber or soft_l1, got {opt.robust!r}")
    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    names = [c.name for c in cs.rig] or ["rgb", "tof"]
    if camera not in names and not (not cs.named and camera in ("rgb", "tof")):
        raise UsageError(f"--camera must be one of {', '.join(names)}, got {camera!r}")
    spec = next((c for c in cs.rig if c.name == camera), None)
    det_cam = spec.image_stream if spec is not None else ("ir" if camera == "tof" else "rgb")
    if det_cam not in cs.folders:
        raise InputError(f"{cs.root}: no {det_cam}/ folder: nothing to calibrate for --camera {camera}")
    brd = board if isinstance(board, Board) else board_for(board, cs.root)
    folder = cs.folders[det_cam]
    stems = cs.stems(det_cam)
    if not stems:
        raise InputError(f"{folder}: no images to calibrate --camera {camera} with")
    unknown = [e for e in exclude if e not in stems]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {folder}")
    if opt.detections is None:
        note(f"detecting the board in {folder}")
    ds = detections_for(cs, brd, opt.detections, [det_cam], progress=progress, jobs=opt.jobs)
    check_image_sizes({s: ds.get(s, det_cam) for s in stems if s not in exclude}, f"{folder.name}/")
    obj_all = brd.object_points()
    obj, img, dets, size = [], [], [], None
    for stem in stems:
        d = ds.get(stem, det_cam)
        dets.append(d)
        if d is not None and d.found and d.n_points:
            obj.append(obj_all[d.ids])
            img.append(d.points_px)
            size = size or tuple(d.image_size)
        else:
            obj.append(obj_all[:0])
            img.append(obj_all[:0, :2])
            if stem not in exclude:
                why = "no detection in the cache" if d is None else (d.error or "board not found")
                note(f"{stem}: board not detected ({why})")
    if size is None or size == (0, 0):
        v = next(v for v in cs.views if v.stem in stems)
        im = read_image(v.path(det_cam))
        size = (im.shape[1], im.shape[0])
    note(f"calibrating {camera}: {sum(len(o) > 0 for o in obj)} of {len(stems)} views with the board")
    try:
        res = calibrate_single(obj, img, size, view_names=stems, lens_model=opt.lens_model, fix_k3=opt.fix_k3,
                               fix_tangential=opt.fix_tangential, fix_aspect=opt.fix_aspect, robust=opt.robust,
                               reject_outliers=opt.reject_outliers, exclude=list(exclude), name=camera)
    except SolveError as e:
        raise _in(folder, e) from None
    options_d = {"camera": camera, "lens_model": opt.lens_model, "fix_k3": opt.fix_k3,
                 "fix_tangential": opt.fix_tangential, "fix_aspect": opt.fix_aspect, "robust": opt.robust,
                 "reject_outliers": opt.reject_outliers, "exclude": list(exclude), "detections": opt.detections}
    inputs = [v.path(det_cam) for v in cs.views if v.stem in stems and v.path(det_cam) is not None]
    d = single_results(res, brd, cs.root, dets, options_d, camera_key=camera, inputs=inputs)
    return CameraCalibration(res, d, cs, ds, list(notes), list(res.warnings))
