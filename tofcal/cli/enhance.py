"""`tofcal enhance SET -o OUT`: 16-bit enhanced IR images and a per-image table."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("enhance", help="Enhance ToF IR amplitude images: writes OUT/ir/<stem>.png (16-bit) "
                 "and prints the range used and the contrast before/after.")
    def _cmd(
        capture_set: Path = typer.Argument(..., help="Capture-set folder with ir/ (or amplitude/)."),
        output: Path = typer.Option(..., "--output", "-o", help="Output folder (OUT/ir/<stem>.png)."),
        method: str = typer.Option("percentile", "--method", help="percentile or minmax (the seed method)."),
        low: float = typer.Option(0.5, "--low", help="Low percentile (method percentile)."),
        high: float = typer.Option(99.5, "--high", help="High percentile (method percentile)."),
        clahe: bool = typer.Option(False, "--clahe", help="CLAHE on the 16-bit result."),
        gamma: float = typer.Option(1.0, "--gamma", help="Output = stretched ** (1/gamma)."),
        force: bool = typer.Option(False, "--force", help="Replace existing output files."),
        json_out: bool = typer.Option(False, "--json", help="Print the table as JSON."),
    ) -> None:
        enhance_cli(capture_set, output=output, method=method, low=low, high=high, clahe=clahe,
                    gamma=gamma, force=force, json_out=json_out)


def enhance_cli(capture_set: Path, *, output: Path, method: str, low: float, high: float, clahe: bool,
                gamma: float, force: bool, json_out: bool) -> None:
    import json

    import cv2

    from ..capture import load_capture_set, read_image
    from ..enhance import METHODS, enhance_ir
    from ..errors import InputError, UsageError
    from ..formats.results import check_output_file, write_bytes_atomic
    from ._common import check_not_inputs, out, warn, wrote

    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "percentile" and not 0 <= low < high <= 100:
        raise UsageError(f"--low/--high: percentiles must satisfy 0 <= low < high <= 100, got {low:g}, {high:g}")
    if not gamma > 0:
        raise UsageError(f"--gamma must be positive, got {gamma:g}")
    cs = load_capture_set(capture_set)
    views = [v for v in cs.views if v.ir is not None]
    if not views:
        raise InputError(f"{capture_set}: no IR images (ir/ or amplitude/ folder)")
    if output.exists() and not output.is_dir():
        raise InputError(f"{output}: exists and is not a folder (-o takes the output folder)")
    targets = {v.stem: output / "ir" / f"{v.stem}.png" for v in views}
    check_not_inputs(targets.values(), cs)
    for t in targets.values():
        check_output_file(t, force=force)
    rows, failed, written = [], [], []
    for v in views:
        try:
            ir = read_image(v.ir)
            if ir.ndim == 3:
                ir = ir[:, :, 0]
            res = enhance_ir(ir, method=method, low_pct=low, high_pct=high, clahe=clahe, gamma=gamma,
                             source=str(v.ir))
        except InputError as e:
            failed.append(str(e))
            warn(str(e))
            continue
        ok, buf = cv2.imencode(".png", res.image16)
        if not ok:
            failed.append(f"{targets[v.stem]}: PNG encoding failed")
            continue
        t = targets[v.stem]
        write_bytes_atomic(t, buf.tobytes(), force=True)
        written.append(t)
        s = res.stats
        rows.append({"view": v.stem, "file": str(v.ir), "range_used_before": s["range_used_before"],
                     "range_used_after": s["range_used_after"], "contrast_before": s["contrast_before"],
                     "contrast_after": s["contrast_after"], "saturated_fraction": s["saturated_fraction"],
                     "nosignal_fraction": s["nosignal_fraction"]})
    if json_out:
        out.print_json(json.dumps({"images": rows, "failed": failed}))
    else:
        from rich.table import Table

        t = Table(title=f"IR enhancement ({method}{', clahe' if clahe else ''})")
        for c in ("view", "range before", "range after", "contrast before", "contrast after",
                  "saturated", "no signal"):
            t.add_column(c, justify="left" if c == "view" else "right")
        for r in rows:
            t.add_row(r["view"], f"{r['range_used_before']:.1%}", f"{r['range_used_after']:.1%}",
                      f"{r['contrast_before']:.3f}", f"{r['contrast_after']:.3f}",
                      f"{r['saturated_fraction']:.2%}", f"{r['nosignal_fraction']:.2%}")
        out.print(t)
        out.print("range: p0.5..p99.5 span over the code range (the input dtype's before, 16-bit after); "
                  "contrast: (p95-p5)/(p95+p5) in the central region (docs/detection.md)")
    for p in written:
        wrote(p)
    if failed:
        raise InputError(f"{len(failed)} of {len(views)} IR images could not be enhanced; first: {failed[0]}")
