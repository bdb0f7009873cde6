"""`tofcal fleet`: a thin wrapper over tofcal.batch.fleet.write_fleet_report (parse, call, print, write)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("fleet", help="The fleet view of a batch run: distributions of every intrinsic, extrinsic and "
                 "depth-model parameter over the units, robust outlier flags (median / MAD per parameter, and a "
                 "joint robust Mahalanobis distance), yield per gate, trends over the run order. Writes a "
                 "self-contained HTML report and summary.json next to it (docs/batch.md).")
    def _cmd(
        run: Path = typer.Argument(..., metavar="RUN", help="Run folder of `tofcal batch` (RUN/fleet.sqlite)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="HTML report (default RUN/report.html); "
                                              "summary.json is written next to it."),
        z_limit: float = typer.Option(5.0, "--z-limit", help="Flag a parameter at |robust z| above this."),
        json_out: bool = typer.Option(False, "--json", help="Print summary.json on stdout instead of the table."),
    ) -> None:
        import json

        from ..batch.fleet import write_fleet_report
        from ..errors import UsageError
        from ._common import out, wrote

        if not z_limit > 0:
            raise UsageError(f"--z-limit must be positive, got {z_limit}")
        summary, paths = write_fleet_report(run, output, z_limit=z_limit)
        if json_out:
            out.file.write(json.dumps(summary, indent=2) + "\n")
        else:
            y = summary["yield"]
            out.print(f"{y['units']} units: {y['done']} calibrated, {y['failed']} failed, {y['passed']} passed "
                      f"(yield {100 * (y['yield'] or 0):.1f} %)")
            for u in summary["units"]:
                if u["flagged"] or u["status"] == "failed" or u["verdict"] == "fail":
                    why = (u["error"] if u["status"] == "failed" else
                           "; ".join(x for x in (("gates " + ", ".join(u["failed_gates"])) if u["failed_gates"]
                                                 else "", ("outlier " + ", ".join(u["flags"] + (
                                                     ["joint"] if u["joint_flag"] else [])))
                                                 if u["flagged"] else "") if x))
                    out.print(f"{u['id']}: {why}", markup=False)
            if summary["drift"]:
                out.print(f"drift over the run order: {', '.join(summary['drift'])}")
        for p in paths:
            wrote(p)
