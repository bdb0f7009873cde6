"""The fleet database: ``RUN/fleet.sqlite``, one row per unit (plain SQLite, anyone can query it).

Table ``units``: id (primary key), seq (run order), path, input_hash, options_hash, status
(``done`` | ``failed``), verdict (``pass`` | ``fail``, NULL when failed), error (the
one-line reason), check_verdict (capture-check), gates_json, failed_gates, the key metrics
as REAL columns (``<camera>_fx`` ... ``<camera>_cy``, ``<camera>_tx_mm`` / ``_rx_deg`` of
its pose to the reference, ``<camera>_depth_<param>``, ``<camera>_rms_px``, ``rig_rms_px``;
added as the cameras appear), metrics_json / std_json (the same with standard errors),
calib_json (the calib.json), unit_dir, worker, attempts (how many results were written
for the id: 1 unless the unit was re-run because its input or options changed or it had
failed), timings (submitted_at, started_at, finished_at, written_at: Unix seconds;
wall_s; timings_json per stage; peak_rss_mib of the unit process). Table ``runs``: one row
per ``run_batch`` call.

One writer: the driver process (tofcal.batch.run). WAL journal, ``synchronous=FULL``, one
transaction per unit, written only after the unit's files under ``RUN/units/<id>/`` are
complete, so a killed driver loses at most the units in flight.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import time
from pathlib import Path
from typing import Any

from ..errors import InputError

DB_NAME = "fleet.sqlite"
_COLUMN_RE = re.compile(r"^[a-z][a-z0-9_]*$")

_FIXED = {
    "id": "TEXT PRIMARY KEY", "seq": "INTEGER", "path": "TEXT", "input_hash": "TEXT", "options_hash": "TEXT",
    "status": "TEXT NOT NULL", "verdict": "TEXT", "error": "TEXT", "check_verdict": "TEXT", "gates_json": "TEXT",
    "failed_gates": "TEXT", "metrics_json": "TEXT", "std_json": "TEXT", "calib_json": "TEXT", "unit_dir": "TEXT",
    "worker": "TEXT", "run_id": "INTEGER", "attempts": "INTEGER NOT NULL DEFAULT 0", "submitted_at": "REAL",
    "started_at": "REAL", "finished_at": "REAL", "written_at": "REAL", "wall_s": "REAL", "timings_json": "TEXT",
    "peak_rss_mib": "REAL",
}
_JSON_FIELDS = {"gates_json": "gates", "metrics_json": "metrics", "std_json": "std", "calib_json": "calib",
                "timings_json": "timings"}


class Store:
    """The SQLite store of one run folder. Open it in the one writing process; readers may
    open it too (WAL lets them read while the driver writes)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, timeout=30.0)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            self.db.execute("CREATE TABLE IF NOT EXISTS units (" + ", ".join(f"{k} {v}" for k, v in _FIXED.items())
                            + ")")
            self.db.execute("CREATE TABLE IF NOT EXISTS runs (run_id INTEGER PRIMARY KEY AUTOINCREMENT, "
                            "started_at REAL, finished_at REAL, options_json TEXT, n_units INTEGER, "
                            "n_skipped INTEGER, n_done INTEGER, n_failed INTEGER, workers TEXT)")
        except sqlite3.DatabaseError as e:
            raise InputError(f"{self.path}: not a tofcal fleet database ({e})") from None
        self._columns = self._read_columns()

    def _read_columns(self) -> set[str]:
        return {r[1] for r in self.db.execute("PRAGMA table_info(units)")}

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # --- runs -----------------------------------------------------------------------------
    def start_run(self, options: dict[str, Any], n_units: int) -> int:
        cur = self.db.execute("INSERT INTO runs (started_at, options_json, n_units) VALUES (?, ?, ?)",
                              (time.time(), json.dumps(options, sort_keys=True), n_units))
        return int(cur.lastrowid)

    def finish_run(self, run_id: int, *, skipped: int, done: int, failed: int, workers: str) -> None:
        self.db.execute("UPDATE runs SET finished_at=?, n_skipped=?, n_done=?, n_failed=?, workers=? WHERE run_id=?",
                        (time.time(), skipped, done, failed, workers, run_id))

    # --- units ----------------------------------------------------------------------------
    def state(self) -> dict[str, tuple[str, str, str]]:
        """{id: (status, input_hash, options_hash)} of every unit written so far."""
        return {r[0]: (r[1], r[2], r[3]) for r in
                self.db.execute("SELECT id, status, input_hash, options_hash FROM units")}

    def write_unit(self, row: dict[str, Any]) -> None:
        """Insert or replace the row of ``row['id']`` in one transaction (``attempts`` + 1).

        row : the fixed fields (JSON ones given as objects under their short names: gates,
        metrics, std, calib, timings) and ``metrics`` {column: value} stored as REAL columns.
        """
        values: dict[str, Any] = {k: row.get(k) for k in _FIXED if k not in ("attempts",) and k in row}
        for col, key in _JSON_FIELDS.items():
            if key in row:
                values[col] = None if row[key] is None else json.dumps(row[key], sort_keys=True, allow_nan=True)
        values["written_at"] = time.time()
        metrics = row.get("metrics") or {}
        for name, v in metrics.items():
            if not _COLUMN_RE.match(name) or name in _FIXED:
                raise ValueError(f"bad metric column name {name!r}")
            values[name] = None if v is None else float(v)
        for name in self._columns:  # a re-run keeps no stale metric of an earlier result
            if name not in _FIXED and name not in values:
                values[name] = None
        cols = list(values)
        self.db.execute("BEGIN IMMEDIATE")
        try:
            for name in metrics:
                if name not in self._columns:
                    self.db.execute(f"ALTER TABLE units ADD COLUMN {name} REAL")
                    self._columns.add(name)
            sql = (f"INSERT INTO units ({', '.join(cols)}, attempts) VALUES ({', '.join('?' for _ in cols)}, 1) "
                   f"ON CONFLICT(id) DO UPDATE SET {', '.join(f'{c}=excluded.{c}' for c in cols if c != 'id')}, "
                   "attempts=units.attempts+1")
            self.db.execute(sql, [values[c] for c in cols])
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise

    def metric_columns(self) -> list[str]:
        """The REAL metric columns, in the order they were added."""
        return [r[1] for r in self.db.execute("PRAGMA table_info(units)") if r[1] not in _FIXED]

    def units(self, *, with_calib: bool = False) -> list[dict[str, Any]]:
        """Every row as a dict in run order (``seq``), JSON columns decoded under their short names."""
        cur = self.db.execute("SELECT * FROM units ORDER BY seq, id")
        names = [d[0] for d in cur.description]
        out = []
        for r in cur.fetchall():
            d = dict(zip(names, r))
            for col, key in _JSON_FIELDS.items():
                raw = d.pop(col)
                if key == "calib" and not with_calib:
                    continue
                d[key] = None if raw is None else json.loads(raw)
            out.append(d)
        return out


def open_store(run_dir: str | os.PathLike, *, must_exist: bool = False) -> Store:
    """The store of a run folder; with ``must_exist`` an InputError when there is none."""
    p = Path(run_dir) / DB_NAME
    if must_exist and not p.is_file():
        raise InputError(f"{run_dir}: no {DB_NAME} (not a tofcal batch run folder)")
    return Store(p)
