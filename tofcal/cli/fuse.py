"""`tofcal fuse`: a thin wrapper over tofcal.depth.fuse.fuse_set (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("fuse", help="Dense depth for a colour camera: every view's ToF depth registered into LEFT, "
                 "then filled (method guided: colour-guided geodesic propagation of the ToF samples, stereo "
                 "where the ToF has nothing and clearly another surface is seen; method recipe: interpolation "
                 "inside surfaces, stereo SGBM fill, colour-segment fill, median). Writes OUT/<stem>.png "
                 "(uint16 z-depth in mm in LEFT's frame), OUT/<stem>.confidence.png (uint8, higher = more "
                 "trusted) and OUT/fuse.json (docs/fuse.md).")
    def _cmd(
        calib: Path = typer.Argument(..., metavar="CALIB", help="Calibration (results file, any version; a "
                                     "synthetic set's truth.json works too)."),
        capture_set: Path = typer.Argument(..., metavar="SET", help="Capture set with the ToF depth and the "
                                           "colour images."),
        output: Path = typer.Option(..., "--output", "-o", help="Output folder."),
        to: Optional[str] = typer.Option(None, "--to", metavar="LEFT", help="Camera to make the depth for "
                                         "(default: the reference)."),
        stereo: Optional[str] = typer.Option(None, "--stereo", metavar="RIGHT", help="Second colour camera for "
                                             "stereo (default: the first other colour camera)."),
        tof: Optional[str] = typer.Option(None, "--tof", help="ToF camera (default: the calibration's first)."),
        method: str = typer.Option("guided", "--method", help="guided (default) or recipe."),
        stage: Optional[list[str]] = typer.Option(None, "--stage", help="Stages to run after the registration, "
                                                  "repeatable: interpolated, stereo, segment, median (default: "
                                                  "all; guided uses only stereo)."),
        no_stereo: bool = typer.Option(False, "--no-stereo", help="No stereo stage (no RIGHT needed)."),
        stages: bool = typer.Option(False, "--stages", help="Also OUT/stages/<stage>/<stem>.png: each stage's "
                                    "depth."),
        json_out: bool = typer.Option(False, "--json", help="Print the per-view summary as JSON."),
        watch: bool = typer.Option(False, "--watch", help="Fuse views as they land in SET (a capture thread "
                                   "polls, the fusion runs beside it; a line per view with the frame rate; "
                                   "Ctrl-C stops and writes OUT/fuse.json)."),
        watch_iterations: Optional[int] = typer.Option(None, "--watch-iterations", hidden=True),
        watch_interval: float = typer.Option(0.5, "--watch-interval", hidden=True),
    ) -> None:
        fuse_cli(calib, capture_set, output=output, to=to, stereo=stereo, tof=tof, method=method, stage=stage,
                 no_stereo=no_stereo, write_stages=stages, json_out=json_out,
                 watch=watch or watch_iterations is not None, watch_iterations=watch_iterations,
                 watch_interval=watch_interval)


def fuse_cli(calib, capture_set, *, output, to=None, stereo=None, tof=None, method="guided", stage=None,
             no_stereo=False, write_stages=False, json_out=False, watch=False, watch_iterations=None,
             watch_interval=0.5) -> dict:
    """Parse, call tofcal.depth.fuse.fuse_set, write each view's files, print the summary."""
    import json
    import time

    from ..capture import load_capture_set
    from ..depth.fuse import RECIPE_STAGES, FuseJobOptions, FuseOptions, fuse_set, watch_fuse
    from ..errors import InputError, UsageError
    from ..formats.results import provenance, read_results, write_bytes_atomic, write_json_atomic
    from ._common import check_not_inputs, info, out, progress, warn, wrote

    chosen = tuple(stage) if stage else RECIPE_STAGES[1:]
    bad = [s for s in chosen if s not in RECIPE_STAGES[1:]]
    if bad:
        raise UsageError(f"--stage {bad[0]!r}: stages are {', '.join(RECIPE_STAGES[1:])}")
    if method not in ("guided", "recipe"):
        raise UsageError(f"--method {method!r}: methods are guided, recipe")
    if no_stereo:
        chosen = tuple(s for s in chosen if s != "stereo")
    calib, capture_set, output = Path(calib), Path(capture_set), Path(output)
    d = read_results(calib)
    cs = load_capture_set(capture_set)
    check_not_inputs([output / "fuse.json"], cs)
    opts = FuseJobOptions(to=to, stereo=stereo, tof=tof, write_stages=write_stages,
                          fuse=FuseOptions(method=method, stages=chosen))
    written: list[Path] = []
    t0 = time.perf_counter()

    def write_view(v) -> None:
        written.append(write_bytes_atomic(output / f"{v.stem}.png", v.depth_png))
        written.append(write_bytes_atomic(output / f"{v.stem}.confidence.png", v.confidence_png))
        for name, png in v.stage_pngs.items():
            written.append(write_bytes_atomic(output / "stages" / name / f"{v.stem}.png", png))

    if watch:
        info(f"watching {capture_set} (Ctrl-C stops)")

        def on_watched(v, fps) -> None:
            write_view(v)
            out.print(f"{v.stem}: coverage {100 * v.stats['coverage']:.1f} %, {fps:.2f} frames/s", markup=False)

        job = watch_fuse(d, capture_set, opts, on_view=on_watched, source=str(calib), interval_s=watch_interval,
                         iterations=watch_iterations)
        if not job.views:
            raise InputError(f"{capture_set}: no view with all the files fusion needs arrived")
    else:
        with progress() as bar:
            task = bar.add_task("fusing", total=len(cs.views))

            def on_view(v) -> None:
                write_view(v)
                bar.update(task, advance=1)

            job = fuse_set(d, cs, opts, on_view=on_view, source=str(calib))
    wall_s = time.perf_counter() - t0
    for m in job.warnings:
        warn(m)
    summary = {"camera": job.camera, "stereo": job.stereo, "tof": job.tof, "method": method, "views": job.views,
               "mean_coverage": float(sum(v["coverage"] for v in job.views) / len(job.views))}
    if watch:
        summary["fps"] = job.views[-1]["fps"]
    report = {"schema": "tofcal.fuse", "schema_version": 1, **summary,
              "options": {"to": job.camera, "stereo": job.stereo, "tof": job.tof, "method": method,
                          "stages": list(chosen)},
              "provenance": provenance(inputs=[calib])}
    write_json_atomic(output / "fuse.json", report)
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
    else:
        out.print(f"{len(job.views)} views fused into {job.camera} ({method}) in {wall_s:.1f} s; coverage "
                  f"{100 * summary['mean_coverage']:.1f} % of {job.camera}'s pixels (mean)")
        for v in job.views:
            t = (v.get("truth") or {})
            if t:
                last = list(t)[-1]
                s = t[last]
                out.print(f"  {v['view']}: against the truth: MAE {s['mae_mm']:.1f} mm, {100 * s['bad']:.1f} % "
                          f"more than 1 % off; within 3 px of depth edges MAE {s['edge_mae_mm']:.1f} mm, "
                          f"{100 * s['edge_bad']:.1f} %")
    info(f"fuse: {len(written)} files written")
    wrote(output / "<stem>.png")
    wrote(output / "<stem>.confidence.png")
    if write_stages:
        wrote(output / "stages")
    wrote(output / "fuse.json")
    return summary
