"""``run_batch``: every unit of a production line through the library pipeline, on Dask.

The driver (this process) lists the units, skips those already done with the same input
and options (resume), submits the rest to a Dask cluster (a local one of ``workers``
processes, one thread each, by default; ``scheduler`` an existing one), and writes each
result into ``RUN/fleet.sqlite`` as it arrives (tofcal.batch.store: the one writer). The
workers run :func:`tofcal.batch.unit.dask_unit`, which writes the unit's files under
``RUN/units/<id>/`` before the result is sent back. A unit that fails is recorded with its
one-line reason, a unit over ``time_limit_s`` is killed and recorded, and a worker that
dies has its unit rescheduled by Dask (recorded as failed after
``distributed.scheduler.allowed-failures`` deaths). docs/batch.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import InputError, UsageError
from .store import DB_NAME, open_store
from .units import Unit, input_hash, load_units


@dataclass(frozen=True)
class BatchGates:
    """What decides a unit's verdict: gates against ``baseline`` (``fail_if``), absolute
    gates (``fail_if_absolute``, no baseline), and capture-check limits (``check``: the
    names of tofcal.check.thresholds.CheckThresholds, over the unit's rig.toml [check]).
    A capture-check FAIL fails the unit."""

    fail_if: tuple[str, ...] = ()
    fail_if_absolute: tuple[str, ...] = ()
    baseline: str | None = None
    check: dict[str, Any] = field(default_factory=dict)

    def to_task(self) -> dict[str, Any]:
        return {"fail_if": list(self.fail_if), "fail_if_absolute": list(self.fail_if_absolute),
                "baseline": self.baseline, "check": dict(self.check)}


def load_gates(path: str | os.PathLike) -> BatchGates:
    """A GATES.toml: ``baseline = "FILE"`` (relative to the TOML), ``fail_if = [...]``,
    ``fail_if_absolute = [...]``, ``[check]`` limits. InputError / UsageError, one line."""
    from ..check.thresholds import resolve_thresholds
    from ..report.baseline import load_baseline
    from ..report.gates import parse_gate, read_toml

    path = Path(path)
    data = read_toml(path)
    known = {"baseline", "fail_if", "fail_if_absolute", "check"}
    extra = sorted(set(data) - known)
    if extra:
        raise InputError(f"{path}: unknown key {extra[0]!r}; known: {', '.join(sorted(known))}")
    lists = {}
    for key in ("fail_if", "fail_if_absolute"):
        v = data.get(key, [])
        v = [v] if isinstance(v, str) else v
        if not isinstance(v, list) or not all(isinstance(g, str) for g in v):
            raise InputError(f"{path}: field {key!r} must be a list of gate strings such as [\"rms_px>0.5\"]")
        for g in v:
            try:
                parse_gate(g)
            except UsageError as e:
                raise InputError(f"{path}: {key}: {e}") from None
        lists[key] = tuple(v)
    baseline = data.get("baseline")
    if baseline is not None:
        baseline = str((path.parent / str(baseline)).resolve())
        load_baseline(baseline)
    elif lists["fail_if"]:
        from ..report.gates import DIFF_METRICS

        for g in lists["fail_if"]:
            pg = parse_gate(g)
            if pg.relative or pg.metric in DIFF_METRICS:
                raise InputError(f"{path}: gate {g!r} compares against a baseline: set baseline = \"FILE\"")
    check = data.get("check", {})
    if not isinstance(check, dict):
        raise InputError(f"{path}: [check] must be a table of capture-check limits")
    resolve_thresholds(rig_check=check, rig_source=f"{path} [check]")
    return BatchGates(fail_if=lists["fail_if"], fail_if_absolute=lists["fail_if_absolute"], baseline=baseline,
                      check=dict(check))


@dataclass
class BatchResult:
    """What :func:`run_batch` did: counts, the rate, and one entry per unit of this call
    (id, status, verdict, error; ``skipped`` for units resumed from an earlier run)."""

    run_dir: Path
    database: Path
    total: int
    skipped: int
    done: int
    failed: int
    passed: int
    wall_s: float
    workers: str
    units: list[dict[str, Any]] = field(default_factory=list)

    @property
    def units_per_min(self) -> float:
        n = self.done + self.failed
        return 60.0 * n / self.wall_s if self.wall_s > 0 and n else 0.0


def options_hash(options: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(options, sort_keys=True).encode()).hexdigest()


def _sha(path: str | None) -> str | None:
    if path is None:
        return None
    from ..formats.results import sha256_file

    return sha256_file(path)


def run_batch(units: str | os.PathLike | list[Unit], run_dir: str | os.PathLike, *, board: str | None = None,
              gates: BatchGates | str | os.PathLike | None = None, workers: int | None = None,
              scheduler: str | None = None, time_limit_s: float = 600.0, report_plots: bool = False,
              on_progress: Callable[[dict[str, Any]], None] | None = None) -> BatchResult:
    """Run every unit of ``units`` (a folder of capture sets, a CSV / JSON manifest or a list
    of :class:`Unit`) into ``run_dir`` (RUN/fleet.sqlite, RUN/units/<id>/).

    board : a board spec (default: each unit's rig.toml). gates : a :class:`BatchGates` or a
    GATES.toml path (:func:`load_gates`). workers : processes of the local cluster (default:
    the CPUs); scheduler : ``tcp://host:8786`` of an existing cluster instead (its workers
    must see the same paths). time_limit_s : a unit running longer is killed and recorded.
    report_plots : the unit reports with plots (about 4 s more per unit).
    on_progress(event) : ``{"event": "start", "total", "skipped", "todo"}`` once, then
    ``{"event": "unit", "id", "status", "verdict", "error", "wall_s", "done", "failed",
    "skipped", "total", "elapsed_s"}`` per unit written.
    """
    from ..board import Board

    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise InputError(f"{run_dir}: exists and is not a folder")
    if board is not None:
        try:
            board = Board.parse(board).spec
        except InputError as e:
            raise UsageError(f"--board: {e}") from None
    if gates is not None and not isinstance(gates, BatchGates):
        gates = load_gates(gates)
    gates = gates or BatchGates()
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if not time_limit_s > 0:
        raise UsageError(f"--time-limit must be positive, got {time_limit_s}")
    unit_list = load_units(units)
    from .. import __version__

    opts = {"tofcal": __version__, "board": board, "gates": gates.to_task(), "baseline_sha256": _sha(gates.baseline),
            "report_plots": bool(report_plots)}
    ohash = options_hash(opts)
    run_dir.mkdir(parents=True, exist_ok=True)
    store = open_store(run_dir)
    try:
        state = store.state()
        todo, skipped, seq = [], [], {u.id: i for i, u in enumerate(unit_list)}
        for u in unit_list:
            ih = input_hash(u)
            st = state.get(u.id)
            if st is not None and st == ("done", ih, ohash):
                skipped.append(u.id)
            else:
                todo.append((u, ih))
        run_id = store.start_run({**opts, "time_limit_s": time_limit_s}, len(unit_list))
        if on_progress is not None:
            on_progress({"event": "start", "total": len(unit_list), "skipped": len(skipped), "todo": len(todo)})
        out_units = [{"id": s, "status": "skipped"} for s in skipped]
        counts = {"done": 0, "failed": 0, "passed": 0}
        where = "nothing to run"
        if todo:
            where = _run_on_dask(todo, run_dir, board, gates, ohash, seq, run_id, store, time_limit_s,
                                 report_plots, workers, scheduler, counts, out_units, len(unit_list),
                                 len(skipped), on_progress, t0)
        store.finish_run(run_id, skipped=len(skipped), done=counts["done"], failed=counts["failed"], workers=where)
    finally:
        store.close()
    return BatchResult(run_dir=run_dir, database=run_dir / DB_NAME, total=len(unit_list), skipped=len(skipped),
                       done=counts["done"], failed=counts["failed"], passed=counts["passed"],
                       wall_s=time.perf_counter() - t0, workers=where, units=out_units)


def _cluster(workers: int | None, scheduler: str | None):
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        n = len(client.scheduler_info().get("workers", {}))
        return client, None, f"{scheduler} ({n} workers)"
    n = workers or max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster, f"local cluster of {n} worker processes"


def _run_on_dask(todo, run_dir, board, gates, ohash, seq, run_id, store, time_limit_s, report_plots, workers,
                 scheduler, counts, out_units, total, n_skipped, on_progress, t0) -> str:
    from dask.distributed import as_completed

    from .unit import dask_unit

    client, cluster, where = _cluster(workers, scheduler)
    try:
        futures, meta = [], {}
        for u, ih in todo:
            task = {"id": u.id, "path": str(Path(u.path).absolute()),
                    "rig_toml": None if u.rig_toml is None else str(Path(u.rig_toml).absolute()),
                    "unit_dir": str((run_dir / "units" / u.id).absolute()), "board": board,
                    "gates": gates.to_task(), "report_plots": bool(report_plots),
                    "time_limit_s": float(u.time_limit_s or time_limit_s)}
            fut = client.submit(dask_unit, task, key=f"tofcal-unit-{u.id}-{os.urandom(4).hex()}", pure=False)
            meta[fut.key] = (u, ih, time.time())
            futures.append(fut)
        for fut in as_completed(futures):
            u, ih, submitted = meta[fut.key]
            try:
                res = fut.result()
            except Exception as e:  # KilledWorker: the workers running it died
                res = {"id": u.id, "status": "failed", "verdict": None,
                       "error": f"{u.path}: lost with its worker ({type(e).__name__}: {e})".splitlines()[0]}
            row = {**res, "seq": seq[u.id], "path": str(u.path), "input_hash": ih, "options_hash": ohash,
                   "unit_dir": str(run_dir / "units" / u.id), "run_id": run_id, "submitted_at": submitted}
            row.pop("n_warnings", None)
            store.write_unit(row)
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            counts["passed"] += row.get("verdict") == "pass"
            out_units.append({"id": u.id, "status": row["status"], "verdict": row.get("verdict"),
                              "error": row.get("error")})
            if on_progress is not None:
                on_progress({"event": "unit", "id": u.id, "status": row["status"], "verdict": row.get("verdict"),
                             "error": row.get("error"), "failed_gates": row.get("failed_gates"),
                             "wall_s": row.get("wall_s"), "done": counts["done"], "failed": counts["failed"],
                             "skipped": n_skipped, "total": total, "elapsed_s": time.perf_counter() - t0})
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return where
