"""`tofcal detect SET --board SPEC -o detections.json`: the cached detection stage."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("detect", help="Detect the board in every view and cache the detections (JSON). "
                 "Unchanged images are reused from an existing output file.")
    def _cmd(
        capture_set: Path = typer.Argument(..., help="Capture-set folder (rgb/, ir/, depth/)."),
        board: Optional[str] = typer.Option(None, "--board", "-b",
                                            help="Board spec, e.g. checkerboard:9x6:40 (default: SET/rig.toml)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o",
                                              help="Detections file (default SET/detections.json); "
                                              "reused as the cache and updated."),
        debug_images: Optional[Path] = typer.Option(None, "--debug-images",
                                                    help="Write each image with the points drawn and numbered here."),
        jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="Worker processes (default: all cores)."),
        cameras: Optional[str] = typer.Option(None, "--cameras", help="Comma-separated subset of the streams: rgb,ir,depth (or a rig's camera names, ir, depth)."),
        no_cache: bool = typer.Option(False, "--no-cache", help="Detect every image again."),
        upsample: Optional[float] = typer.Option(None, "--upsample", min=0.05, max=8.0,
                                                 help="Resampling factor for the grid search, 0.05-8 "
                                                      "(default: automatic)."),
        refine: str = typer.Option("saddle", "--refine", help="Corner refinement: saddle or none."),
        force: bool = typer.Option(False, "--force", help="Overwrite existing debug images, or a detections file of another set."),
        json_out: bool = typer.Option(False, "--json", help="Print the per-view summary as JSON."),
    ) -> None:
        detect_cli(capture_set, board=board, output=output, debug_images=debug_images, jobs=jobs,
                   cameras=cameras, no_cache=no_cache, upsample=upsample, refine=refine, force=force,
                   json_out=json_out)


def detect_cli(capture_set: Path, *, board: str | None, output: Path | None, debug_images: Path | None,
               jobs: int | None, cameras: str | None, no_cache: bool, upsample: float | None,
               refine: str, force: bool, json_out: bool) -> None:
    from ..capture import load_capture_set
    from ..detect.stage import detect_set
    from ..errors import InputError, UsageError
    from ..formats.results import check_output_file
    from ._common import (board_from_option, check_detections_target, check_not_inputs, info, out,
                          show_progress, warn, wrote)

    if refine not in ("saddle", "none"):
        raise UsageError(f"--refine must be saddle or none, got {refine!r}")
    cams = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
    cs = load_capture_set(capture_set)
    streams = list(cs.stream_types) if cs.named else ["rgb", "ir", "depth"]
    for c in cams or ():
        if c not in streams:
            raise UsageError(f"--cameras: unknown camera {c!r}; expected {', '.join(streams[:-1])} or {streams[-1]}")
    b = board_from_option(board, cs.root)
    for p in cs.problems:
        warn(p)
    output = output or (cs.root / "detections.json")
    if output.exists() and output.is_dir():
        raise UsageError(f"{output}: is a folder; -o takes the detections file path")
    check_output_file(output, force=True)  # fail before detecting: a path under a file, ...
    check_detections_target(output)
    previous = _previous_detections(output)
    if previous is not None and not force and not _same_set(previous, cs):
        raise InputError(f"{output}: holds the detections of another set ({previous.root}); refusing to "
                         f"replace them (give -o another file name, or --force)")
    if not any(v.path(c) is not None for v in cs.views for c in (cams or streams)):
        raise InputError(f"{cs.root}: no image files in {', '.join(f.name + '/' for f in cs.folders.values())}")
    if debug_images is not None and debug_images.exists() and not debug_images.is_dir():
        raise UsageError(f"{debug_images}: exists and is not a folder")
    if debug_images is not None:
        check_not_inputs([debug_images / cam / f"{v.stem}.png" for v in cs.views for cam in streams
                          if v.path(cam) is not None], cs)
    check_not_inputs([output], cs)
    if debug_images is not None and not force:
        for v in cs.views:
            for cam in streams:
                t = debug_images / cam / f"{v.stem}.png"
                if v.path(cam) is not None and t.exists():
                    raise InputError(f"{t}: already exists (use --force to replace it)")
    ds = detect_set(cs, b, cameras=cams, cache=None if no_cache else output, jobs=jobs,
                    progress=show_progress(), upsample=upsample, refine=refine)
    if cams and previous is not None and _same_set(previous, cs):
        # --cameras runs a subset: the other cameras' detections in the file are kept
        from ..detect.stage import merge_previous

        n_new = len(ds.detections)
        ds.detections = merge_previous(ds, previous, cs)
        kept = [d for d in ds.detections if d.camera not in cams]
        if len(ds.detections) > n_new and kept:
            info(f"kept the {len(kept)} detections of {', '.join(sorted({d.camera for d in kept}))} "
                 f"already in {output}")
    if not ds.detections:
        raise InputError(f"{cs.root}: nothing to detect a {b.kind} in (a checkerboard is found in rgb/ and "
                         f"ir/ images, a hole board also in depth/)")
    if ds.reused:
        info(f"reused {ds.reused} cached detections from {output}")
    for d in ds.detections:
        if not d.found:
            warn(d.error or f"{d.image_path}: not detected")
        elif d.flags:
            # hole boards: the IR-dots / depth-holes cross-check (a view to look at);
            # checkerboards: refinement notes (corners kept at the detector's estimate, ...)
            say = warn if b.kind == "holes" else info
            for f in d.flags:
                say(f"{d.image_path or d.view}: {f}")
    _print_table(ds, json_out=json_out, console=out)
    ds.save(output, force=True)
    if debug_images is not None:
        n = len(write_debug_images(ds, debug_images, force=force))
        wrote(f"{debug_images}/ ({n} debug images)")
    wrote(output)
    if not any(d.found for d in ds.detections):
        from ..errors import SolveError

        first = next((d.error for d in ds.detections if d.error), "")
        raise SolveError(f"{cs.root}: board {b.spec} found in none of the {len(ds.detections)} images"
                         + (f" (first: {first})" if first else ""))


def _previous_detections(path: Path):
    """The DetectionSet already at ``path``, or None (absent or unreadable: it is rebuilt)."""
    from ..detect.stage import DetectionSet
    from ..errors import InputError

    if not path.is_file() or path.stat().st_size == 0:
        return None
    try:
        return DetectionSet.load(path)
    except InputError:
        return None


def _same_set(previous, cs) -> bool:
    """Whether a detections file was made from capture set ``cs``: its root is this folder, or
    (a relative root written from another working directory) it names the same image files."""
    root = Path(previous.root) if previous.root else None
    if root is not None and root.resolve() == Path(cs.root).resolve():
        return True
    if root is not None and root.is_dir():
        return False  # another folder that exists
    now = {p.name for v in cs.views for p in (v.rgb, v.ir, v.depth) if p is not None}
    return bool(now & {Path(d.image_path).name for d in previous.detections if d.image_path})


def write_debug_images(ds, folder: Path, *, force: bool = False) -> list[Path]:
    """Write <folder>/<camera>/<view>.png for every detection; returns the paths written."""
    import cv2
    import numpy as np

    from ..capture import read_depth, read_image
    from ..detect.draw import draw_detection
    from ..errors import InputError
    from ..formats.results import write_bytes_atomic
    from ._common import warn

    written = []
    for d in ds.detections:
        target = folder / d.camera / f"{d.view}.png"
        if target.exists() and not force:
            raise InputError(f"{target}: already exists (use --force to replace it)")
        try:
            img = read_depth(d.image_path, unit_mm=float(ds.options.get("depth_unit_mm", 1.0))) \
                if d.camera == "depth" else read_image(d.image_path)
        except InputError:
            img = np.zeros((max(d.image_size[1], 240), max(d.image_size[0], 320)), np.uint8)
        cols = ds.board.cols if d.found and d.n_points == ds.board.n_points and ds.board.kind == "checkerboard" else None
        pic = draw_detection(img, d, cols=cols)
        ok, buf = cv2.imencode(".png", pic)
        if not ok:
            warn(f"{target}: could not encode the debug image")
            continue
        write_bytes_atomic(target, buf.tobytes(), force=True)
        written.append(target)
    return written


def _fmt(x, spec: str = ".2f") -> str:
    return "" if x is None else format(x, spec)


def _print_table(ds, *, json_out: bool, console) -> None:
    import json

    cams = [c for c in ("rgb", "ir", "depth") if any(d.camera == c for d in ds.detections)]
    rows = []
    for v in ds.views:
        row = {"view": v}
        for c in cams:
            d = ds.get(v, c)
            if d is None:
                continue
            row[c] = {"found": d.found, "n_points": d.n_points, "method": d.method,
                      "sharpness_px": d.quality.get("sharpness_px"), "error": d.error,
                      "flags": list(d.flags)}
        rows.append(row)
    summary = {c: [len(ds.found(c)), len(ds.of(c))] for c in cams}
    if json_out:
        console.print_json(json.dumps({"views": rows, "found": summary}))
        return
    from rich.table import Table

    t = Table(title=f"Detections ({ds.board.spec})")
    t.add_column("view")
    for c in cams:
        t.add_column(f"{c}")
        t.add_column("n", justify="right")
        t.add_column("method")
        t.add_column("sharp px", justify="right")
    for row in rows:
        cells = [row["view"]]
        for c in cams:
            r = row.get(c)
            if r is None:
                cells += ["-", "", "", ""]
            else:
                cells += ["yes" if r["found"] else "[red]no[/red]", str(r["n_points"]) if r["found"] else "",
                          r["method"], _fmt(r["sharpness_px"])]
        t.add_row(*cells)
    console.print(t)
    console.print(", ".join(f"{c}: {n}/{m} found" for c, (n, m) in summary.items()))
