"""`tofcal refine`: a thin wrapper over tofcal.refine.job.refine_set (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("refine", help="Refine a floating (OIS) camera for every shot from the scene itself: the ToF "
                 "points (depth model applied), their pixels in the rigid bridge camera moved into the floating "
                 "camera by dense optical flow, RANSAC PnP, then Levenberg-Marquardt over its fx fy cx cy, k1 k2 "
                 "p1 p2 k3 and pose from the offline calibration. Writes OUT/<stem>.json (the shot's "
                 "calibration: CALIB with CAMERA's entry refined, plus refine: inliers, residual_px, "
                 "flow_method, warnings) and OUT/summary.json; exit 3 when a shot was refused (flat wall, no "
                 "texture, too few inliers) (docs/refine.md).")
    def _cmd(
        calib: Path = typer.Argument(..., metavar="CALIB", help="The offline calibration (results file; a "
                                     "synthetic OIS set's calib.json)."),
        shots: Path = typer.Argument(..., metavar="SHOTS", help="Capture set without a board (rig.toml with "
                                     "the calibration's cameras)."),
        output: Path = typer.Option(..., "--output", "-o", help="Output folder."),
        camera: str = typer.Option("main", "--camera", metavar="MAIN", help="The floating camera."),
        bridge: str = typer.Option("wide", "--bridge", metavar="WIDE", help="The rigid camera the flow starts "
                                   "from (any lens model)."),
        tof: Optional[str] = typer.Option(None, "--tof", help="ToF camera (default: the calibration's first)."),
        flow: str = typer.Option("dis", "--flow", help="Dense flow: dis (default) or farneback."),
        jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Shots refined in parallel (threads)."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        code = refine_cli(calib, shots, output=output, camera=camera, bridge=bridge, tof=tof, flow=flow, jobs=jobs,
                          json_out=json_out)
        if code:
            raise typer.Exit(code)


def _table(job):
    from rich import box
    from rich.table import Table

    from ..refine.job import change_rows

    t = Table(title=f"{job.camera}: refined minus offline (px, k1, deg, mm)", box=box.SIMPLE_HEAD, padding=(0, 0), pad_edge=False)
    for c in ("view", "fx", "fy", "cx", "cy", "k1", "rot", "t", "inliers", "resid", "held"):
        t.add_column(c, justify="left" if c in ("view", "held") else "right", no_wrap=True)
    for r in change_rows(job):
        if r["status"] != "refined":
            t.add_row(r["view"], r["status"], *[""] * 9)
            continue
        t.add_row(r["view"], f"{r['d_fx_px']:+.2f}", f"{r['d_fy_px']:+.2f}", f"{r['d_cx_px']:+.2f}",
                  f"{r['d_cy_px']:+.2f}", f"{r['d_k1']:+.4f}", f"{r['rotation_deg']:.3f}", f"{r['d_t_mm']:.2f}",
                  str(r["inliers"]), f"{r['residual_px']:.2f}", r["held"])
    return t


def refine_cli(calib, shots, *, output, camera="main", bridge="wide", tof=None, flow="dis", jobs=1,
               json_out=False) -> int:
    """Parse, call tofcal.refine.job.refine_set, write each shot's file and the summary, print the
    table; returns the exit code (0, or 3 when a shot was refused)."""
    import json
    import time

    from ..capture import load_capture_set
    from ..errors import EXIT_ERROR, EXIT_GATE, UsageError
    from ..formats.results import provenance, read_results, strict_jsonable, write_json_atomic, write_results
    from ..refine.flow import FLOW_METHODS
    from ..refine.job import RefineJobOptions, refine_set, summary_dict
    from ..refine.shot import RefineOptions
    from ._common import check_not_inputs, err, info, out, progress, warn, wrote

    if flow not in FLOW_METHODS:
        raise UsageError(f"--flow {flow!r}: methods are {', '.join(FLOW_METHODS)}")
    calib, shots, output = Path(calib), Path(shots), Path(output)
    d = read_results(calib)
    cs = load_capture_set(shots)
    check_not_inputs([output / "summary.json"], cs)
    opts = RefineJobOptions(camera=camera, bridge=bridge, tof=tof, jobs=jobs, refine=RefineOptions(flow_method=flow))
    prov = provenance(inputs=[calib], options={"camera": camera, "bridge": bridge, "tof": tof, "flow": flow})
    written = []
    t0 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("refining", total=len(cs.views))

        def on_shot(s) -> None:
            if s.calibration is not None:
                written.append(write_results(output / f"{s.stem}.json", {**s.calibration, "provenance": prov}))
            bar.update(task, advance=1)

        job = refine_set(d, cs, opts, on_shot=on_shot, source=str(calib))
    wall_s = time.perf_counter() - t0
    for s in job.refused:
        err.print(f"tofcal: refused {s.stem}: {s.error}", markup=False, highlight=False)
    for m in job.warnings:
        warn(m)
    for s in job.shots:
        for m in (s.result.warnings if s.result else []):
            warn(f"{s.stem}: {m}")
    summary = summary_dict(job)
    write_json_atomic(output / "summary.json", strict_jsonable({**summary, "provenance": prov}))
    if json_out:
        out.print(json.dumps(strict_jsonable(summary), indent=2), markup=False)
    else:
        out.print(_table(job))
        out.print(f"{summary['refined']} of {len(job.shots)} shots refined in {wall_s:.1f} s "
                  f"({jobs} job{'s' if jobs > 1 else ''})")
    info(f"refine: {len(written)} shot calibrations written")
    if written:
        wrote(output / "<stem>.json")
    wrote(output / "summary.json")
    if not summary["refined"]:
        return EXIT_ERROR
    return EXIT_GATE if job.refused else 0
