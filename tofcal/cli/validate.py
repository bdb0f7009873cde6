"""`tofcal validate`: a thin wrapper over tofcal.check.validate.validate (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("validate", help="Validate a calibration on views it never saw: each camera predicted from "
                 "the other (board pose from one camera's corners, moved with the extrinsics, projected into the "
                 "other: px, both directions, every camera pair) and the board plane along each ToF ray against "
                 "the corrected measured depth (mm: median |error| and bias). Compares calibrations without "
                 "ground truth (docs/validate.md).")
    def _cmd(
        calib: Path = typer.Argument(..., metavar="CALIB", help="Calibration (tofcal calib.json v1/v2, any "
                                     "number of cameras, or any format tofcal reads)."),
        capture_set: Path = typer.Argument(..., metavar="SET", help="Capture set to predict (a second capture, "
                                           "or the views of the same set the calibration left out)."),
        board: Optional[str] = typer.Option(None, "--board", "-b", help="Board spec (default: SET/rig.toml)."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="detections.json of SET from "
                                                  "`tofcal detect` (not detected again)."),
        all_views: bool = typer.Option(False, "--all-views", help="Every view, also those the calibration "
                                       "used (in-sample: optimistic)."),
        view: list[str] = typer.Option([], "--view", help="Validate on this view only (repeatable; default: the "
                                       "views the calibration did not use)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the validation JSON here "
                                              "(for `tofcal report --validation`)."),
        per_view: bool = typer.Option(True, "--per-view/--no-per-view", help="Print the per-view table."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
        json_out: bool = typer.Option(False, "--json", help="Print the validation as JSON on stdout."),
    ) -> None:
        validate_cli(calib, capture_set, board=board, detections=detections, all_views=all_views, views=list(view),
                     output=output, per_view=per_view, force=force, json_out=json_out)


def validate_cli(calib, capture_set, *, board=None, detections=None, all_views=False, views=(), output=None,
                 per_view=True, force=False, json_out=False) -> dict:
    """Parse, call tofcal.check.validate.validate, print, write."""
    from ..capture import load_capture_set
    from ..check.validate import validate
    from ..errors import InputError
    from ..formats.results import check_output_file, dumps, write_json_atomic
    from ..report.tables import print_tables, validation_tables
    from ._common import board_from_option, check_not_inputs, info, out, warn, wrote

    calib, capture_set = Path(calib), Path(capture_set)
    if output is not None:
        check_output_file(Path(output), force=force)
    if not capture_set.is_dir():
        raise InputError(f"{capture_set}: no such capture-set folder")
    cs = load_capture_set(capture_set)
    brd = board_from_option(board, capture_set)
    if output is not None:
        check_not_inputs([Path(output)], cs)
    for p in cs.problems:
        warn(p)
    if detections is None:
        info(f"detecting the board in {capture_set}")
    from ..errors import UsageError

    if views and all_views:
        raise UsageError("--view and --all-views: pass one of them")
    res = validate(calib, cs, board=brd, detections=detections,
                   views=list(views) if views else ("all" if all_views else "unseen"))
    d = res.to_dict()
    if json_out:
        out.file.write(dumps(d))
        out.file.flush()
    else:
        print_tables(out, validation_tables(d, per_view=per_view))
    for n in res.notes:
        warn(n)
    if output is not None:
        write_json_atomic(Path(output), d)
        wrote(output)
    return d
