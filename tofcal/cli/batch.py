"""`tofcal batch`: a thin wrapper over tofcal.batch.run.run_batch (parse, call, show progress, exit code)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("batch", help="Run every unit of a production line (capture-check, calibrate rig, report, "
                 "gates) on a Dask cluster: a local one of --workers processes, or --scheduler ADDRESS. Results in "
                 "RUN/fleet.sqlite (one row per unit), files in RUN/units/<id>/. A re-run skips units done with "
                 "the same inputs and options; failed units are recorded with their reason (docs/batch.md). "
                 "Exit 3 when a unit failed or did not pass its gates.")
    def _cmd(
        units: Path = typer.Argument(..., metavar="UNITS", help="A folder of unit capture sets (one sub-folder "
                                     "per unit) or a manifest (.csv with id,path[,rig_toml] or .json)."),
        output: Path = typer.Option(..., "--output", "-o", metavar="RUN", help="Run folder (created; reused to resume)."),
        board: Optional[str] = typer.Option(None, "--board", help="Board spec (default: each unit's rig.toml)."),
        gates: Optional[Path] = typer.Option(None, "--gates", metavar="GATES.toml", help="Gates: baseline = "
                                             "\"FILE\", fail_if = [...], fail_if_absolute = [...], [check] limits."),
        workers: Optional[int] = typer.Option(None, "--workers", "-w", min=1, help="Worker processes of the local "
                                              "cluster (default: the CPUs)."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS", help="Run on an existing "
                                                "Dask cluster (tcp://host:8786); its workers must see the paths."),
        time_limit: float = typer.Option(600.0, "--time-limit", help="Seconds a unit may run before it is stopped."),
        report_plots: bool = typer.Option(False, "--report-plots", help="Unit reports with plots (slower)."),
        json_out: bool = typer.Option(False, "--json", help="One JSON line per unit on stdout (for line control)."),
    ) -> None:
        batch_cli(units, output=output, board=board, gates=gates, workers=workers, scheduler=scheduler,
                  time_limit=time_limit, report_plots=report_plots, json_out=json_out)


def batch_cli(units, *, output, board=None, gates=None, workers=None, scheduler=None, time_limit=600.0,
              report_plots=False, json_out=False):
    import json

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..batch.run import run_batch
    from ..errors import GateFailed
    from ._common import err, info, out, show_progress, wrote

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[stats]}"), TimeRemainingColumn(), console=err, transient=True,
                   disable=not show_progress())
    task = None

    def on_progress(e: dict) -> None:
        nonlocal task
        if e["event"] == "start":
            if e["skipped"]:
                info(f"batch: {e['skipped']} of {e['total']} units already done with the same inputs and "
                     "options: skipped")
            task = bar.add_task("units", total=e["todo"], stats="")
            return
        rate = 60.0 * (e["done"] + e["failed"]) / max(e["elapsed_s"], 1e-9)
        bar.update(task, advance=1, stats=f"done {e['done']} failed {e['failed']} {rate:.1f}/min")
        if json_out:
            out.file.write(json.dumps({k: e[k] for k in ("id", "status", "verdict", "error", "failed_gates",
                                                         "wall_s")}) + "\n")
            out.file.flush()
        elif e["status"] == "failed":
            bar.console.print(f"{e['id']}: failed: {e['error']}", markup=False, highlight=False)

    with bar:
        res = run_batch(units, output, board=board, gates=gates, workers=workers, scheduler=scheduler,
                        time_limit_s=time_limit, report_plots=report_plots, on_progress=on_progress)
    ran = res.done + res.failed
    info(f"batch: {res.total} units: {res.skipped} skipped, {res.done} done ({res.passed} passed), {res.failed} "
         f"failed; {ran} in {res.wall_s:.1f} s ({res.units_per_min:.1f} units/min) on {res.workers}")
    wrote(res.database)
    bad = [u for u in res.units if u["status"] == "failed" or u.get("verdict") == "fail"]
    if bad:
        raise GateFailed(f"{res.database}: {len(bad)} of {ran} units run failed or did not pass their gates")
    return res
