"""`tofcal register`: a thin wrapper over tofcal.depth.register.register_set (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("register", help="Register every view's ToF depth into a camera of the rig: depth model, ToF "
                 "lens, each ToF pixel's footprint splatted with a z-buffer into the camera (nearest surface "
                 "wins; mixed pixels at depth edges occlude but write nothing; invalid stays 0). Writes "
                 "OUT/<camera>/<stem>.png (uint16 z-depth in mm in the camera's frame, 0 = no data) and "
                 "OUT/register.json (docs/register.md).")
    def _cmd(
        calib: Path = typer.Argument(..., metavar="CALIB", help="Calibration (results file, any version; a "
                                     "synthetic set's truth.json works too)."),
        capture_set: Path = typer.Argument(..., metavar="SET", help="Capture set with the ToF camera's depth/."),
        output: Path = typer.Option(..., "--output", "-o", help="Output folder."),
        to: Optional[str] = typer.Option(None, "--to", help="Camera to register into (default: the reference)."),
        tof: Optional[str] = typer.Option(None, "--tof", help="ToF camera (default: the calibration's first)."),
        cloud: bool = typer.Option(False, "--cloud", help="Also OUT/<stem>.ply: the ToF points in the camera's "
                                   "frame with the colour where the camera sees them (occlusion-checked)."),
        debug_images: bool = typer.Option(False, "--debug-images", help="Also OUT/debug/<stem>.png: depth edges "
                                          "over the colour image."),
        jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Views registered in parallel (threads)."),
        edge_threshold: float = typer.Option(0.03, "--edge-threshold", help="Relative depth jump between "
                                             "neighbouring ToF pixels that marks both as mixed/edge pixels."),
        json_out: bool = typer.Option(False, "--json", help="Print the per-view summary as JSON."),
    ) -> None:
        register_cli(calib, capture_set, output=output, to=to, tof=tof, cloud=cloud, debug_images=debug_images,
                     jobs=jobs, edge_threshold=edge_threshold, json_out=json_out)


def register_cli(calib, capture_set, *, output, to=None, tof=None, cloud=False, debug_images=False, jobs=1,
                 edge_threshold=0.03, json_out=False) -> dict:
    """Parse, call tofcal.depth.register.register_set, write each view's files, print the summary."""
    import json
    import time

    from ..capture import load_capture_set
    from ..depth.register import RegisterJobOptions, RegisterOptions, register_set
    from ..formats.results import provenance, read_results, write_bytes_atomic, write_json_atomic
    from ._common import check_not_inputs, info, out, progress, warn, wrote

    calib, capture_set, output = Path(calib), Path(capture_set), Path(output)
    d = read_results(calib)
    cs = load_capture_set(capture_set)
    check_not_inputs([output / "register.json"], cs)
    opts = RegisterJobOptions(to=to, tof=tof, cloud=cloud, debug_images=debug_images, jobs=jobs,
                              register=RegisterOptions(edge_threshold=edge_threshold))
    written: list[Path] = []
    t0 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("registering", total=len(cs.views))

        def on_view(v) -> None:
            written.append(write_bytes_atomic(output / v.camera / f"{v.stem}.png", v.depth_png))
            if v.ply is not None:
                written.append(write_bytes_atomic(output / f"{v.stem}.ply", v.ply))
            if v.overlay_png is not None:
                written.append(write_bytes_atomic(output / "debug" / f"{v.stem}.png", v.overlay_png))
            bar.update(task, advance=1)

        job = register_set(d, cs, opts, on_view=on_view, source=str(calib))
    wall_s = time.perf_counter() - t0
    for m in job.warnings:
        warn(m)
    for m in job.notes:
        info(m)
    summary = {"camera": job.camera, "tof": job.tof, "views": job.views,
               "mean_coverage": float(sum(v["coverage"] for v in job.views) / len(job.views))}
    report = {"schema": "tofcal.register", "schema_version": 1, **summary,
              "options": {"to": job.camera, "tof": job.tof, "edge_threshold": edge_threshold, "cloud": cloud,
                          "debug_images": debug_images},
              "provenance": provenance(inputs=[calib])}
    write_json_atomic(output / "register.json", report)
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
    else:
        out.print(f"{len(job.views)} views of {job.tof} registered into {job.camera} in {wall_s:.1f} s; coverage "
                  f"{100 * summary['mean_coverage']:.1f} % of {job.camera}'s pixels (mean)")
    info(f"register: {len(written)} files written")
    wrote(output / job.camera)
    if cloud:
        wrote(output / "<stem>.ply")
    if debug_images:
        wrote(output / "debug")
    wrote(output / "register.json")
    return summary
