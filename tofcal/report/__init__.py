"""Reporting: error statistics, baselines, plots, HTML, CI regression gates (docs/report.md).

:func:`build_summary` is the library entry point behind ``tofcal report``.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["build_summary"]


def build_summary(results: dict[str, Any], *, source: str = "",
                  baselines: list[str | os.PathLike] = (), gates: list[str] = (),
                  validation: dict[str, Any] | None = None) -> dict[str, Any]:
    """Summary of a results dict, its comparisons with ``baselines`` (files) and gate results.

    Gates are evaluated against the first baseline (absolute thresholds when there is none).
    Returns the summary dict (:func:`tofcal.report.stats.summarize`) with ``comparisons``
    and ``gates`` lists added, and ``validation`` (tofcal validate's JSON, else the results'
    own held-out validation from ``calibrate --holdout/--folds``) when there is one.
    """
    from pathlib import Path

    from .baseline import compare, load_baseline
    from .gates import evaluate_gates, parse_gate
    from .stats import summarize

    parsed = [parse_gate(g) for g in gates]  # usage errors before any work
    summary = summarize(results, source=source)
    loaded = [(Path(b), load_baseline(b)) for b in baselines]
    summary["comparisons"] = [compare(results, d, label=str(p)) for p, d in loaded]
    summary["gates"] = evaluate_gates(parsed, results, loaded[0][1] if loaded else None) if parsed else []
    if parsed and loaded:
        summary["gate_baseline"] = str(loaded[0][0])
    val = validation if validation is not None else results.get("validation")
    if isinstance(val, dict) and val.get("transfer") is not None:
        summary["validation"] = val
    from ..formats.results import strict_jsonable

    return strict_jsonable(summary)
