"""`tofcal calibrate single|stereo|rig`: thin wrappers over tofcal.solve.single,
tofcal.solve.stereo and tofcal.calibrate.calibrate_rig (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import TofcalError


def register(app: typer.Typer) -> None:
    cal = typer.Typer(help="Calibrate one camera, the RGB-ToF pair, or a rig of named cameras.",
                      no_args_is_help=True)
    app.add_typer(cal, name="calibrate")

    _single_cmd(cal)
    _stereo_cmd(cal)
    _rig_cmd(cal)


# --- tofcal calibrate rig ---------------------------------------------------------------------
def _rig_cmd(cal: typer.Typer) -> None:
    @cal.command("rig", help="Calibrate every camera of a rig jointly: all intrinsics, every camera's pose "
                 "relative to the reference camera, one board pose per view and each ToF camera's depth "
                 "correction in one LM solve (reprojection per camera, depth-to-board-plane per ToF camera; "
                 "docs/rig.md). Cameras come from rig.toml [cameras.<name>] (or rgb/, ir/, depth/).")
    def _cmd(
        capture_set: Path = typer.Argument(..., help="Capture-set folder (camera folders, rig.toml)."),
        board: Optional[str] = typer.Option(None, "--board", "-b", help="Board spec (default: rig.toml)."),
        output: Path = typer.Option(..., "--output", "-o", help="calib.json to write (schema v2, kind rig)."),
        reference: Optional[str] = typer.Option(None, "--reference", help="Reference camera (default: the first "
                                                "colour camera)."),
        no_depth: bool = typer.Option(False, "--no-depth", help="Joint solve without the depth residuals."),
        prior: list[str] = typer.Option([], "--prior", metavar="[CAM=]FILE",
                                        help="Calibration file with starting intrinsics (repeatable; CAM=FILE "
                                             "picks that camera of the file)."),
        fix_intrinsics: bool = typer.Option(False, "--fix-intrinsics",
                                            help="Hold the intrinsics of every camera that has a prior."),
        lens_model: list[str] = typer.Option([], "--lens-model", metavar="CAM=MODEL",
                                             help="Lens model of a camera: opencv5, opencv8 or fisheye "
                                                  "(repeatable; default rig.toml's, else opencv5)."),
        weights: Optional[str] = typer.Option(None, "--weights",
                                              help="Block weights = 1/sigma, e.g. left=30,tof=20,tof.depth=0.5 "
                                                   "(1/px, 1/mm); missing blocks are estimated from the data."),
        depth_kind: Optional[str] = typer.Option(None, "--depth-kind", help="z or radial (default: rig.toml)."),
        depth_samples: int = typer.Option(500, "--depth-samples", min=10, help="Depth pixels per view."),
        depth_model: str = typer.Option("scale_offset", "--depth-model",
                                        help="scale_offset, offset or scale_offset_quadratic."),
        fix_k3: bool = typer.Option(False, "--fix-k3", help="Hold k3 at 0 in the OpenCV-model cameras."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="detections.json from `tofcal detect`."),
        exclude: list[str] = typer.Option([], "--exclude", help="View stem to leave out (repeatable)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        calibrate_rig_cli(capture_set, board=board, output=output, reference=reference, no_depth=no_depth,
                          prior=list(prior), fix_intrinsics=fix_intrinsics, lens_model=list(lens_model),
                          weights=weights, depth_kind=depth_kind, depth_samples=depth_samples,
                          depth_model=depth_model, fix_k3=fix_k3, detections=detections, exclude=list(exclude),
                          force=force, json_out=json_out)


def calibrate_rig_cli(capture_set, *, board, output, reference=None, no_depth=False, prior=(),
                      fix_intrinsics=False, lens_model=(), weights=None, depth_kind=None, depth_samples=500,
                      depth_model="scale_offset", fix_k3=False, detections=None, exclude=(), force=False,
                      json_out=False) -> dict:
    """Parse, call tofcal.calibrate.calibrate_rig, write calib.json, print the summary."""
    from ..calibrate import RigJobOptions, calibrate_rig, parse_camera_values, parse_weights
    from ..capture import load_capture_set
    from ..formats.results import check_output_file, write_results
    from ._common import board_from_option, check_not_inputs, info, show_progress, warn, wrote

    capture_set, output = Path(capture_set), Path(output)
    check_output_file(output, force=force)
    cs = load_capture_set(capture_set)
    brd = board_from_option(board, capture_set)
    check_not_inputs([output], cs)
    for p in cs.problems:
        warn(p)
    names = [c.name for c in cs.rig]
    keys = names + [f"{c.name}.depth" for c in cs.rig if c.kind == "tof"]
    opts = RigJobOptions(reference=reference, use_depth=not no_depth, priors=tuple(prior),
                         fix_intrinsics=fix_intrinsics, lens_models=parse_camera_values(lens_model, "--lens-model", names),
                         depth_kind=depth_kind, depth_model=depth_model, depth_samples=depth_samples, fix_k3=fix_k3,
                         weights=parse_weights(weights, keys), exclude=tuple(exclude),
                         detections=str(detections) if detections else None)

    def note(msg: str) -> None:
        if msg.startswith("warning: "):
            warn(msg[len("warning: "):])
        else:
            info(msg)

    job = calibrate_rig(cs, brd, opts, progress=show_progress(), on_note=note)
    for m in job.warnings:
        warn(m)
    write_results(output, job.results, force=True)
    _print_rig_summary(job.results, json_out=json_out)
    wrote(output)
    return job.results


def _print_rig_summary(d: dict, *, json_out: bool) -> None:
    import json

    import numpy as np

    from rich.table import Table

    from ._common import out

    ref = d["rig"]["reference"]
    summary = {"reference": ref, "cameras": {}, "rig_stats": d["rig_stats"], "sigmas": d["solve"]["sigmas"]}
    for name, c in d["cameras"].items():
        e = c["extrinsics"]
        summary["cameras"][name] = {"kind": c["kind"], "lens_model": c["lens_model"], "K": c["K"], "dist": c["dist"],
                                    "std": c["std"], "rms_px": c["rms_px"], "n_views": c["n_views"],
                                    "t_mm": e["t_mm"], "std_t_mm": e.get("std_t_mm"),
                                    "rotation_deg": float(np.degrees(np.linalg.norm(e["rvec"]))),
                                    "std_rotation_deg": e.get("std_rotation_deg")}
        if "depth_model" in c:
            summary["cameras"][name]["depth_model"] = c["depth_model"]
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
        return
    t = Table(title=f"tofcal calibrate rig (reference {ref})")
    for col, j in (("camera", "left"), ("model", "left"), ("fx, fy (px)", "right"), ("cx, cy (px)", "right"),
                   ("rms px", "right"), ("views", "right"), (f"t to {ref} (mm)", "right"), ("rot (deg)", "right")):
        t.add_column(col, justify=j)
    for name, c in d["cameras"].items():
        K, s, e = c["K"], c["std"], c["extrinsics"]
        rot = float(np.degrees(np.linalg.norm(e["rvec"])))
        ext = ("reference", "") if name == ref else (
            ", ".join(f"{x:.2f}" for x in e["t_mm"]) + f" +- {max(e['std_t_mm']):.2f}",
            f"{rot:.3f} +- {e['std_rotation_deg']:.3f}")
        t.add_row(name, f"{c['kind']} {c['lens_model']}", f"{K[0][0]:.2f}, {K[1][1]:.2f} +- {max(s['fx'], s['fy']):.2f}",
                  f"{K[0][2]:.2f}, {K[1][2]:.2f} +- {max(s['cx'], s['cy']):.2f}",
                  "" if c["rms_px"] != c["rms_px"] else f"{c['rms_px']:.4f}", str(c["n_views"]), *ext)
    out.print(t)
    for name, c in d["cameras"].items():
        dm = c.get("depth_model")
        if not dm:
            continue
        if not dm.get("estimated", True):
            out.print(f"{name} depth model: not estimated (no depth residuals): identity")
            continue
        pn = [k for k in dm if k not in ("kind", "std", "valid_range_mm", "estimated")]
        rng = dm.get("valid_range_mm")
        out.print(f"{name} depth model {dm['kind']}: " + ", ".join(f"{k} {dm[k]:.6g} +- {dm['std'][k]:.2g}" for k in pn)
                  + (f"; valid {rng[0]:.0f}-{rng[1]:.0f} mm" if rng else "")
                  + (f"; residual rms {d['rig_stats']['depth_residual_mm'][name]:.3f} mm"
                     if name in d["rig_stats"]["depth_residual_mm"] else ""))


# --- tofcal calibrate stereo (the stereo helper's part of this file) -------------------------
def _stereo_cmd(cal: typer.Typer) -> None:
    @cal.command("stereo", help="Calibrate the RGB-ToF pair jointly: both intrinsics, the ToF->RGB "
                 "extrinsics, one board pose per view and the ToF depth correction in one LM solve "
                 "(RGB + IR reprojection and ToF depth-to-board-plane residuals; docs/stereo.md).")
    def _cmd(
        capture_set: Path = typer.Argument(..., help="Capture-set folder (rgb/, ir/, depth/, rig.toml)."),
        board: Optional[str] = typer.Option(None, "--board", "-b", help="Board spec (default: rig.toml)."),
        output: Path = typer.Option(..., "--output", "-o", help="calib.json to write."),
        no_depth: bool = typer.Option(False, "--no-depth", help="Joint solve without the depth residuals."),
        fix_intrinsics: bool = typer.Option(False, "--fix-intrinsics",
                                            help="Hold the intrinsics of every camera that has a prior (--prior / "
                                                 "rig.toml) fixed; a camera without one is estimated, with a warning."),
        prior: list[str] = typer.Option([], "--prior", metavar="[CAM=]FILE",
                                        help="Calibration file (any format tofcal reads) with starting intrinsics "
                                             "for rgb and/or tof; repeatable (one file per camera). CAM=FILE (rgb= "
                                             "or tof=) takes that camera, or the only camera of a one-camera file."),
        weights: Optional[str] = typer.Option(None, "--weights",
                                              help="Block weights = 1/sigma, e.g. rgb=30,tof=20,depth=0.5 "
                                                   "(1/px, 1/mm); missing blocks are estimated from the data."),
        depth_kind: Optional[str] = typer.Option(None, "--depth-kind", help="z or radial (default: rig.toml)."),
        depth_samples: int = typer.Option(500, "--depth-samples", min=10, help="Depth pixels per view."),
        depth_model: str = typer.Option("scale_offset", "--depth-model",
                                        help="scale_offset, offset or scale_offset_quadratic."),
        fix_k3: bool = typer.Option(False, "--fix-k3", help="Hold k3 at 0 in both cameras."),
        pitch_match: bool = typer.Option(False, "--pitch-match",
                                         help="Detect RGB corners on an image rescaled to the ToF pixel pitch."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="detections.json from `tofcal detect`."),
        exclude: list[str] = typer.Option([], "--exclude", help="View stem to leave out (repeatable)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        calibrate_stereo_cli(capture_set, board=board, output=output, no_depth=no_depth,
                             fix_intrinsics=fix_intrinsics, prior=prior, weights=weights,
                             depth_kind=depth_kind, depth_samples=depth_samples, depth_model=depth_model,
                             fix_k3=fix_k3, pitch_match=pitch_match, detections=detections,
                             exclude=list(exclude), force=force, json_out=json_out)


def _parse_weights(text: str | None) -> dict[str, float]:
    from ..errors import UsageError

    out: dict[str, float] = {}
    if not text:
        return out
    for part in text.split(","):
        key, sep, val = part.partition("=")
        key = key.strip()
        if not sep or key not in ("rgb", "tof", "depth"):
            raise UsageError(f"--weights: expected rgb=..,tof=..,depth=.., got {part!r}")
        try:
            out[key] = float(val)
        except ValueError:
            raise UsageError(f"--weights: {key} must be a number, got {val!r}") from None
        if not out[key] > 0:
            raise UsageError(f"--weights: {key} must be positive, got {val}")
    return out


def _check_image_sizes(dets: dict, label: str) -> None:
    """InputError naming the first file whose image size differs from most of ``label``'s.

    dets : {view stem: Detection or None}; unreadable images (size 0x0) are skipped.
    """
    from collections import Counter

    from ..errors import InputError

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


def _solve_error_in(where, e: TofcalError) -> TofcalError:
    """The same error with the capture set named first (solver messages name views, not folders)."""
    msg = str(e)
    if msg.startswith(str(where)):
        return e
    return type(e)(f"{where}: {msg}")


def _prior_cameras(priors, cfg, root) -> dict:
    """{"rgb"|"tof": CameraModel} from the --prior values ([CAM=]FILE, repeatable) and rig.toml
    [priors.*]; an option overrides rig.toml, two options giving one camera is a UsageError."""
    from ..camera import CameraModel
    from ..errors import InputError, UsageError
    from ..formats import load_any

    def pick(d: dict, name: str, f: Path, where: str) -> CameraModel:
        cams = d.get("cameras", {})
        if name in cams:
            return CameraModel.from_dict(cams[name], name=name)
        if len(cams) == 1:
            return CameraModel.from_dict(next(iter(cams.values())), name=name)
        raise InputError(f"{f}: no camera {name!r} in the prior {where}")

    cams: dict = {}
    for name, entry in (cfg.priors or {}).items():
        if name not in ("rgb", "tof") or not isinstance(entry, dict):
            continue
        if "file" in entry:
            f = Path(entry["file"])
            f = f if f.is_absolute() else root / f
            cams[name] = pick(load_any(f, camera=name), name, f, f"named by rig.toml [priors.{name}]")
        elif "K" in entry:
            cams[name] = CameraModel.from_dict(entry, name=name)
    given: dict[str, Path] = {}
    for text in priors or []:
        text = str(text)
        cam, sep, rest = text.partition("=")
        if sep and cam in ("rgb", "tof"):
            path = Path(rest)
            found = {cam: pick(load_any(path, camera=cam), cam, path, f"given as --prior {text}")}
        else:
            path = Path(text)
            d = load_any(path)
            found = {k: CameraModel.from_dict(v, name=k) for k, v in d.get("cameras", {}).items()
                     if k in ("rgb", "tof")}
            if not found:
                raise InputError(f"{path}: no 'rgb' or 'tof' camera in this calibration (name the camera: "
                                 f"--prior tof={path})")
        for k, m in found.items():
            if k in given:
                raise UsageError(f"--prior: camera {k!r} is in both {given[k]} and {path}; give it once "
                                 f"(--prior {k}=FILE picks one camera of a file)")
            given[k] = path
            cams[k] = m
    return cams


def calibrate_stereo_cli(capture_set, *, board, output, no_depth=False, fix_intrinsics=False, prior=None,
                         weights=None, depth_kind=None, depth_samples=500, depth_model="scale_offset",
                         fix_k3=False, pitch_match=False, detections=None, exclude=(), force=False,
                         json_out=False) -> dict:
    """Parse, load, detect (or reuse detections), solve, write calib.json, print the summary."""
    import numpy as np

    from ..capture import load_capture_set
    from ..errors import InputError, SolveError, UsageError
    from ..formats.results import check_output_file, provenance, write_results
    from ..solve.stereo import calibrate_stereo, results_dict, stereo_views
    from ._common import board_from_option, check_not_inputs, info, show_progress, warn, wrote

    capture_set, output = Path(capture_set), Path(output)
    check_output_file(output, force=force)
    w = _parse_weights(weights)
    cs = load_capture_set(capture_set)
    brd = board_from_option(board, capture_set)
    check_not_inputs([output], cs)
    for p in cs.problems:
        warn(p)
    if depth_kind is not None and depth_kind not in ("z", "radial"):
        raise UsageError(f"--depth-kind must be z or radial, got {depth_kind!r}")
    from ..solve.depth_model import get_model

    try:  # a usage error, like --depth-kind (exit 2), before any work
        get_model(depth_model)
    except InputError as e:
        raise UsageError(f"--depth-model: {e}") from None
    has_depth = "depth" in cs.folders and not no_depth
    kind = depth_kind or cs.config.depth_kind
    if has_depth and depth_kind is None and not cs.config.depth_kind_given:
        where = (f"{capture_set / 'rig.toml'}: [depth] kind not set" if (capture_set / "rig.toml").is_file()
                 else f"{capture_set}: no rig.toml giving the depth kind")
        warn(f"{where}; using z-depth (pass --depth-kind radial "
             f"if the sensor reports radial distance)")
    if "rgb" not in cs.folders:
        raise InputError(f"{capture_set}: no rgb/ folder: stereo calibration needs the colour camera")
    cams = _prior_cameras(prior, cs.config, capture_set)
    if fix_intrinsics and not cams:
        raise UsageError("--fix-intrinsics needs intrinsics: pass --prior FILE or set rig.toml [priors.rgb]/[priors.tof]")
    if fix_intrinsics:
        for name in ("rgb", "tof"):
            if name not in cams and not (name == "tof" and "ir" not in cs.folders):
                warn(f"--fix-intrinsics: no prior for the {name} camera; its intrinsics are estimated "
                     f"(pass --prior {name}=FILE to hold them too)")

    ds = _detections(cs, brd, detections, [c for c in ("rgb", "ir") if c in cs.folders], capture_set)
    pitch_note = None
    kept = [v for v in cs.views if v.stem not in exclude]
    for cam, label in (("rgb", "rgb/"), ("ir", "ir/")):
        dets = {v.stem: ds.get(v.stem, cam) for v in kept}
        _check_image_sizes(dets, label)
        for stem, d in dets.items():
            if d is not None and not d.found:
                info(f"{stem}: {cam} board not detected ({d.error or 'board not found'})")

    views, rgb_size, tof_size, depth_shapes = stereo_views(cs, ds, use_depth=has_depth, exclude=exclude)
    unknown = [e for e in exclude if e not in {v.stem for v in cs.views}]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {capture_set}")
    # no detection says the size: read it from the first image of the folder
    rgb_size = rgb_size or _first_image_size(cs, "rgb", f"{capture_set}/rgb: no images")
    tof_size = tof_size or _first_image_size(
        cs, "ir", f"{capture_set}: no IR images and no depth maps: nothing to calibrate against the RGB camera")
    for path, (dh, dw) in depth_shapes.items():
        if (dw, dh) != tuple(tof_size):
            raise InputError(f"{path}: depth map is {dw}x{dh}, the ToF camera's images are {tof_size[0]}x{tof_size[1]}; "
                             f"remove it or pass --exclude {path.stem}")

    rgb_init, tof_init = cams.get("rgb"), cams.get("tof")
    if pitch_match:
        pitch_note = _pitch_matched_rgb(cs, brd, views, rgb_size, tof_size, rgb_init, tof_init)
        info(pitch_note)
    extr_init = None
    single_std = None  # intrinsics standard errors when they come from a single-camera solve
    registered = "ir" not in cs.folders and has_depth
    if registered and tof_init is None:
        # depth registered to the colour camera (no IR): same intrinsics, extrinsics ~ identity
        if tuple(tof_size) != tuple(rgb_size):
            raise SolveError(f"{capture_set}: no ir/ folder and the depth maps ({tof_size[0]}x{tof_size[1]}) are not "
                             f"the RGB size ({rgb_size[0]}x{rgb_size[1]}): pass the ToF intrinsics with --prior")
        from ..solve.single import calibrate_single

        obj = brd.object_points()
        used = [v for v in views if v.rgb_ids is not None and len(v.rgb_ids) >= 6]
        r = calibrate_single([obj[v.rgb_ids] for v in used], [v.rgb_px for v in used], rgb_size,
                             view_names=[v.view for v in used], fix_k3=fix_k3, name="rgb")
        if rgb_init is None:
            rgb_init, single_std = r.camera, r.std
        tof_init = rgb_init.with_(name="tof")
        extr_init = (np.eye(3), np.zeros(3))
        fix_intrinsics = True  # one camera: its intrinsics come from the corners alone
        for k, why in r.excluded.items():
            warn(f"view {k}: RGB detection not used ({why})")
            for v in views:
                if v.view == k:
                    v.rgb_ids = v.rgb_px = None
        info("no ir/ folder: depth treated as registered to the RGB camera (checking the registration; "
             "RGB intrinsics from the single-camera calibration, held fixed)")
    opts = dict(rgb_size=rgb_size, tof_size=tof_size, rgb_init=rgb_init, tof_init=tof_init,
                fix_rgb_intrinsics=fix_intrinsics and rgb_init is not None,
                fix_tof_intrinsics=fix_intrinsics and tof_init is not None,
                use_depth=has_depth, depth_kind=kind, depth_model=depth_model, weights=w,
                depth_samples=depth_samples, fix_k3=fix_k3, extrinsics_init=extr_init)
    info(f"solving: {len(views)} views, depth residuals {'on' if has_depth else 'off'}")
    try:
        res = calibrate_stereo(views, brd, **opts)
    except (SolveError, InputError) as e:
        raise _solve_error_in(capture_set, e) from None
    for m in res.warnings:
        warn(m)
    inputs = [p for v in cs.views if v.stem not in exclude for p in (v.rgb, v.ir, v.depth)
              if p is not None and (p != v.depth or has_depth)]
    prov = provenance(inputs=inputs, board=brd, options={
        "no_depth": no_depth, "fix_intrinsics": fix_intrinsics, "prior": [str(p) for p in prior] if prior else None,
        "weights": w, "depth_kind": kind, "depth_samples": depth_samples, "depth_model": depth_model,
        "fix_k3": fix_k3, "pitch_match": pitch_match, "detections": str(detections) if detections else None,
        "exclude": list(exclude), "registered_depth": registered, "pitch_note": pitch_note})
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
    write_results(output, d, force=True)
    _print_stereo_summary(d, json_out=json_out)
    wrote(output)
    return d


def _pitch_matched_rgb(cs, brd, views, rgb_size, tof_size, rgb_cam, tof_cam) -> str:
    """Replace the RGB detections by ones made on RGB images resized to the ToF pixel pitch
    (tofcal.pitch), detected exactly as the IR is, mapped back to full-resolution px."""
    from ..capture import read_image
    from ..detect.checkerboard import detect_checkerboard
    from ..errors import SolveError
    from ..pitch import match_pitch
    from ..solve.single import calibrate_single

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
        det = detect_checkerboard(img, brd, camera="ir", view=v.view)
        if det.found:
            v.rgb_ids, v.rgb_px = det.ids, pm.full_from_matched(det.points_px)
            n_found += 1
        else:
            v.rgb_ids = v.rgb_px = None
    return (f"--pitch-match: RGB detected at the ToF pitch (scale {tof_cam.fx / rgb_cam.fx:.4f}) in "
            f"{n_found} of {len(views)} views")


def _print_stereo_summary(d: dict, *, json_out: bool) -> None:
    import json

    import numpy as np
    from rich.table import Table

    from ._common import out

    ext = d["extrinsics"]["tof_to_rgb"]
    dm = d["depth_model"]
    summary = {
        "t_rgb_tof_mm": ext["t_mm"], "t_std_mm": ext["std"]["t_mm"],
        "rotation_deg": float(np.degrees(np.linalg.norm(ext["rvec"]))), "rotation_std_deg": ext["std"]["rotation_deg"],
        "depth_model": dm, "stereo": d["stereo"], "sigmas": d["solve"]["sigmas"],
        "cameras": {k: {"K": c["K"], "dist": c["dist"], "std": c["std"], "rms_px": c["rms_px"]}
                    for k, c in d["cameras"].items()},
    }
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
        return
    t = Table(title="tofcal calibrate stereo")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_column("std", justify="right")
    for k, c in d["cameras"].items():
        K = c["K"]
        s = c["std"]
        t.add_row(f"{k} fx, fy (px)", f"{K[0][0]:.3f}, {K[1][1]:.3f}", f"{s['fx']:.3f}, {s['fy']:.3f}")
        t.add_row(f"{k} cx, cy (px)", f"{K[0][2]:.3f}, {K[1][2]:.3f}", f"{s['cx']:.3f}, {s['cy']:.3f}")
        if c["rms_px"] == c["rms_px"]:  # not NaN: this camera has reprojection residuals
            t.add_row(f"{k} rms / mean (px)", f"{c['rms_px']:.4f} / {c['mean_px']:.4f}", "")
    t.add_row("t_rgb_tof (mm)", ", ".join(f"{x:.3f}" for x in ext["t_mm"]),
              ", ".join(f"{x:.3f}" for x in ext["std"]["t_mm"]))
    t.add_row("rotation (deg)", f"{summary['rotation_deg']:.4f}", f"{ext['std']['rotation_deg']:.4f}")
    names = [k for k in dm if k not in ("kind", "std", "valid_range_mm", "estimated")]
    if dm.get("estimated", True):
        t.add_row(f"depth {dm['kind']}", ", ".join(f"{dm[k]:.6g}" for k in names),
                  ", ".join(f"{dm['std'][k]:.3g}" for k in names) if dm.get("std") else "")
    else:
        t.add_row("depth model", "not estimated (no depth residuals): identity", "")
    if dm.get("valid_range_mm"):
        lo, hi = dm["valid_range_mm"]
        t.add_row("depth valid range (mm)", f"{lo:.0f} - {hi:.0f}", "extrapolation outside")
    st = d["stereo"]
    t.add_row("stereo rms / mean (px)", f"{st['rms_px']:.4f} / {st['mean_px']:.4f}", "")
    if st.get("depth_residual_mm") is not None:
        t.add_row("depth residual rms (mm)", f"{st['depth_residual_mm']:.3f}", "")
    sg = d["solve"]["sigmas"]
    nres = d["solve"]["n_residuals"] or {}
    for key, unit in (("rgb", "px"), ("tof", "px"), ("depth", "mm")):
        if nres.get(key):
            how = "estimated" if key in d["solve"]["weights_estimated"] else "given"
            t.add_row(f"noise sigma {key} ({unit})", f"{sg[key]:.4f}", how)
    out.print(t)


# --- tofcal calibrate single (the single-camera helper's part of this file) ------------------
def _single_cmd(cal: typer.Typer) -> None:
    @cal.command("single", help="Calibrate one camera (RGB, or the ToF camera from its IR images): "
                 "Zhang initialization, then Levenberg-Marquardt over the intrinsics, distortion and "
                 "one board pose per view, with standard errors and outlier rejection "
                 "(docs/calibration.md).")
    def _cmd(
        capture_set: Path = typer.Argument(..., help="Capture-set folder (rgb/, ir/, rig.toml)."),
        camera: str = typer.Option("rgb", "--camera", "-c", help="rgb, or tof (its images are SET/ir/)."),
        board: Optional[str] = typer.Option(None, "--board", "-b", help="Board spec (default: rig.toml)."),
        output: Path = typer.Option(..., "--output", "-o", help="calib.json to write."),
        lens_model: str = typer.Option("opencv5", "--lens-model", help="opencv5 (k1 k2 p1 p2 k3), "
                                       "opencv8 (rational: + k4 k5 k6) or fisheye (cv2.fisheye's "
                                       "equidistant k1 k2 k3 k4, for wide lenses of 120 deg and more)."),
        fix_k3: bool = typer.Option(False, "--fix-k3", help="Hold k3 at 0 (fisheye: k3 and k4)."),
        fix_tangential: bool = typer.Option(False, "--fix-tangential", help="Hold p1, p2 at 0 "
                                            "(fisheye has none)."),
        fix_aspect: bool = typer.Option(False, "--fix-aspect", help="Solve one focal length (fx = fy)."),
        robust: Optional[str] = typer.Option(None, "--robust", help="Robust loss: huber or soft_l1."),
        no_reject: bool = typer.Option(False, "--no-reject", help="Keep every corner and view (no "
                                       "outlier rejection)."),
        exclude: list[str] = typer.Option([], "--exclude", help="View stem to leave out (repeatable)."),
        detections: Optional[Path] = typer.Option(None, "--detections",
                                                  help="detections.json from `tofcal detect` (not detected again)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the camera block (results-format) "
                                      "as JSON instead of the tables."),
    ) -> None:
        calibrate_single_cli(capture_set, camera=camera, board=board, output=output,
                             lens_model=lens_model, fix_k3=fix_k3, fix_tangential=fix_tangential,
                             fix_aspect=fix_aspect, robust=robust, reject_outliers=not no_reject,
                             exclude=list(exclude), detections=detections, force=force,
                             json_out=json_out)


def calibrate_single_cli(capture_set, *, camera="rgb", board=None, output, lens_model="opencv5",
                         fix_k3=False, fix_tangential=False, fix_aspect=False, robust=None,
                         reject_outliers=True, exclude=(), detections=None, force=False,
                         json_out=False) -> dict:
    """Load, detect (or reuse detections), calibrate, write calib.json, print the tables."""
    from ..camera import LENS_MODELS
    from ..capture import load_capture_set, read_image
    from ..errors import InputError, SolveError, UsageError
    from ..formats.results import check_output_file, write_results
    from ..solve.results_io import single_results
    from ..solve.single import calibrate_single
    from ._common import board_from_option, check_not_inputs, info, show_progress, warn, wrote

    capture_set, output = Path(capture_set), Path(output)
    if camera not in ("rgb", "tof"):
        raise UsageError(f"--camera must be rgb or tof, got {camera!r}")
    if lens_model not in LENS_MODELS:
        raise UsageError(f"--lens-model must be one of {', '.join(LENS_MODELS)}, got {lens_model!r}")
    if robust not in (None, "huber", "soft_l1"):
        raise UsageError(f"--robust must be huber or soft_l1, got {robust!r}")
    check_output_file(output, force=force)
    det_cam = "ir" if camera == "tof" else "rgb"
    cs = load_capture_set(capture_set)
    if det_cam not in cs.folders:
        raise InputError(f"{capture_set}: no {det_cam}/ folder: nothing to calibrate for --camera {camera}")
    brd = board_from_option(board, capture_set)
    check_not_inputs([output], cs)
    for p in cs.problems:
        warn(p)
    stems = cs.stems(det_cam)
    if not stems:
        raise InputError(f"{cs.folders[det_cam]}: no images to calibrate --camera {camera} with")
    unknown = [e for e in exclude if e not in stems]
    if unknown:
        raise UsageError(f"--exclude: no view {', '.join(unknown)} in {capture_set / det_cam}")
    ds = _detections(cs, brd, detections, [det_cam], capture_set / det_cam)

    _check_image_sizes({s: ds.get(s, det_cam) for s in stems if s not in exclude}, f"{det_cam}/")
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
                info(f"{stem}: board not detected ({why})")
    if size is None or size == (0, 0):
        v = next(v for v in cs.views if v.stem in stems)
        im = read_image(v.path(det_cam))
        size = (im.shape[1], im.shape[0])
    info(f"calibrating {camera}: {sum(len(o) > 0 for o in obj)} of {len(stems)} views with the board")
    try:
        res = calibrate_single(obj, img, size, view_names=stems, lens_model=lens_model, fix_k3=fix_k3,
                               fix_tangential=fix_tangential, fix_aspect=fix_aspect, robust=robust,
                               reject_outliers=reject_outliers, exclude=list(exclude), name=camera)
    except SolveError as e:
        raise _solve_error_in(cs.folders[det_cam], e) from None
    for m in res.warnings:
        warn(m)
    options = {"camera": camera, "lens_model": lens_model, "fix_k3": fix_k3,
               "fix_tangential": fix_tangential, "fix_aspect": fix_aspect, "robust": robust,
               "reject_outliers": reject_outliers, "exclude": list(exclude),
               "detections": str(detections) if detections else None}
    inputs = [v.path(det_cam) for v in cs.views if v.stem in stems and v.path(det_cam) is not None]
    d = single_results(res, brd, capture_set, dets, options, camera_key=camera, inputs=inputs)
    write_results(output, d, force=force)
    if json_out:
        from ..formats.results import dumps
        from ._common import out

        out.print(dumps(d["cameras"][camera]), markup=False, end="")
    else:
        _print_single_summary(d, camera)
    wrote(output)
    return d


def _print_single_summary(d: dict, camera: str) -> None:
    from rich.table import Table

    from ._common import out

    c = d["cameras"][camera]
    K, s = c["K"], c["std"]
    t = Table(title=f"tofcal calibrate single: {camera} ({c['lens_model']}, "
                    f"{c['image_size'][0]}x{c['image_size'][1]})")
    t.add_column("parameter")
    t.add_column("value +- standard error", justify="right")
    for name, val, se in (("fx", K[0][0], s["fx"]), ("fy", K[1][1], s["fy"]),
                          ("cx", K[0][2], s["cx"]), ("cy", K[1][2], s["cy"])):
        t.add_row(f"{name} (px)", f"{val:.3f} +- {se:.3f}")
    from ..camera import DIST_NAMES

    for name, val, se in zip(DIST_NAMES[c["lens_model"]], c["dist"], s["dist"]):
        t.add_row(name, f"{val:.6f} +- {se:.6f}" if se > 0 else f"{val:.6f} (fixed)")
    t.add_row("RMS error (px, OpenCV)", f"{c['rms_px']:.4f}")
    t.add_row("mean error (px, MATLAB)", f"{c['mean_px']:.4f}")
    t.add_row("views used", f"{c['n_views']} of {len(c['per_view'])} ({c['n_points']} points)")
    out.print(t)
    pv = Table(title="per view")
    pv.add_column("view")
    pv.add_column("points", justify="right")
    pv.add_column("rms px", justify="right")
    pv.add_column("mean px", justify="right")
    pv.add_column("status")
    rejected = d["solve"]["rejected_points"]
    for row in c["per_view"]:
        status = f"EXCLUDED: {row['reason']}" if row["excluded"] else (
            f"{rejected[row['view']]} outliers rejected" if row["view"] in rejected else "ok")
        rms = "" if row["n_points"] == 0 else f"{row['rms_px']:.4f}"
        mean = "" if row["n_points"] == 0 else f"{row['mean_px']:.4f}"
        pv.add_row(row["view"], str(row["n_points"]), rms, mean, status)
    out.print(pv)


def _detections(cs, brd, detections, cameras, where):
    """The DetectionSet from a detections.json (its board must be ``brd``), else detect now."""
    from ..errors import InputError
    from ._common import info, show_progress

    if detections is not None:
        from ..detect.stage import DetectionSet

        ds = DetectionSet.load(detections)
        if ds.board.spec != brd.spec:
            raise InputError(f"{detections}: detections are for board {ds.board.spec}, not {brd.spec}")
        return ds
    from ..detect.stage import detect_set

    info(f"detecting the board in {where}")
    return detect_set(cs, brd, cameras=cameras, progress=show_progress())


def _first_image_size(cs, camera: str, missing: str) -> tuple[int, int]:
    """(width, height) of the first ``camera`` image of the set; InputError ``missing`` if none."""
    from ..capture import image_size_of, read_image
    from ..errors import InputError

    first = next((v.path(camera) for v in cs.views if v.path(camera) is not None), None)
    if first is None:
        raise InputError(missing)
    return image_size_of(read_image(first))
