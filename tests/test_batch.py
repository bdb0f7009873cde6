"""tofcal batch on a real local Dask cluster: planted defects, resume, a killed driver, a killed worker.

One small fleet (tofcal.synth_fleet: 7 units of 8 views, 640x480 colour / 240x180 ToF;
2 good units and the 5 planted defects) is rendered once for the module; the batch runs
on a LocalCluster of 2 worker processes.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tofcal.batch.fleet import fleet_view
from tofcal.batch.run import run_batch
from tofcal.batch.store import open_store
from tofcal.synth_fleet import FleetSynthConfig, synthesize_fleet

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet") / "line"
    truth = synthesize_fleet(FleetSynthConfig(n_units=7, seed=5), out, jobs=2)
    return out, truth


@pytest.fixture(scope="module")
def first_run(fleet, tmp_path_factory):
    out, truth = fleet
    run = tmp_path_factory.mktemp("run") / "RUN"
    events = []
    res = run_batch(out, run, gates=out / "gates.toml", workers=2, on_progress=events.append)
    return run, res, events


def _rows(run: Path) -> dict[str, dict]:
    with open_store(run, must_exist=True) as st:
        return {r["id"]: r for r in st.units()}


def test_planted_defects_are_failed_or_flagged_and_good_units_pass(fleet, first_run):
    out, truth = fleet
    run, res, events = first_run
    defects = {u["id"]: u["defect"] for u in truth["units"]}
    assert res.total == 7 and res.skipped == 0 and res.done + res.failed == 7
    assert [e["event"] for e in events] == ["start"] + ["unit"] * 7
    rows = _rows(run)
    assert sorted(rows) == sorted(defects)  # one row per unit
    assert all(r["attempts"] == 1 for r in rows.values())
    view = fleet_view(run)
    flags = {u["id"]: set(u["flags"]) | ({"joint"} if u["joint_flag"] else set()) for u in view["units"]}
    for uid, defect in defects.items():
        r = rows[uid]
        gates = set((r["failed_gates"] or "").split(",")) - {""}
        if defect is None:
            assert (r["status"], r["verdict"], gates) == ("done", "pass", set()), (uid, r["error"], gates)
            assert not flags[uid], f"good unit {uid} flagged: {flags[uid]}"
            assert (Path(run) / "units" / uid / "calib.json").is_file()
            assert (Path(run) / "units" / uid / "report" / "report.html").is_file()
        elif defect == "truncated_image":
            u = next(u for u in truth["units"] if u["id"] == uid)
            assert r["status"] == "failed" and r["verdict"] is None
            assert str(out / u["truncated_file"]) in r["error"] and "truncated" in r["error"]
            assert "\n" not in r["error"]
        elif defect == "too_few_views":
            assert (r["status"], r["verdict"]) == ("done", "fail") and "capture_check" in gates
        elif defect == "decentred_lens":
            assert r["verdict"] == "fail" and gates & {"rgb.cx", "rgb.cy"}
            assert flags[uid] & {"rgb_cx", "rgb_cy"}
        elif defect == "loose_tof_mount":
            assert r["verdict"] == "fail" and gates & {"tof.t_mm", "tof.r_deg"}
            assert any(f.startswith(("tof_t", "tof_r")) for f in flags[uid])
        elif defect == "wrong_depth_offset":
            assert r["verdict"] == "fail" and "tof.depth_offset_mm" in gates
            assert "tof_depth_offset_mm" in flags[uid]
    parametric = {u for u, d in defects.items() if d in ("decentred_lens", "loose_tof_mount", "wrong_depth_offset")}
    assert parametric <= set(view["flagged"]) <= {u for u, d in defects.items() if d}
    # the metric columns are real SQL columns anyone can query
    db = sqlite3.connect(run / "fleet.sqlite")
    n = db.execute("SELECT count(*) FROM units WHERE status='done' AND rgb_fx > 0 AND tof_tx_mm IS NOT NULL").fetchone()
    assert n[0] == res.done


def test_resume_skips_done_units_and_redoes_changed_or_failed(fleet, first_run, capsys):
    from tofcal.cli import main

    out, truth = fleet
    run, res, _ = first_run
    before = _rows(run)
    good = sorted(u["id"] for u in truth["units"] if u["defect"] is None)
    touched = out / good[0] / "rgb" / "0000.png"
    os.utime(touched, ns=(time.time_ns(), time.time_ns()))  # same bytes, new mtime: the input changed
    capsys.readouterr()
    code = main(["--quiet", "batch", str(out), "-o", str(run), "--gates", str(out / "gates.toml"), "--workers", "2",
                 "--json"])
    assert code == 3  # failed units remain
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    failed_before = sorted(u for u, r in before.items() if r["status"] == "failed")
    assert sorted(x["id"] for x in lines) == sorted([good[0]] + failed_before)
    after = _rows(run)
    assert sorted(after) == sorted(before)
    for uid, r in after.items():
        rerun = uid == good[0] or uid in failed_before
        assert r["attempts"] == (2 if rerun else 1), uid
        if not rerun:  # not recomputed: the row is the first run's
            assert r["finished_at"] == before[uid]["finished_at"]
    assert after[good[0]]["status"] == "done" and after[good[0]]["verdict"] == "pass"


def _cli(*args: str) -> list[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return [sys.executable, "-m", "tofcal", *args], env


def _manifest(tmp_path: Path, out: Path, ids: list[str]) -> Path:
    m = tmp_path / "units.csv"
    m.write_text("id,path\n" + "".join(f"{u},{out / u}\n" for u in ids))
    return m


def test_driver_killed_mid_run_loses_nothing_and_does_nothing_twice(fleet, tmp_path):
    out, truth = fleet
    ids = sorted(u["id"] for u in truth["units"] if u["defect"] in (None, "wrong_depth_offset"))
    manifest = _manifest(tmp_path, out, ids)
    run = tmp_path / "RUN"
    cmd, env = _cli("--quiet", "batch", str(manifest), "-o", str(run), "--gates", str(out / "gates.toml"),
                    "--workers", "2")
    log = tmp_path / "stderr.txt"
    with open(log, "wb") as err:
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    n_rows, t0 = 0, time.time()
    try:
        while time.time() - t0 < 180 and p.poll() is None:
            if (run / "fleet.sqlite").is_file():
                try:
                    with sqlite3.connect(f"file:{run / 'fleet.sqlite'}?mode=ro", uri=True) as db:
                        n_rows = db.execute("SELECT count(*) FROM units").fetchone()[0]
                except sqlite3.OperationalError:  # the table is being created
                    n_rows = 0
                if n_rows:
                    break
            time.sleep(0.1)
    finally:
        os.killpg(p.pid, signal.SIGKILL)  # the driver, its cluster and the unit processes at once
        p.wait()
    assert n_rows >= 1, log.read_text()[-2000:]
    written = _rows(run)
    assert 1 <= len(written) < len(ids)  # killed mid-run
    res = run_batch(manifest, run, gates=out / "gates.toml", workers=2)
    assert res.skipped == len(written) and res.done == len(ids) - len(written) and res.failed == 0
    rows = _rows(run)
    assert sorted(rows) == ids and all(r["status"] == "done" for r in rows.values())
    assert all(r["attempts"] == 1 for r in rows.values())  # nothing written twice
    for uid, r in written.items():
        assert rows[uid]["finished_at"] == r["finished_at"]


def _unit_workers() -> list[int]:
    """pids of this process's Dask worker processes that run a unit process now."""
    import psutil

    me = psutil.Process()
    out = []
    for ch in me.children():
        try:
            if any("tofcal.batch.unit" in " ".join(g.cmdline()) for g in ch.children()):
                out.append(ch.pid)
        except psutil.Error:
            pass
    return out


def test_worker_killed_mid_unit_the_unit_is_redone(fleet, tmp_path):
    out, truth = fleet
    ids = sorted(u["id"] for u in truth["units"] if u["defect"] in (None, "wrong_depth_offset"))
    killed: list[int] = []

    def on_progress(e):
        if e["event"] == "unit" and not killed:
            pids = _unit_workers()
            if pids:
                os.kill(pids[0], signal.SIGKILL)  # a Dask worker with a unit in flight
                killed.append(pids[0])

    res = run_batch(_manifest(tmp_path, out, ids), tmp_path / "RUN", gates=out / "gates.toml", workers=2,
                    on_progress=on_progress)
    assert killed, "no busy worker found to kill"
    rows = _rows(tmp_path / "RUN")
    assert sorted(rows) == ids and res.done == len(ids)
    assert all(r["status"] == "done" and r["attempts"] == 1 for r in rows.values()), \
        {u: r["error"] for u, r in rows.items()}


def test_on_an_existing_cluster_a_crash_and_a_hang_are_recorded_and_the_rest_is_the_same(fleet, first_run,
                                                                                          tmp_path, monkeypatch):
    """--scheduler ADDRESS: the same numbers as the local cluster's; a unit that kills its
    process and one that hangs are recorded and the batch goes on."""
    import logging

    from dask.distributed import LocalCluster

    out, truth = fleet
    run0, _, _ = first_run
    good = next(u["id"] for u in truth["units"] if u["defect"] is None)
    units = ["crash", "hang", "crash2"]
    for name in units:  # links to a good unit's set under other ids; the hooks stop them before any work
        (tmp_path / name).symlink_to(out / good, target_is_directory=True)
    m = tmp_path / "units.json"
    m.write_text(json.dumps({"units": [{"id": n, "path": str(tmp_path / n)} for n in units]
                             + [{"id": good, "path": str(out / good), "time_limit_s": 600}]}))
    monkeypatch.setenv("TOFCAL_BATCH_TEST_HOOK", "crash:exit,hang:hang,crash2:exit")  # before the workers start
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      silence_logs=logging.ERROR) as cluster:
        res = run_batch(m, tmp_path / "RUN", gates=out / "gates.toml", scheduler=cluster.scheduler_address,
                        time_limit_s=3)
    assert res.workers.startswith(cluster.scheduler_address)
    rows = _rows(tmp_path / "RUN")
    assert sorted(rows) == sorted(units + [good]) and res.failed == 3 and res.done == 1
    for n in ("crash", "crash2"):  # the next unit of that worker gets a fresh unit process
        assert rows[n]["status"] == "failed" and rows[n]["error"].endswith("the unit process died (exit code 3)")
        assert rows[n]["error"].startswith(str(tmp_path / n))
    assert rows["hang"]["status"] == "failed" and "stopped after the time limit of 3 s" in rows["hang"]["error"]
    assert 3 <= rows["hang"]["wall_s"] < 30
    before = _rows(run0)[good]
    assert rows[good]["metrics"] == before["metrics"] and rows[good]["verdict"] == before["verdict"] == "pass"
