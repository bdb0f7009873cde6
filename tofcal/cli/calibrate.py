"""`tofcal calibrate single|stereo|rig`: thin wrappers over tofcal.solve.single,
tofcal.solve.stereo and tofcal.calibrate.calibrate_rig (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

# the validation and self-check options of the joint solves (calibrate stereo and rig)
_HOLDOUT = typer.Option(0, "--holdout", min=0, metavar="K",
                        help="Leave K views (spread over the set, deterministic) out of the solve and "
                             "validate on them (tofcal validate's transfer errors, stored and printed).")
_FOLDS = typer.Option(0, "--folds", min=0, metavar="K",
                      help="K-fold cross-validation: K more solves, each validated on the fold it left "
                           "out; the result is the solve on every view.")
_NO_SELF_CHECKS = typer.Option(False, "--no-self-checks",
                               help="Skip the self-checks after the joint solve (each camera alone "
                                    "vs joint, views whose cameras disagree left out, depth trends, "
                                    "z vs radial).")
_STRICT = typer.Option(False, "--strict", help="Exit 3 when a self-check fires (the file is "
                       "still written, with its warnings).")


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
                                        help="scale_offset, offset, scale_offset_quadratic, scale_offset_wiggle, "
                                             "scale_offset_pixel, scale_pixel_offset, scale_pixel_offset_wiggle, or auto "
                                             "(each cross-validated, "
                                             "the simplest with the smallest held-out errors kept; docs/stereo.md)."),
        fix_k3: bool = typer.Option(False, "--fix-k3", help="Hold k3 at 0 in the OpenCV-model cameras."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="detections.json from `tofcal detect`."),
        exclude: list[str] = typer.Option([], "--exclude", help="View stem to leave out (repeatable)."),
        holdout: int = _HOLDOUT,
        folds: int = _FOLDS,
        no_self_checks: bool = _NO_SELF_CHECKS,
        strict: bool = _STRICT,
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        calibrate_rig_cli(capture_set, board=board, output=output, reference=reference, no_depth=no_depth,
                          prior=list(prior), fix_intrinsics=fix_intrinsics, lens_model=list(lens_model),
                          weights=weights, depth_kind=depth_kind, depth_samples=depth_samples,
                          depth_model=depth_model, fix_k3=fix_k3, detections=detections, exclude=list(exclude),
                          holdout=holdout, folds=folds, self_checks=not no_self_checks, strict=strict,
                          force=force, json_out=json_out)


def calibrate_rig_cli(capture_set, *, board, output, reference=None, no_depth=False, prior=(),
                      fix_intrinsics=False, lens_model=(), weights=None, depth_kind=None, depth_samples=500,
                      depth_model="scale_offset", fix_k3=False, detections=None, exclude=(), holdout=0, folds=0,
                      self_checks=True, strict=False, force=False, json_out=False) -> dict:
    """Parse, call tofcal.calibrate.calibrate_rig, write calib.json, print the summary."""
    from ..calibrate import RigJobOptions, calibrate_rig, parse_camera_values, parse_weights

    def job(cs, brd, progress):
        names = [c.name for c in cs.rig]
        keys = names + [f"{c.name}.depth" for c in cs.rig if c.kind == "tof"]
        opts = RigJobOptions(reference=reference, use_depth=not no_depth, priors=tuple(prior),
                             fix_intrinsics=fix_intrinsics,
                             lens_models=parse_camera_values(lens_model, "--lens-model", names),
                             depth_kind=depth_kind, depth_model=depth_model, depth_samples=depth_samples,
                             fix_k3=fix_k3, weights=parse_weights(weights, keys), exclude=tuple(exclude),
                             detections=str(detections) if detections else None, holdout=holdout, folds=folds,
                             self_checks=self_checks)
        return calibrate_rig(cs, brd, opts, progress=progress, on_note=_note)

    return _run_job(capture_set, board, output, force, job, lambda d: _print_rig_summary(d, json_out=json_out),
                    strict=strict)


def _run_job(capture_set, board, output, force: bool, job, show, check=None, *, strict: bool = False) -> dict:
    """The CLI of a calibration job: refuse a bad output path before any work, load the set
    and the board, warn about loading problems, run ``job(cs, board, progress)``, warn its
    solver warnings, write the results file atomically, ``show`` it, say what was written.
    ``check(cs)``: option checks that need the loaded set, before the board is looked up."""
    from ..capture import load_capture_set
    from ..formats.results import check_output_file, write_results
    from ._common import board_from_option, check_not_inputs, show_progress, warn, wrote

    capture_set, output = Path(capture_set), Path(output)
    check_output_file(output, force=force)
    cs = load_capture_set(capture_set)
    if check is not None:
        check(cs)
    brd = board_from_option(board, capture_set)
    check_not_inputs([output], cs)
    for p in cs.problems:
        warn(p)
    result = job(cs, brd, show_progress())
    for m in result.warnings:
        warn(m)
    write_results(output, result.results, force=True)
    show(result.results)
    wrote(output)
    fired = (result.results.get("checks") or {}).get("warnings") or []
    if strict and fired:
        from ..errors import GateFailed

        raise GateFailed(f"{output}: {len(fired)} self-check{'s' if len(fired) > 1 else ''} fired (--strict); "
                         f"the file is written with them")
    return result.results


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
    if "validation" in d:
        summary["validation"] = d["validation"]
    if d.get("checks"):
        summary["checks"] = {k: d["checks"][k] for k in ("warnings", "excluded_views") if k in d["checks"]}
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
        return
    _print_validation(d)
    t = Table(title=f"tofcal calibrate rig: intrinsics (reference {ref})")
    for col in ("camera", "model", "fx", "fy", "cx", "cy", "rms px", "views"):
        t.add_column(col, justify="left" if col in ("camera", "model") else "right")
    for name, c in d["cameras"].items():
        K, s = c["K"], c["std"]
        t.add_row(name, f"{c['kind']} {c['lens_model']}",
                  *(f"{v:.2f}+-{e:.2f}" for v, e in ((K[0][0], s["fx"]), (K[1][1], s["fy"]), (K[0][2], s["cx"]),
                                                     (K[1][2], s["cy"]))),
                  "" if c["rms_px"] != c["rms_px"] else f"{c['rms_px']:.4f}", str(c["n_views"]))
    out.print(t)
    t = Table(title=f"extrinsics: X_{ref} = R X_cam + t")
    for col in ("camera", "t_x mm", "t_y mm", "t_z mm", "rotation deg"):
        t.add_column(col, justify="left" if col == "camera" else "right")
    for name, c in d["cameras"].items():
        if name == ref:
            continue
        e = c["extrinsics"]
        rot = float(np.degrees(np.linalg.norm(e["rvec"])))
        t.add_row(name, *(f"{v:.3f}+-{sd:.3f}" for v, sd in zip(e["t_mm"], e["std_t_mm"])),
                  f"{rot:.4f}+-{e['std_rotation_deg']:.4f}")
    out.print(t)
    for name, c in d["cameras"].items():
        dm = c.get("depth_model")
        if not dm:
            continue
        if not dm.get("estimated", True):
            out.print(f"{name} depth model: not estimated (no depth residuals): identity")
            continue
        pn = [k for k in dm if k in (dm.get("std") or {})]
        rng = dm.get("valid_range_mm")
        out.print(f"{name} depth model {dm['kind']}: " + ", ".join(f"{k} {dm[k]:.6g} +- {dm['std'][k]:.2g}" for k in pn)
                  + (f"; valid {rng[0]:.0f}-{rng[1]:.0f} mm" if rng else "")
                  + (f"; residual rms {d['rig_stats']['depth_residual_mm'][name]:.3f} mm"
                     if name in d["rig_stats"]["depth_residual_mm"] else ""))


def _print_validation(d: dict) -> None:
    """The held-out validation of --holdout / --folds (summaries only)."""
    if not d.get("validation"):
        return
    from ..report.tables import print_tables, validation_tables
    from ._common import out

    print_tables(out, validation_tables(d["validation"], per_view=False))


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
                                        help="scale_offset, offset, scale_offset_quadratic, scale_offset_wiggle, "
                                             "scale_offset_pixel, scale_pixel_offset, scale_pixel_offset_wiggle, or auto "
                                             "(each cross-validated, "
                                             "the simplest with the smallest held-out errors kept; docs/stereo.md)."),
        fix_k3: bool = typer.Option(False, "--fix-k3", help="Hold k3 at 0 in both cameras."),
        pitch_match: bool = typer.Option(False, "--pitch-match",
                                         help="Detect RGB corners on an image rescaled to the ToF pixel pitch."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="detections.json from `tofcal detect`."),
        exclude: list[str] = typer.Option([], "--exclude", help="View stem to leave out (repeatable)."),
        holdout: int = _HOLDOUT,
        folds: int = _FOLDS,
        no_self_checks: bool = _NO_SELF_CHECKS,
        strict: bool = _STRICT,
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        calibrate_stereo_cli(capture_set, board=board, output=output, no_depth=no_depth,
                             fix_intrinsics=fix_intrinsics, prior=prior, weights=weights,
                             depth_kind=depth_kind, depth_samples=depth_samples, depth_model=depth_model,
                             fix_k3=fix_k3, pitch_match=pitch_match, detections=detections,
                             exclude=list(exclude), holdout=holdout, folds=folds,
                             self_checks=not no_self_checks, strict=strict, force=force, json_out=json_out)


def _note(msg: str) -> None:
    """A library job's message: warnings (``warning: ...``) via warn, the rest via info."""
    from ._common import info, warn

    if msg.startswith("warning: "):
        warn(msg[len("warning: "):])
    else:
        info(msg)


def calibrate_stereo_cli(capture_set, *, board, output, no_depth=False, fix_intrinsics=False, prior=None,
                         weights=None, depth_kind=None, depth_samples=500, depth_model="scale_offset",
                         fix_k3=False, pitch_match=False, detections=None, exclude=(), holdout=0, folds=0,
                         self_checks=True, strict=False, force=False, json_out=False) -> dict:
    """Parse, call tofcal.calibrate.calibrate_pair, write calib.json, print the summary."""
    from ..calibrate import PairJobOptions, calibrate_pair, parse_weights

    w = parse_weights(weights, ("rgb", "tof", "depth"))  # a usage error before any work
    opts = PairJobOptions(use_depth=not no_depth, priors=tuple(str(p) for p in prior or ()),
                          fix_intrinsics=fix_intrinsics, weights=w, depth_kind=depth_kind,
                          depth_samples=depth_samples, depth_model=depth_model, fix_k3=fix_k3,
                          pitch_match=pitch_match, exclude=tuple(exclude),
                          detections=str(detections) if detections else None, holdout=holdout, folds=folds,
                          self_checks=self_checks)
    return _run_job(capture_set, board, output, force,
                    lambda cs, brd, progress: calibrate_pair(cs, brd, opts, progress=progress, on_note=_note),
                    lambda d: _print_stereo_summary(d, json_out=json_out), strict=strict)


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
    if "validation" in d:
        summary["validation"] = d["validation"]
    if d.get("checks"):
        summary["checks"] = {k: d["checks"][k] for k in ("warnings", "excluded_views") if k in d["checks"]}
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
        return
    _print_validation(d)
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
    from ..depth_model import depth_param_names

    names = depth_param_names(dm)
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
    """Parse, call tofcal.calibrate.calibrate_camera, write calib.json, print the tables."""
    from ..calibrate import CameraJobOptions, calibrate_camera
    from ..camera import LENS_MODELS
    from ..errors import InputError, UsageError

    if lens_model not in LENS_MODELS:
        raise UsageError(f"--lens-model must be one of {', '.join(LENS_MODELS)}, got {lens_model!r}")
    if robust not in (None, "huber", "soft_l1"):
        raise UsageError(f"--robust must be huber or soft_l1, got {robust!r}")

    def check(cs):
        names = [c.name for c in cs.rig] if cs.named else ["rgb", "tof"]
        if camera not in names:
            raise UsageError(f"--camera must be {' or '.join(names)}, got {camera!r}")
        spec = next((c for c in cs.rig if c.name == camera), None)
        det_cam = spec.image_stream if spec is not None else ("ir" if camera == "tof" else "rgb")
        if det_cam not in cs.folders:
            raise InputError(f"{capture_set}: no {det_cam}/ folder: nothing to calibrate for --camera {camera}")

    def show(d):
        if json_out:
            from ..formats.results import dumps
            from ._common import out

            out.print(dumps(d["cameras"][camera]), markup=False, end="")
        else:
            _print_single_summary(d, camera)

    opts = CameraJobOptions(lens_model=lens_model, fix_k3=fix_k3, fix_tangential=fix_tangential,
                            fix_aspect=fix_aspect, robust=robust, reject_outliers=reject_outliers,
                            exclude=tuple(exclude), detections=str(detections) if detections else None)
    return _run_job(capture_set, board, output, force,
                    lambda cs, brd, progress: calibrate_camera(cs, camera, brd, opts, progress=progress, on_note=_note),
                    show, check)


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
