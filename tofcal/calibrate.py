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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .board import Board
from .camera import LENS_MODELS
from .capture import CaptureSet, board_for, load_capture_set
from .errors import InputError, SolveError, UsageError
from .priors import load_priors


# --- shared by every calibration job ------------------------------------------------------------
def detections_for(cs: CaptureSet, board: Board, detections: str | os.PathLike | None,
                   streams: Sequence[str], *, progress: bool = False, jobs: int | None = None):
    """The DetectionSet of ``cs``: read from a detections.json (its board must be ``board``;
    its streams must cover ``streams``), else detected now (every stream in ``streams``)."""
    from .detect.stage import DetectionSet, detect_set

    if isinstance(detections, DetectionSet):
        return detections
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
    checks: list[Any] = field(default_factory=list)  # tofcal.check.selfcheck.Finding of the self-checks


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
    if depth_model == "auto":
        return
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
    detections : a detections.json (or a DetectionSet) to reuse instead of detecting.
    holdout / folds : K views held out and validated on / K-fold cross-validation.
    self_checks : the joint solve's self-checks (:func:`self_checked`).
    prior_models : {camera: CameraModel} priors given as models (over ``priors``).
    depth_model ``"auto"``: each registered model cross-validated (:func:`_auto_depth_model`).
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
    detections: Any = None
    jobs: int | None = None
    holdout: int = 0
    folds: int = 0
    self_checks: bool = True
    prior_models: Mapping[str, Any] = field(default_factory=dict)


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
    options.holdout / folds : validate on K held-out views / K-fold (tofcal.check.validate);
    options.self_checks : the joint solve's self-checks (:func:`self_checked`): views whose
    cameras disagree are left out, the rest is stored as warnings (``results["checks"]``).
    Raises InputError / UsageError / SolveError with one-line messages.
    """
    return _dispatch(_calibrate_rig_once, capture_set, board, options, progress, on_note)


def _calibrate_rig_once(capture_set, board, options: RigJobOptions, *, progress: bool = False,
                        on_note: Callable[[str], None] | None = None) -> RigCalibration:
    """One joint solve of :func:`calibrate_rig` (no hold-out, no self-checks)."""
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
    priors.update(opt.prior_models)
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
        "detections": opt.detections if isinstance(opt.detections, str) else None})
    d = rig_results(res, brd, all_views=[v.stem for v in cs.views], provenance=prov)
    d["solve"]["capture_set"] = str(root)
    d["solve"]["excluded_by_user"] = list(opt.exclude)
    return RigCalibration(res, d, cs, ds, list(notes), list(res.warnings))


# --- tofcal calibrate stereo ------------------------------------------------------------------
@dataclass(frozen=True)
class PairJobOptions:
    """What ``tofcal calibrate stereo`` may be told (CLI > rig.toml > these defaults).

    priors : ``--prior`` values ([rgb=|tof=]FILE); fix_intrinsics holds every camera with one.
    weights : {"rgb", "tof", "depth"} -> 1 / sigma. depth_kind : None = rig.toml's.
    pitch_match : detect the RGB corners on images resized to the ToF pixel pitch.
    holdout, folds, self_checks, prior_models, depth_model "auto" : as in RigJobOptions.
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
    detections: Any = None
    jobs: int | None = None
    holdout: int = 0
    folds: int = 0
    self_checks: bool = True
    prior_models: Mapping[str, Any] = field(default_factory=dict)


class PairCalibration(JobResult):
    """The outcome of :func:`calibrate_pair` (a JobResult): ``result`` is the
    tofcal.solve.stereo.StereoResult, ``results`` the file of kind ``stereo``."""


def calibrate_pair(capture_set: str | os.PathLike | CaptureSet, board: Board | str | None = None,
                   options: PairJobOptions = PairJobOptions(), *, progress: bool = False,
                   on_note: Callable[[str], None] | None = None) -> PairCalibration:
    """Calibrate the RGB-ToF pair of a capture set jointly (tofcal.solve.stereo), including
    the registered-depth mode (no ir/: depth registered to the colour camera) and pitch
    matching. Messages go to ``on_note`` (warnings start with ``"warning: "``).
    Hold-out validation and self-checks as in :func:`calibrate_rig`."""
    return _dispatch(_calibrate_pair_once, capture_set, board, options, progress, on_note)


def _calibrate_pair_once(capture_set, board, options: PairJobOptions, *, progress: bool = False,
                         on_note: Callable[[str], None] | None = None) -> PairCalibration:
    """One joint solve of :func:`calibrate_pair` (no hold-out, no self-checks)."""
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
    cams.update(opt.prior_models)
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
        "pitch_match": opt.pitch_match, "detections": opt.detections if isinstance(opt.detections, str) else None,
        "exclude": list(exclude),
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


# --- hold-out validation and the joint solve's self-checks (issue 16) ------------------------
def _image_streams(cs: CaptureSet) -> dict[str, str]:
    """{camera: the stream its corners are detected in} for the cameras with a folder."""
    return {c.name: c.image_stream for c in cs.rig if c.image_stream in cs.folders}


def _dispatch(once, capture_set, board, opt, progress: bool, on_note) -> JobResult:
    """Load, detect once, then one solve, one self-checked solve, or a hold-out / K-fold run."""
    note = _Notes(on_note)
    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    brd = board if isinstance(board, Board) else board_for(board, cs.root)
    if opt.holdout and opt.folds:
        raise UsageError("--holdout and --folds: pass one of them")
    if opt.holdout < 0 or opt.folds < 0:
        raise UsageError("--holdout / --folds must be positive")
    if opt.detections is None:
        note(f"detecting the board in {cs.root}")
    streams = list(dict.fromkeys(_image_streams(cs).values()))
    given = opt.detections
    ds = detections_for(cs, brd, opt.detections, streams, progress=progress, jobs=opt.jobs)
    opt = replace(opt, detections=ds)
    if opt.depth_model == "auto":
        job = _auto_depth_model(once, cs, brd, opt, progress, note)
    elif opt.holdout or opt.folds:
        job = _held_out(once, cs, brd, opt, progress, note)
    elif opt.self_checks:
        job = self_checked(once, cs, brd, opt, progress=progress, on_note=note)
        _store_checks(job)
    else:
        job = once(cs, brd, opt, progress=progress, on_note=note)
    job.notes = list(note)
    if isinstance(job.results.get("provenance"), dict):
        job.results["provenance"]["options"].update({"holdout": opt.holdout, "folds": opt.folds,
                                                     "self_checks": opt.self_checks})
        if isinstance(given, (str, os.PathLike)):
            job.results["provenance"]["options"]["detections"] = str(given)
    return job


def _heldout_per_view(v: dict[str, Any]) -> dict[str, dict[str, float]]:
    """{view: {measure: error}} of a ``validation`` block: each transfer direction's rms (px)
    and each ToF's depth median |error| (mm, board posed from another camera)."""
    out: dict[str, dict[str, float]] = {}
    for r in v.get("transfer_views") or []:
        if r.get("rms_px") is not None and r["rms_px"] > 0:
            out.setdefault(r["view"], {})[f"{r['src']}->{r['dst']}"] = float(r["rms_px"])
    for r in v.get("depth_views") or []:
        if r["src"] != r["tof"] and r.get("median_abs_mm") is not None and r["median_abs_mm"] > 0:
            out.setdefault(r["view"], {})[f"depth {r['tof']} from {r['src']}"] = float(r["median_abs_mm"])
    return out


def _paired_log_diff(a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]) -> tuple[float, float, int]:
    """(mean, standard error, n views) over the held-out views of both of the per-view
    difference mean_m log(a[v][m]) - log(b[v][m]) (the measures both have): how much larger,
    as a log ratio, model a's held-out errors are than b's on the same views."""
    d = []
    for view in sorted(set(a) & set(b)):
        ms = sorted(set(a[view]) & set(b[view]))
        if ms:
            d.append(float(np.mean([np.log(a[view][m]) - np.log(b[view][m]) for m in ms])))
    if not d:
        return float("nan"), float("nan"), 0
    se = float(np.std(d, ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("inf")
    return float(np.mean(d)), se, len(d)


#: ``--depth-model auto``: a model with more parameters is kept only when it lowers the held-out
#: errors by more than this (log ratio, ~5 %) as well as by more than one standard error. The
#: per-view differences share one calibration, so their standard error can be tiny while the
#: gain is immaterial: on rendered sets with a scale-and-offset truth the extra terms moved
#: the held-out errors by up to 2-5 % (measured, issue 16), noise of the flexibility alone.
AUTO_MIN_GAIN = 0.05


def _auto_depth_model(once, cs: CaptureSet, brd: Board, opt, progress: bool, note) -> JobResult:
    """``--depth-model auto``: every registered depth model, each cross-validated (``--folds
    K``, default 4; or ``--holdout K``), compared on the held-out views by their errors there:
    per view, the mean log of its transfer rms (px, each direction) and its depth median
    |error| (mm, board posed from the other camera), so px and mm weigh as relative changes.
    The best model is the one with the smallest mean; the one kept is the simplest (fewest
    parameters) whose paired difference to the best (mean over the views) is within one
    standard error or within :data:`AUTO_MIN_GAIN`. The comparison goes into ``results["depth_model_selection"]``. Chosen by
    held-out error, not by training fit (a model with more terms always fits its own views
    better; and a joint solve can bend the intrinsics to hide a depth error from the depth
    residuals, which the transfer errors then show)."""
    from .depth_model import REGISTRY

    if not opt.use_depth:
        raise UsageError("--depth-model auto needs the depth residuals (not with --no-depth)")
    base = replace(opt, folds=opt.folds or (0 if opt.holdout else 4))
    scores: dict[str, dict[str, Any]] = {}
    jobs: dict[str, JobResult] = {}
    per_view: dict[str, dict[str, dict[str, float]]] = {}
    for name in REGISTRY:
        note(f"--depth-model auto: cross-validating {name}")
        try:
            job = _held_out(once, cs, brd, replace(base, depth_model=name), progress, lambda m: None)
        except SolveError as e:
            scores[name] = {"error": str(e)}
            note(f"--depth-model auto: {name}: {e}")
            continue
        v = job.results.get("validation") or {}
        dep = [s for s in v.get("depth") or [] if not s.get("own_pose")]
        tr = {f"{s['src']}->{s['dst']}": s["median_view_rms_px"] for s in v.get("transfer") or []}
        if not dep:
            raise SolveError("--depth-model auto: no held-out depth error to choose by (no depth maps on the "
                             "held-out views?)")
        score = float(np.median([s["median_abs_mm"] for s in dep]))
        pv = [r["median_abs_mm"] for r in v.get("depth_views") or [] if r["src"] != r["tof"]]
        se = float(np.std(pv) / np.sqrt(len(pv))) if len(pv) > 1 else 0.0
        per_view[name] = _heldout_per_view(v)
        scores[name] = {"heldout_depth_median_abs_mm": score, "heldout_depth_se_mm": se,
                        "heldout_depth_bias_mm": dep[0]["bias_mm"], "heldout_transfer_px": tr,
                        "n_params": REGISTRY[name].n_params, "method": v.get("method")}
        note(f"--depth-model auto: {name}: held-out depth median |error| {score:.2f} mm, transfer "
             + ", ".join(f"{k} {x:.3f} px" for k, x in tr.items()))
        jobs[name] = job
    if not jobs:
        raise SolveError("--depth-model auto: no depth model could be solved: "
                         + "; ".join(f"{k}: {v.get('error')}" for k, v in scores.items()))
    for k in jobs:  # the geometric mean of the held-out errors over views and measures
        logs = [np.log(x) for m in per_view[k].values() for x in m.values()]
        scores[k]["heldout_log_error"] = float(np.mean(logs)) if logs else float("nan")
    best = min(jobs, key=lambda k: (np.nan_to_num(scores[k]["heldout_log_error"], nan=np.inf),
                                    scores[k]["heldout_depth_median_abs_mm"]))
    for k in jobs:
        diff, se, n = _paired_log_diff(per_view[k], per_view[best])
        scores[k].update({"vs_best_log_ratio": diff, "vs_best_se": se, "vs_best_views": n})
    ok = [k for k in jobs if k == best or (np.isfinite(scores[k]["vs_best_log_ratio"]) and scores[k]["vs_best_log_ratio"]
                                          <= max(scores[k]["vs_best_se"], AUTO_MIN_GAIN))]
    name = min(ok, key=lambda k: (scores[k]["n_params"], scores[k]["vs_best_log_ratio"]))
    job = jobs[name]
    gap = scores[name]["vs_best_log_ratio"]
    note(f"--depth-model auto: chose {name} (the simplest whose held-out errors are within one standard error or "
         f"{100 * AUTO_MIN_GAIN:.0f} % of the best, {best}'s: {100 * (np.exp(gap) - 1):+.1f} % +- "
         f"{100 * scores[name]['vs_best_se']:.1f} % over {scores[name]['vs_best_views']} views)" if name != best else
         f"--depth-model auto: chose {name} (the smallest held-out errors; no simpler model within one standard "
         f"error or {100 * AUTO_MIN_GAIN:.0f} %)")
    job.results["depth_model_selection"] = {
        "chosen": name, "best": best,
        "by": "held-out errors per view (mean log of the transfer rms in each direction and of the depth median "
              "|error| from the other camera's pose): the simplest model whose paired difference to the best is "
              f"within one standard error or {AUTO_MIN_GAIN} (log ratio)", "min_gain": AUTO_MIN_GAIN,
        "models": scores}
    if isinstance(job.results.get("provenance"), dict):
        job.results["provenance"]["options"]["depth_model"] = f"auto -> {name}"
    return job


def _single_fits(job: JobResult, brd: Board, streams: Mapping[str, str], stems: Sequence[str], fix_k3: bool,
                 note) -> dict[str, Any]:
    """{camera: SingleResult}: each camera calibrated alone on the views ``stems``."""
    from .solve.single import calibrate_single

    obj_all = brd.object_points()
    out = {}
    for cam, stream in streams.items():
        block = job.results["cameras"].get(cam)
        if block is None:
            continue
        dets = [job.detections.get(s, stream) for s in stems]
        dets = [d for d in dets if d is not None and d.found and d.n_points >= 6]
        if len(dets) < 3:
            continue
        try:
            out[cam] = calibrate_single([obj_all[np.asarray(d.ids, int)] for d in dets],
                                        [np.asarray(d.points_px, float).reshape(-1, 2) for d in dets],
                                        tuple(dets[0].image_size), view_names=[d.view for d in dets],
                                        lens_model=block.get("lens_model", "opencv5"), fix_k3=fix_k3, name=cam)
        except (SolveError, InputError) as e:
            note(f"self-check: no single calibration of {cam} to compare with ({e})")
    return out


def _joint_view_rms(d: dict[str, Any], cams) -> dict[str, dict[str, float]]:
    return {c: {r["view"]: float(r["rms_px"]) for r in d["cameras"][c].get("per_view") or []
                if not r.get("excluded") and r.get("n_points")} for c in cams if c in d["cameras"]}


def _intr(block_or_cam) -> dict[str, float]:
    if isinstance(block_or_cam, dict):
        K = block_or_cam["K"]
        return {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}
    c = block_or_cam
    return {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy}


def _moves(d: dict[str, Any], singles: Mapping[str, Any], n_sigma: float):
    from .check.selfcheck import intrinsics_moves

    joint = {c: _intr(d["cameras"][c]) for c in singles}
    jstd = {c: d["cameras"][c].get("std") or {} for c in singles}
    return intrinsics_moves(joint, jstd, {c: _intr(r.camera) for c, r in singles.items()},
                            {c: r.std for c, r in singles.items()}, n_sigma=n_sigma)


def _depth_arrays(result: Any, cam: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(pixels (N, 2), corrected distance (N,) mm, residual (N,) mm) of every depth sample of
    ToF camera ``cam`` in a StereoResult or RigResult; None without depth residuals."""
    if hasattr(result, "kinds"):  # RigResult
        res, dist, pix = (result.residuals.get(f"{cam}.depth", {}), result.observed.get(f"{cam}.depth", {}),
                          result.depth_pixels.get(cam, {}))
    elif cam == "tof":
        res, dist, pix = result.residuals.get("depth", {}), result.observed.get("depth_distance_mm", {}), \
            result.depth_pixels
    else:
        return None
    views = [v for v in res if v in pix and v in dist and len(pix[v]) == len(res[v])]
    if not views:
        return None
    return (np.concatenate([pix[v] for v in views]), np.concatenate([dist[v] for v in views]),
            np.concatenate([res[v] for v in views]))


def _depth_kind_samples(cs: CaptureSet, ds, brd: Board, cam: str, single, stems, *, per_view: int = 300):
    """(pixels (N, 2), measured (N,), z of the board plane along each ray (N,), |ray| (N,)) of
    the board planes posed from the ToF camera's own IR corners with its single calibration."""
    from .capture import read_depth
    from .check.validate import plane_depth_along_rays
    from .geometry import rays_from_pixels
    from .solve.depth_samples import extract_depth_samples
    from .solve.rig import pnp

    spec = next((c for c in cs.rig if c.name == cam), None)
    if spec is None or spec.streams.get("depth") not in cs.folders:
        return None
    obj = brd.object_points()
    rng = np.random.default_rng(0)
    pix, meas, z, norm = [], [], [], []
    for v in cs.views:
        if v.stem not in stems or v.path(spec.streams["depth"]) is None:
            continue
        d = ds.get(v.stem, spec.image_stream)
        if d is None or not d.found or d.n_points < 6:
            continue
        try:
            R, t = pnp(obj[np.asarray(d.ids, int)], np.asarray(d.points_px, float).reshape(-1, 2), single)
        except SolveError:
            continue
        dm = read_depth(v.path(spec.streams["depth"]), unit_mm=cs.config.depth_unit_mm)
        if (dm.shape[1], dm.shape[0]) != tuple(single.image_size):
            continue
        s = extract_depth_samples(dm, brd, single, R, t, depth_kind="z", view=v.stem, max_samples=per_view,
                                  ransac_threshold_mm=60.0, rng=rng)
        if s.n == 0:
            continue
        pix.append(s.pixels_px)
        meas.append(s.measured_mm)
        z.append(plane_depth_along_rays(s.pixels_px, single, R, t, depth_kind="z"))
        norm.append(np.linalg.norm(rays_from_pixels(s.pixels_px, single), axis=1))
    if not meas:
        return None
    return np.concatenate(pix), np.concatenate(meas), np.concatenate(z), np.concatenate(norm)


def self_checked(once, cs: CaptureSet, brd: Board, opt, *, progress: bool = False, on_note=None,
                 n_sigma: float = 5.0, noise_ratio: float = 2.0, max_excluded: float = 0.2) -> JobResult:
    """A joint solve (``once(cs, brd, opt, ...)``) that checks itself (tofcal.check.selfcheck):
    views whose cameras disagree with each other while each agrees with its own calibration
    are named and left out (re-solved without them; at most ``max_excluded`` of the views),
    then the intrinsics against each camera's single calibration, each camera's noise joint
    vs alone, the depth residual against pixel position and distance, and the depth kind.
    The findings are in ``job.checks`` (:func:`_store_checks` writes them into the results)."""
    from .check.selfcheck import (Finding, depth_kind_fits, depth_trend, disagreeing_views, fit_depth_model,
                                  noise_ratios)
    from .depth_model import get_model, normalized_pixel

    note = on_note or (lambda m: None)
    job = once(cs, brd, opt, progress=progress, on_note=on_note)
    streams = _image_streams(cs)
    stems = [v.stem for v in cs.views if v.stem not in opt.exclude]
    singles = _single_fits(job, brd, streams, stems, opt.fix_k3, note)
    single_rms = {c: {r["view"]: float(r["rms_px"]) for r in s.per_view if not r["excluded"] and r["n_points"]}
                  for c, s in singles.items()}
    findings: list[Finding] = []
    excluded: dict[str, str] = {}
    first = job
    limit = max(1, int(max_excluded * len(stems)))
    for _ in range(3):
        if len(singles) < 2:
            break
        fv = [f for f in disagreeing_views(_joint_view_rms(job.results, singles), single_rms)
              if f.values["view"] not in excluded and f.values["exclude"]][:max(0, limit - len(excluded))]
        if not fv:
            break
        for f in fv:
            excluded[f.values["view"]] = f.message
            findings.append(f)
        note(f"self-check: the cameras disagree on view{'s' if len(excluded) > 1 else ''} {', '.join(excluded)} "
             f"(warnings below); solving again without {'them' if len(excluded) > 1 else 'it'}")
        job = once(cs, brd, replace(opt, exclude=tuple(opt.exclude) + tuple(excluded)), progress=False)
    d = job.results
    if len(singles) >= 2:  # borderline views: named, kept
        findings += [f for f in disagreeing_views(_joint_view_rms(d, singles), single_rms)
                     if not f.values["exclude"]]

    # intrinsics: joint vs alone (and, after leaving views out, whether the move went away)
    moves = _moves(d, singles, n_sigma)
    if excluded:
        before = {(f.camera, f.values["parameter"]): f for f in _moves(first.results, singles, n_sigma)}
        after = {(f.camera, f.values["parameter"]): f for f in moves}
        gone = ", ".join(excluded)
        for key, f in before.items():
            if key in after:
                a = after[key]
                a.message += (f" (with view{'s' if len(excluded) > 1 else ''} {gone} in: {f.values['diff']:+.2f} px, "
                              f"{f.values['n_sigma']:.1f} standard errors: the move stays without them)")
            else:
                cam, p = key
                now = _intr(d["cameras"][cam])[p] - _intr(singles[cam].camera)[p]
                se = f.values["single_std"]
                findings.append(Finding(
                    "intrinsics_move_gone",
                    f"{cam} {p}: the {f.values['diff']:+.2f} px move ({f.values['n_sigma']:.1f} standard errors) "
                    f"with view{'s' if len(excluded) > 1 else ''} {gone} in the joint solve goes away without them "
                    f"(now {now:+.2f} px, {abs(now) / se:.1f} standard errors)", cam,
                    {"parameter": p, "diff_with": f.values["diff"], "diff_without": now, "level": "info"}))
    findings += moves

    # noise joint vs alone
    jrms = _joint_view_rms(d, singles)
    worst = {c: sorted(v, key=lambda k: -v[k])[:3] for c, v in jrms.items()}
    findings += noise_ratios({c: d["cameras"][c].get("sigma_px") for c in singles},
                             {c: s.sigma_px for c, s in singles.items()}, ratio=noise_ratio, worst_views=worst)

    # depth: residual vs pixel position and distance; z vs radial
    for cam in [c for c, b in d["cameras"].items() if b.get("kind", "tof" if c == "tof" else "color") == "tof"]:
        block = d["cameras"][cam]
        arr = _depth_arrays(job.result, cam)
        if arr is not None and block.get("image_size"):
            findings += depth_trend(*arr, tuple(block["image_size"]), camera=cam)
        if cam in singles:
            dm = block.get("depth_model") or d.get("depth_model") or {}
            model = get_model(dm.get("kind") or "scale_offset")
            samples = _depth_kind_samples(cs, job.detections, brd, cam, singles[cam].camera,
                                          [s for s in stems if s not in excluded])
            if samples is not None:
                pix, meas, z, norm = samples
                chosen = block.get("depth_kind") or d.get("depth_kind") or "z"
                pix_n = normalized_pixel(pix, tuple(block["image_size"]))
                med, f = depth_kind_fits(meas, z, norm, model, chosen=chosen, camera=cam, pix_n=pix_n)
                findings += f
                d.setdefault("checks", {}).setdefault("depth_kind_median_abs_mm", {})[cam] = med
                # the same planes (the camera's own calibration, no depth in it): what the joint
                # solve may have absorbed into the intrinsics and poses
                true = z * (norm if chosen == "radial" else 1.0)
                _, res = fit_depth_model(model, meas, true, pix_n=pix_n)
                for f in depth_trend(pix, true, res, tuple(block["image_size"]), camera=cam):
                    f.check += "_alone"
                    f.message = (f"with the board planes from the {cam}-only calibration: " + f.message
                                 + "; a joint solve with depth residuals bends the intrinsics to absorb it "
                                   "(compare the intrinsics moves, and --no-depth)")
                    findings.append(f)

    # what the single calibrations said, for the report
    chk = d.setdefault("checks", {})
    chk["single"] = {c: {**_intr(s.camera), "std": {k: float(s.std[k]) for k in ("fx", "fy", "cx", "cy")},
                         "sigma_px": float(s.sigma_px), "rms_px": float(s.rms_px)} for c, s in singles.items()}
    chk["excluded_views"] = dict(excluded)
    for v, why in excluded.items():
        d["solve"].setdefault("excluded", {})[v] = f"self-check: {why}"
        for block in d["cameras"].values():
            for row in block.get("per_view") or []:
                if row.get("view") == v:
                    row["reason"] = "self-check: cameras disagree (unsynchronized?)"
    d["solve"]["excluded_by_self_check"] = list(excluded)
    job.checks = findings
    return job


def _store_checks(job: JobResult) -> None:
    """The self-check findings into the results file (``checks.findings``, and the warnings
    among ``solve.warnings``) and the job's warnings."""
    d = job.results
    chk = d.setdefault("checks", {})
    chk["findings"] = [f.to_dict() for f in job.checks]
    warns = [f"self-check: {f.message}" for f in job.checks if f.values.get("level", "warning") == "warning"]
    infos = [f"self-check: {f.message}" for f in job.checks if f.values.get("level") == "info"]
    chk["warnings"] = warns
    chk["passed"] = not warns
    d["solve"]["warnings"] = list(d["solve"].get("warnings") or []) + warns + infos
    job.warnings = list(job.warnings) + warns + infos


def _held_out(once, cs: CaptureSet, brd: Board, opt, progress: bool, note) -> JobResult:
    """``--holdout K``: solve without K views spread over the set, validate on them; ``--folds
    K``: K solves each without one fold, validated on it (the result is the solve on every
    view, its validation the folds'). The held-out transfer errors go into ``results["validation"]``."""
    from .check.validate import folds as make_folds
    from .check.validate import holdout_views, merge, validate

    ds = opt.detections
    streams = list(dict.fromkeys(_image_streams(cs).values()))

    def n_found(stem):
        return sum(1 for s in streams if (d := ds.get(stem, s)) is not None and d.found and d.n_points >= 6)

    cand = [v.stem for v in cs.views if v.stem not in opt.exclude and n_found(v.stem) >= 2]
    inner = replace(opt, holdout=0, folds=0)

    def solve(o, quiet=False):
        if o.self_checks:
            return self_checked(once, cs, brd, o, progress=progress and not quiet, on_note=None if quiet else note)
        return once(cs, brd, o, progress=progress and not quiet, on_note=None if quiet else note)

    if opt.holdout:
        held = holdout_views(cand, opt.holdout)
        note(f"holding out {len(held)} of {len(cand)} views for validation: {', '.join(held)}")
        job = solve(replace(inner, exclude=tuple(opt.exclude) + tuple(held)))
        val = validate(job.results, cs, board=brd, detections=ds, views=held)
        method = f"holdout {len(held)}"
        job.results["solve"]["held_out"] = held
        _compare_moves(once, cs, brd, inner, job, held, val, note)
    else:
        fl = make_folds(cand, opt.folds)
        note(f"{opt.folds}-fold cross-validation over {len(cand)} views")
        job = solve(inner)
        auto = tuple(job.results["solve"].get("excluded_by_self_check") or ())
        vals = []
        for i, f in enumerate(fl):
            note(f"fold {i + 1} of {len(fl)}: solving without {', '.join(f)}")
            j = once(cs, brd, replace(inner, exclude=tuple(opt.exclude) + auto + tuple(f), self_checks=False))
            vals.append(validate(j.results, cs, board=brd, detections=ds, views=f))
        val = merge(vals)
        method = f"{opt.folds}-fold"
    vd = val.to_dict()
    vd["method"] = method
    job.results["validation"] = vd
    for s in val.transfer:
        note(f"held-out ({method}) {s['src']} -> {s['dst']}: rms {s['rms_px']:.3f} px, median {s['median_px']:.3f} px "
             f"over {s['n_views']} views (worst {s['worst_view']}: {s['worst_rms_px']:.2f} px)")
    for s in val.depth:
        note(f"held-out ({method}) depth {s['tof']} from the {s['src']} pose: median |res| {s['median_abs_mm']:.2f} mm, "
             f"bias {s['bias_mm']:+.2f} mm")
    if opt.self_checks:
        _store_checks(job)
    return job


def _compare_moves(once, cs, brd, inner, job: JobResult, held, val, note) -> None:
    """For each camera whose intrinsics moved (a self-check), solve again with them held at
    its single calibration and say whether held-out transfer is better or worse with the move."""
    from .check.validate import validate

    moved = list(dict.fromkeys(f.camera for f in job.checks if f.check == "intrinsics_moved"))
    if not moved:
        return
    singles = _single_fits(job, brd, _image_streams(cs), [v.stem for v in cs.views if v.stem not in held
                                                          and v.stem not in inner.exclude], inner.fix_k3, note)
    excl = tuple(inner.exclude) + tuple(held) + tuple(job.results["solve"].get("excluded_by_self_check") or ())

    def score(v):
        t = [s["rms_px"] for s in v.transfer]
        dd = [s["median_abs_mm"] for s in v.depth if not s.get("own_pose")]
        return t, dd

    for cam in moved:
        if cam not in singles:
            continue
        try:
            alt = once(cs, brd, replace(inner, exclude=excl, prior_models={cam: singles[cam].camera},
                                        fix_intrinsics=True, self_checks=False))
        except (SolveError, InputError) as e:
            note(f"self-check: could not solve with {cam}'s intrinsics held ({e})")
            continue
        v2 = validate(alt.results, cs, board=brd, detections=job.detections, views=held)
        t1, d1 = score(val)
        t2, d2 = score(v2)
        better = (sum(t1) + sum(d1) / 10.0) < (sum(t2) + sum(d2) / 10.0)  # 10 mm of depth ~ 1 px of transfer
        dirs = ", ".join(f"{s['src']}->{s['dst']}" for s in val.transfer)
        msg = (f"; held-out transfer ({dirs}) {', '.join(f'{x:.3f}' for x in t1)} px"
               + (f", depth {', '.join(f'{x:.2f}' for x in d1)} mm" if d1 else "")
               + f" with the move, {', '.join(f'{x:.3f}' for x in t2)} px"
               + (f", depth {', '.join(f'{x:.2f}' for x in d2)} mm" if d2 else "")
               + f" with {cam}'s intrinsics held at its own calibration: the move makes held-out transfer "
               + ("better" if better else "worse"))
        for f in job.checks:
            if f.check == "intrinsics_moved" and f.camera == cam:
                f.message += msg
                f.values["holdout_better_with_move"] = bool(better)
                break  # once per camera
