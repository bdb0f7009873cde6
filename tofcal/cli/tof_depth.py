"""`tofcal tof-depth`: a thin wrapper over tofcal.depth.tof.tof_depth_set (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("tof-depth", help="Decode raw four-bucket ToF frames (SET/raw/<stem>.npy, (4 x frequencies, H, W) "
                 "float32 or uint16; rig.toml [tof] frequencies_mhz, phase_offset_rad, bucket_phases_deg) into "
                 "depth, amplitude and a confidence: the wraps of all frequencies chosen jointly, no depth below "
                 "the amplitude floor or where the wrap is ambiguous. Writes OUT as a capture set: "
                 "OUT/depth/<stem>.png (uint16 mm, 0 = none), OUT/ir/<stem>.png (uint16 amplitude), "
                 "OUT/confidence/<stem>.png (uint16, 65535 = 1.0) and OUT/rig.toml (docs/tof-depth.md).")
    def _cmd(
        capture_set: Path = typer.Argument(..., metavar="SET", help="Capture set with raw/ and rig.toml [tof]."),
        output: Path = typer.Option(..., "--output", "-o", help="Output capture-set folder."),
        depth_kind: str = typer.Option("radial", "--depth-kind", help="radial (the sensor's distance) or z "
                                       "(along the optical axis; needs --calib)."),
        calib: Optional[Path] = typer.Option(None, "--calib", help="Calibration with the ToF intrinsics "
                                             "(results file, any version) for --depth-kind z."),
        jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Shots decoded in parallel (threads)."),
        json_out: bool = typer.Option(False, "--json", help="Print the per-shot summary as JSON."),
    ) -> None:
        tof_depth_cli(capture_set, output=output, depth_kind=depth_kind, calib=calib, jobs=jobs, json_out=json_out)


def tof_depth_cli(capture_set, *, output, depth_kind="radial", calib=None, jobs=1, json_out=False) -> dict:
    """Parse, call tofcal.depth.tof.tof_depth_set, write each shot's files, print the summary."""
    import json
    import time

    from ..depth.tof import TofDepthJobOptions, tof_depth_set
    from ..errors import InputError
    from ..formats.results import check_output_file, write_bytes_atomic, write_text_atomic
    from ._common import info, out, progress, warn, wrote

    capture_set, output = Path(capture_set), Path(output)
    src, dst = capture_set.resolve(), output.resolve()
    if dst == src or any(src / sub == dst or src / sub in dst.parents for sub in ("raw", "depth", "ir")):
        raise InputError(f"{output}: is the source set or inside its raw/, depth/ or ir/; write the output "
                         f"somewhere else")
    check_output_file(output / "rig.toml")
    opts = TofDepthJobOptions(depth_kind=depth_kind, calib=calib, jobs=jobs)
    written: list[Path] = []
    t0 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("decoding", total=None)

        def on_view(v) -> None:
            for sub, data in (("depth", v.depth_png), ("ir", v.ir_png), ("confidence", v.confidence_png)):
                written.append(write_bytes_atomic(output / sub / f"{v.stem}.png", data))
            bar.update(task, advance=1)

        job = tof_depth_set(capture_set, opts, on_view=on_view)
    wall_s = time.perf_counter() - t0
    write_text_atomic(output / "rig.toml", job.rig_toml)
    for m in job.warnings:
        warn(m)
    n = len(job.views)
    summary = {"depth_kind": job.depth_kind, "views": job.views,
               "mean_valid": float(sum(v["valid"] for v in job.views) / n),
               "mean_confident": float(sum(v["confident"] for v in job.views) / n)}
    if json_out:
        out.print(json.dumps(summary, indent=2), markup=False)
    else:
        cpu = sum(v["cpu_s"] for v in job.views) / n
        out.print(f"{n} shots decoded in {wall_s:.1f} s ({cpu:.2f} s CPU per shot); {job.depth_kind} depth on "
                  f"{100 * summary['mean_valid']:.1f} % of the pixels, confidence above 0.5 on "
                  f"{100 * summary['mean_confident']:.1f} % (mean)")
    info(f"tof-depth: {len(written) + 1} files written")
    for sub in ("depth", "ir", "confidence"):
        wrote(output / sub)
    wrote(output / "rig.toml")
    return summary
