"""`tofcal demo`: synthesize a rig and run the whole pipeline on it, then compare with the truth.

The default rig is ``robot`` (two colour cameras and a low-resolution ToF, calibrated with
``calibrate rig``); ``--rig pair`` runs the RGB-ToF pair through ``calibrate stereo``.

Each stage is run through the same CLI a user types (so the demo exercises exactly what
users run); a stage whose command is not available is reported as skipped, never faked.
"""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import err, info, out, state, wrote


def demo(out_dir: Path, *, board: str, views: int, seed: int, tof_size: str, force: bool, rig: str = "robot",
         scale: float = 1.0) -> dict:
    """Run synth -> capture-check -> detect -> calibrate rig (stereo for the pair) -> report
    into ``out_dir``."""
    from ..errors import InputError, TofcalError, UsageError
    from ..formats.results import read_json, write_json_atomic
    from ..report.truth import compare_to_truth
    from ..report.truth_rig import compare_rig_to_truth
    from . import main

    if rig not in ("pair", "robot", "phone"):
        raise UsageError(f"--rig must be pair, robot or phone, got {rig!r}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if not out_dir.exists():
        from ..formats.results import check_output_file

        check_output_file(out_dir / "demo-summary.json")  # a parent that is a file, ...
    if out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise InputError(f"{out_dir}: exists and is not empty (use --force to replace the demo there)")
    if force and out_dir.exists() and any(out_dir.iterdir()):
        if not (out_dir / "demo-summary.json").is_file() and not (out_dir / "set" / "truth.json").is_file():
            raise InputError(f"{out_dir}: not a tofcal demo folder; refusing to replace it even with --force")
        import shutil

        shutil.rmtree(out_dir)
    set_dir, calib, report_dir = out_dir / "set", out_dir / "calib.json", out_dir / "report"
    detections = out_dir / "detections.json"
    quiet = ["--quiet"]  # stage chatter off; the demo says what runs and what was written
    rig_args = ["--tof-size", tof_size] if rig == "pair" else ["--rig", rig, "--scale", str(scale)]
    if rig != "pair" and scale < 1.0:
        rig_args += ["--border-margin", "5" if rig == "robot" else "2"]
    solve = ("calibrate stereo", ["calibrate", "stereo"]) if rig == "pair" else ("calibrate rig", ["calibrate", "rig"])
    stages = [
        ("synth", ["synth", str(set_dir), "--board", board, "--views", str(views), "--seed", str(seed), *rig_args],
         set_dir / "truth.json"),
        ("capture-check", ["capture-check", str(set_dir), "--board", board, "--json",
                           str(out_dir / "capture-check.json")], out_dir / "capture-check.json"),
        ("detect", ["detect", str(set_dir), "--board", board, "-o", str(detections)], detections),
        (solve[0], [*solve[1], str(set_dir), "--board", board, "-o", str(calib), "--detections", str(detections)],
         calib),
        ("report", ["report", str(calib), "-o", str(report_dir)], report_dir / "report.html"),
    ]
    import contextlib

    from rich.markup import escape

    results: dict = {"stages": {}, "paths": {}}
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "demo.log"
    results["paths"]["log"] = str(log_path)
    for name, args, product in stages:
        info(f"[bold]demo:[/bold] tofcal {escape(' '.join(args))}", markup=True)
        # each stage's tables go to demo.log; the demo prints only its own summary
        with open(log_path, "a", encoding="utf-8") as log, contextlib.redirect_stdout(log):
            print(f"$ tofcal {' '.join(args)}", flush=True)
            saved = (state.quiet, state.debug)
            try:
                code = main([*quiet, *args])
            finally:  # a stage's --quiet must not silence the demo's own lines
                state.quiet, state.debug = saved
            print(f"(exit {code})\n", flush=True)
        if code == 0 or (name == "capture-check" and code == 3 and product.exists()):
            results["stages"][name] = "ok" if code == 0 else "ran (verdict FAIL)"
            results["paths"][name] = str(product)
            continue
        results["stages"][name] = f"exit {code}"
        if name == "synth":
            raise TofcalError("demo: synth failed; nothing to calibrate")
    results["rig"] = rig
    if calib.exists():
        compare = compare_to_truth if rig == "pair" else compare_rig_to_truth
        results["truth_comparison"] = compare(read_json(calib), read_json(set_dir / "truth.json"))
    write_json_atomic(out_dir / "demo-summary.json", results)
    return results


def _print_summary(results: dict) -> None:
    from rich.table import Table

    t = Table(title="tofcal demo: pipeline stages")
    t.add_column("stage")
    t.add_column("result")
    t.add_column("wrote")
    for name, status in results["stages"].items():
        t.add_row(name, status if status.startswith(("ok", "ran")) else f"[red]{status}[/red]",
                  results["paths"].get(name, ""))
    out.print(t)
    cmp = results.get("truth_comparison")
    if not cmp:
        out.print("No calibration was produced, so there is nothing to compare with the ground truth.")
        return
    if results.get("rig", "pair") != "pair":
        _print_rig_comparison(cmp)
        return
    t = Table(title="recovered vs ground truth (synthetic rig)")
    t.add_column("quantity")
    t.add_column("error", justify="right")
    for cam, e in cmp["cameras"].items():
        t.add_row(f"{cam} fx / fy", f"{e['fx_pct']:+.4f} % / {e['fy_pct']:+.4f} %")
        t.add_row(f"{cam} cx / cy", f"{e['cx_px']:+.3f} px / {e['cy_px']:+.3f} px")
        if "proj_cov_max_px" in e:
            t.add_row(f"{cam} projection, max over board coverage", f"{e['proj_cov_max_px']:.3f} px")
            t.add_row(f"{cam} projection, max over whole image *", f"{e['proj_max_px']:.3f} px")
        else:
            t.add_row(f"{cam} projection, max over whole image", f"{e['proj_max_px']:.3f} px")
    if "t_err_mm" in cmp:
        t.add_row("ToF->RGB translation", f"{cmp['t_err_mm']:.3f} mm")
        t.add_row("ToF->RGB rotation", f"{cmp['r_err_deg']:.4f} deg")
    if "depth_err_mm" in cmp:
        t.add_row("depth correction, worst 0.5-2.5 m", f"{cmp['depth_err_mm']:.3f} mm")
    out.print(t)
    if any("proj_cov_max_px" in e for e in cmp["cameras"].values()):
        out.print("* beyond the board's coverage the lens distortion is extrapolated: corners the board "
                  "never reached are not calibrated (capture-check's coverage shows them)")


def _print_rig_comparison(cmp: dict) -> None:
    from rich.table import Table

    ref = cmp["reference"]
    t = Table(title=f"recovered vs ground truth (synthetic rig, reference {ref})")
    for col in ("camera", "fx,fy %", "cx,cy px", "proj px", "t mm", "rot deg", "depth mm"):
        t.add_column(col, justify="left" if col == "camera" else "right")
    for cam, e in cmp["cameras"].items():
        t.add_row(cam, f"{e['fx_pct']:+.3f},{e['fy_pct']:+.3f}", f"{e['cx_px']:+.2f},{e['cy_px']:+.2f}",
                  f"{e['proj_max_px']:.3f}", f"{e['t_err_mm']:.3f}" if "t_err_mm" in e else "ref",
                  f"{e['r_err_deg']:.4f}" if "r_err_deg" in e else "",
                  f"{e['depth_err_mm']:.3f}" if "depth_err_mm" in e else "")
    out.print(t)
    out.print(f"t, rot: the camera's pose to {ref}; proj: max projection difference over the image region the "
              "board covered; depth: worst correction error over the captured distance range")


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo_cmd(
        out_dir: Path = typer.Option(Path("tofcal-demo"), "-o", "--out", help="Folder to write into."),
        board: str = typer.Option("checkerboard:9x6:40", help="Board spec of the synthetic rig."),
        views: int = typer.Option(20, help="Number of synthetic views."),
        seed: int = typer.Option(0, help="Random seed of the synthetic rig."),
        tof_size: str = typer.Option("320x240", help="ToF image size WxH (--rig pair only)."),
        rig: str = typer.Option("robot", "--rig", help="robot (two colour cameras + a 176x144 ToF, calibrate rig), "
                                "phone (main + fisheye ultra-wide + ToF) or pair (RGB + ToF, calibrate stereo)."),
        scale: float = typer.Option(1.0, "--scale", help="robot / phone: image sizes times this."),
        force: bool = typer.Option(False, "--force", help="Replace an existing demo folder."),
    ) -> None:
        """Synthesize a rig and run the whole pipeline on it (capture-check, detect, calibrate, report), then print how close the calibration is to the ground truth."""
        results = demo(out_dir, board=board, views=views, seed=seed, tof_size=tof_size, force=force, rig=rig,
                       scale=scale)
        _print_summary(results)
        for path in (*results["paths"].values(), out_dir / "demo-summary.json"):
            wrote(path)
        bad = [k for k, v in results["stages"].items() if not v.startswith(("ok", "ran"))]
        if bad:
            err.print(f"demo: stages not completed: {', '.join(bad)}", markup=False)
            raise typer.Exit(1)
