"""Fleet benchmark (issue 17): a synthetic line through `run_batch` on a local Dask cluster.

    python bench/fleet.py [--units 50] [--seed 1] [--subset 8] [--out bench/fleet_results.json]

Measures, on one machine:
- flags vs truth: on a fleet of ``--units`` units with the 5 planted defects, which units the
  fleet view flags and which the gates fail, against fleet_truth.json (2 workers);
- throughput: units per minute with 1 and with 2 workers on the same ``--subset`` good units
  (cluster start-up included and reported apart);
- memory: peak RSS of the unit processes (from the store) and of the Dask worker processes
  (sampled during the run);
- scheduler overhead: per no-op task on the same cluster, and per unit the worker time not
  spent inside a unit's job.
Writes everything to ``--out`` (JSON) with the machine's load average at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


class _RssSampler:
    """Peak RSS (MiB) of this process's direct children (the Dask worker processes), sampled."""

    def __init__(self, every_s: float = 0.5):
        import psutil

        self.me, self.every, self.peak, self._stop = psutil.Process(), every_s, {}, threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        import psutil

        while not self._stop.is_set():
            for ch in self.me.children():
                try:
                    if "tofcal.batch.unit" in " ".join(ch.cmdline()):
                        continue
                    self.peak[ch.pid] = max(self.peak.get(ch.pid, 0.0), ch.memory_info().rss / 2**20)
                except psutil.Error:
                    pass
            self._stop.wait(self.every)

    def __enter__(self):
        self.t.start()
        return self

    def __exit__(self, *a):
        self._stop.set()
        self.t.join()


def _batch(units, run: Path, gates: Path, workers: int) -> dict:
    from tofcal.batch.run import run_batch
    from tofcal.batch.store import open_store

    if run.exists():
        shutil.rmtree(run)
    first = {}

    def on_progress(e):
        if e["event"] == "unit" and not first:
            first["t"] = e["elapsed_s"]

    with _RssSampler() as rss:
        res = run_batch(units, run, gates=gates, workers=workers, on_progress=on_progress)
    with open_store(run) as st:
        rows = st.units()
    unit_s = [r["wall_s"] for r in rows if r["wall_s"] is not None]
    n = len(rows)
    starts = [r["started_at"] for r in rows if r.get("started_at")]
    ends = [r["written_at"] for r in rows if r.get("written_at")]
    span = (max(ends) - min(starts)) if starts and ends else res.wall_s
    return {"workers": workers, "units": n, "done": res.done, "failed": res.failed, "wall_s": res.wall_s,
            "units_per_min": res.units_per_min, "span_first_start_to_last_write_s": span,
            "units_per_min_excluding_startup": 60.0 * n / span if span > 0 else None,
            "first_unit_after_s": first.get("t"), "mean_unit_s": sum(unit_s) / len(unit_s) if unit_s else None,
            "overhead_per_unit_s": (span * workers - sum(unit_s)) / n if n else None,
            "unit_process_peak_rss_mib": max((r["peak_rss_mib"] or 0) for r in rows),
            "worker_peak_rss_mib": sorted(round(v, 1) for v in rss.peak.values()),
            "stage_mean_s": {k: sum((r["timings"] or {}).get(k, 0.0) for r in rows if r["status"] == "done")
                             / max(1, sum(r["status"] == "done" for r in rows))
                             for k in ("load_s", "detect_s", "check_s", "calibrate_s", "report_s")}}


def _noop_overhead(n_tasks: int = 200) -> dict:
    import logging

    from dask.distributed import Client, LocalCluster, as_completed

    from tofcal.batch.unit import noop

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.submit(noop, 0, pure=False).result()
        t0 = time.perf_counter()
        futs = [client.submit(noop, {"id": i, "path": f"/line/u{i}"}, pure=False) for i in range(n_tasks)]
        for f in as_completed(futs):
            f.result()
        dt = time.perf_counter() - t0
    return {"tasks": n_tasks, "wall_s": dt, "per_task_ms": 1000 * dt / n_tasks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--subset", type=int, default=8, help="good units timed with 1 and 2 workers")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "fleet_results.json")
    ap.add_argument("--work", type=Path, default=REPO / "bench" / "out" / "fleet")
    a = ap.parse_args()

    from tofcal.batch.fleet import fleet_view
    from tofcal.batch.units import Unit
    from tofcal.synth_fleet import FleetSynthConfig, synthesize_fleet

    out = {"load_avg_start": os.getloadavg(), "cpus": os.cpu_count(), "units": a.units, "seed": a.seed}
    line = a.work / "line"
    t0 = time.perf_counter()
    truth = synthesize_fleet(FleetSynthConfig(n_units=a.units, seed=a.seed), line, force=True, jobs=2)
    out["render_s"] = time.perf_counter() - t0
    print(f"rendered {a.units} units in {out['render_s']:.0f} s", file=sys.stderr)

    # flags and gates vs truth, 2 workers, every unit
    full = _batch(line, a.work / "RUN", line / "gates.toml", 2)
    view = fleet_view(a.work / "RUN")
    defects = {u["id"]: u["defect"] for u in truth["units"]}
    by = {u["id"]: u for u in view["units"]}
    caught, false_flags, false_fails = {}, [], []
    for uid, d in defects.items():
        u = by[uid]
        failed = u["status"] == "failed" or u["verdict"] == "fail"
        if d is None:
            if u["flagged"]:
                false_flags.append(uid)
            if failed:
                false_fails.append({"id": uid, "gates": u["failed_gates"], "error": u["error"]})
        else:
            caught[uid] = {"defect": d, "status": u["status"], "verdict": u["verdict"],
                           "failed_gates": u["failed_gates"], "error": u["error"], "flags": u["flags"],
                           "joint": u["joint_flag"], "caught": bool(failed or u["flagged"])}
    parametric = {uid for uid, d in defects.items() if d in ("decentred_lens", "loose_tof_mount",
                                                             "wrong_depth_offset")}
    out["fleet"] = {**full, "flagged": view["flagged"], "flagged_equals_parametric_defects":
                    set(view["flagged"]) == parametric, "defects": caught, "good_units_flagged": false_flags,
                    "good_units_failed": false_fails, "yield": view["yield"], "drift": view["drift"]}
    print(json.dumps({k: out["fleet"][k] for k in ("units_per_min", "flagged", "good_units_flagged",
                                                    "good_units_failed")}), file=sys.stderr)

    # throughput: the same good units with 1 and 2 workers
    good = [Unit(u, line / u) for u, d in defects.items() if d is None][: a.subset]
    out["throughput"] = {str(w): _batch(good, a.work / f"RUN-{w}w", line / "gates.toml", w) for w in (1, 2)}
    r1, r2 = (out["throughput"][k]["units_per_min_excluding_startup"] for k in ("1", "2"))
    out["throughput"]["speedup_2_over_1"] = r2 / r1 if r1 else None
    out["scheduler_noop"] = _noop_overhead()
    out["load_avg_end"] = os.getloadavg()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2, default=str) + "\n")
    print(f"Wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
