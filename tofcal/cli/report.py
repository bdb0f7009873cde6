"""`tofcal report`: reprojection errors in every convention, baselines, HTML report, CI gates.

Thin wrapper over :func:`tofcal.report.build_summary` (docs/report.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("report", help="Report reprojection errors (OpenCV RMS, MATLAB mean, Bouguet std), parameters "
                                "with standard errors, comparisons with baselines; HTML report; CI regression gates "
                                "(exit 3 when a gate fails).")
    def _cmd(
        calib: Path = typer.Argument(..., help="tofcal results file (calib.json)."),
        baseline: List[Path] = typer.Option([], "--baseline", "-b",
                                            help="Baseline to compare with (repeatable): tofcal JSON, OpenCV "
                                                 "YAML/JSON, MATLAB .mat, Bouguet Calib_Results.m. Gates use the first."),
        out_dir: Optional[Path] = typer.Option(None, "-o", "--out",
                                               help="Write DIR/report.html (self-contained), summary.json, report.md."),
        json_: bool = typer.Option(False, "--json", help="Print the summary JSON on stdout instead of tables."),
        force: bool = typer.Option(False, "--force", help="Replace existing DIR/report.html, summary.json, report.md."),
        fail_if: List[str] = typer.Option([], "--fail-if",
                                          help="Regression gate, repeatable: METRIC>+P% | METRIC>P% | METRIC>+X | "
                                               "METRIC>X (e.g. rms_px>+10%, t_mm>2, rgb.proj_cov_px>0.3); metrics: docs/report.md."),
        gates_file: Optional[Path] = typer.Option(None, "--gates", help="TOML file with fail_if = [\"...\", ...]."),
        capture_set: Optional[Path] = typer.Option(None, "--capture-set",
                                                   help="Capture set for the ToF-edges overlay (default: the "
                                                        "results' provenance)."),
        validation: Optional[Path] = typer.Option(None, "--validation",
                                                  help="validation.json from `tofcal validate -o` to show in the "
                                                       "report (default: the results' own --holdout/--folds one)."),
    ) -> None:
        from ..errors import GateFailed
        from ..formats.results import dumps, read_results
        from ..report import build_summary
        from ..report.gates import failed, read_gates_file
        from ._common import out, wrote

        results = read_results(calib)
        if capture_set is not None and not capture_set.is_dir():
            from ..errors import InputError

            raise InputError(f"{capture_set}: no such capture-set folder (--capture-set)")
        gates = list(fail_if) + (read_gates_file(gates_file) if gates_file else [])
        val = None
        if validation is not None:
            from ..formats.results import read_json

            val = read_json(validation)
            if not isinstance(val, dict) or val.get("kind") != "validation":
                from ..errors import InputError

                raise InputError(f"{validation}: not a tofcal validation file (write one with tofcal validate -o)")
        summary = build_summary(results, source=str(calib), baselines=list(baseline), gates=gates, validation=val)
        if out_dir is not None:
            from ..report.html import write_report_dir
            from ..report.plots import make_plots

            from ..errors import InputError
            from ..formats.results import check_output_file

            if out_dir.exists() and not out_dir.is_dir():
                raise InputError(f"{out_dir}: exists and is not a folder")
            for p in (out_dir / "report.html", out_dir / "summary.json", out_dir / "report.md"):
                check_output_file(p, force=force)  # before the plots: fail fast
            plots, notes = make_plots(results, root=capture_set, results_path=calib)
            summary["notes"] = list(summary["notes"]) + notes
            paths = write_report_dir(out_dir, summary, plots, force=force)
        else:
            paths = []
        if json_:
            out.file.write(dumps(summary))
            out.file.flush()
        else:
            from ..report.tables import print_tables, report_tables

            print_tables(out, report_tables(summary), notes=summary["notes"])
            for w in summary.get("solve_warnings") or []:
                out.print(f"solver warning: {w}", markup=False)
        for p in paths:
            wrote(p)
        bad = failed(summary["gates"])
        if bad:
            raise GateFailed(f"{calib}: {len(bad)} of {len(summary['gates'])} regression gates failed: "
                             + ", ".join(f"{g['metric']} ({g['gate']}" + (f": {g['note']})" if g.get("note") else ")")
                                         for g in bad))
