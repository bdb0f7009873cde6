"""The job of one unit, and the process it runs in.

:func:`run_unit` is the per-unit pipeline on the library (no CLI): check every input file
decodes, detect (one process), capture-check with the run's limits, calibrate the rig
(:func:`tofcal.calibrate.calibrate_rig`), evaluate the gates, write ``RUN/units/<id>/``
(detections.json, check.json, calib.json, report/{report.html, summary.json, report.md}, each
atomically) and return a plain dict: status, verdict, gates, metrics, the calib dict,
timings. It never raises for a bad unit: a failure is ``status: failed`` with a one-line
``error``.

On a Dask worker, :func:`dask_unit` runs it in a child process of the worker (one per worker
thread, kept between units, :class:`UnitRunner`), so a unit that hangs is killed after the
time limit and a unit that crashes the interpreter takes only the child down; the child dies
with its worker (PR_SET_PDEATHSIG). Only the task dict (paths, options) and the result dict
travel.
"""

from __future__ import annotations

import os
import resource
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..depth_model import depth_param_names

#: test hooks: TOFCAL_BATCH_TEST_HOOK="unit-0003:exit,unit-0004:hang" (tests only)
HOOK_ENV = "TOFCAL_BATCH_TEST_HOOK"


# --- metrics -----------------------------------------------------------------------------------
def _col(name: str) -> str:
    import re

    return re.sub(r"[^a-z0-9_]", "_", name.lower())


def unit_metrics(results: dict[str, Any]) -> tuple[dict[str, float | None], dict[str, float | None]]:
    """(metrics, standard errors) of a results dict, named as the store's columns: per camera
    ``<cam>_fx, _fy, _cx, _cy, _rms_px``; per non-reference camera its pose to the reference
    ``<cam>_tx_mm .. _tz_mm, <cam>_rx_deg .. _rz_deg`` (rotation vector, deg); per ToF camera
    ``<cam>_depth_<param>`` (``<cam>_depth_offset_mm``, ``<cam>_depth_scale``); ``rig_rms_px``."""
    from ..formats.results import rig_view
    from ..report.stats import camera_errors, rig_errors

    view = rig_view(results)
    m: dict[str, float | None] = {}
    s: dict[str, float | None] = {}
    for name, cam in view["cameras"].items():
        c = _col(name)
        K = np.asarray(cam["K"], float)
        std = cam.get("std") or {}
        for k, v in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
            m[f"{c}_{k}"], s[f"{c}_{k}"] = float(v), std.get(k)
        m[f"{c}_rms_px"] = camera_errors(results, name).get("rms_px")
        ext = cam.get("extrinsics")
        if name != view["reference"] and ext:
            st, sr = ext.get("std_t_mm") or [None] * 3, ext.get("std_rvec_deg") or [None] * 3
            for i, ax in enumerate("xyz"):
                m[f"{c}_t{ax}_mm"], s[f"{c}_t{ax}_mm"] = float(ext["t_mm"][i]), st[i]
                m[f"{c}_r{ax}_deg"], s[f"{c}_r{ax}_deg"] = float(np.degrees(ext["rvec"][i])), sr[i]
        dm = cam.get("depth_model")
        if cam.get("kind") == "tof" and dm and dm.get("estimated", True):
            dstd = dm.get("std") or {}
            for k in depth_param_names(dm):
                m[f"{c}_depth_{_col(k)}"], s[f"{c}_depth_{_col(k)}"] = float(dm[k]), dstd.get(k)
    m["rig_rms_px"] = (rig_errors(results) or {}).get("rms_px")
    return m, s


# --- the pipeline ------------------------------------------------------------------------------
def _staged_set(task: dict[str, Any], unit_dir: Path) -> Path:
    """The unit's set, or (with a per-unit rig.toml) a folder of links to its camera folders
    plus that rig.toml, under ``unit_dir/set``."""
    src = Path(task["path"])
    if not task.get("rig_toml"):
        return src
    stage = unit_dir / "set"
    stage.mkdir(parents=True, exist_ok=True)
    for d in src.iterdir():
        link = stage / d.name
        if d.is_dir() and not link.exists():
            link.symlink_to(d.resolve(), target_is_directory=True)
    from ..formats.results import write_text_atomic

    write_text_atomic(stage / "rig.toml", Path(task["rig_toml"]).read_text(encoding="utf-8"))
    return stage


def _check_files(cs) -> None:
    """InputError naming the first input image that does not decode (a truncated file)."""
    from ..capture import read_depth, read_image

    for v in cs.views:
        for key, p in v.files.items():
            if cs.stream_types.get(key) == "depth":
                read_depth(p, unit_mm=cs.config.depth_unit_mm)
            else:
                read_image(p)


def run_unit(task: dict[str, Any]) -> dict[str, Any]:
    """Run one unit (see the module docstring); ``task``: id, path, rig_toml, unit_dir,
    board, gates {fail_if, fail_if_absolute, baseline, check}, report_plots."""
    from ..errors import TofcalError

    t_start = time.time()
    timings: dict[str, float] = {}
    uid = task["id"]
    unit_dir = Path(task["unit_dir"])
    res: dict[str, Any] = {"id": uid, "status": "failed", "verdict": None, "error": None, "started_at": t_start,
                           "worker": f"{os.uname().nodename}:{os.getpid()}"}
    hook = _hook(uid)
    try:
        if hook == "exit":
            os._exit(3)
        if hook == "hang":
            time.sleep(1e6)
        res.update(_pipeline(task, unit_dir, timings))
    except TofcalError as e:
        res["error"] = str(e).splitlines()[0] if str(e) else type(e).__name__
    except Exception as e:  # a bug must not stop the batch: record it on the unit
        res["error"] = f"internal error: {type(e).__name__}: {e}".splitlines()[0]
    res["finished_at"] = time.time()
    res["wall_s"] = res["finished_at"] - t_start
    res["timings"] = timings
    res["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return res


def _hook(uid: str) -> str | None:
    for item in os.environ.get(HOOK_ENV, "").split(","):
        k, _, v = item.partition(":")
        if k == uid:
            return v
    return None


def _pipeline(task: dict[str, Any], unit_dir: Path, timings: dict[str, float]) -> dict[str, Any]:
    from ..board import Board
    from ..calibrate import RigJobOptions, calibrate_rig
    from ..capture import board_for
    from ..capture import load_capture_set
    from ..check.run import run_check
    from ..check.thresholds import resolve_thresholds
    from ..detect.stage import detect_set
    from ..formats.results import strict_jsonable, write_json_atomic, write_results
    from ..report import build_summary
    from ..report.gates import evaluate_gates

    t = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[name] = now - t
        t = now

    unit_dir.mkdir(parents=True, exist_ok=True)
    cs = load_capture_set(_staged_set(task, unit_dir))
    board = Board.parse(task["board"]) if task.get("board") else board_for(None, cs.root)
    _check_files(cs)
    lap("load_s")
    ds = detect_set(cs, board, jobs=1, progress=False)
    det_path = ds.save(unit_dir / "detections.json")
    lap("detect_s")
    gates = task.get("gates") or {}
    th = resolve_thresholds(rig_check={**(cs.config.raw.get("check") or {}), **(gates.get("check") or {})})
    check = run_check(cs, board, thresholds=th, detection_set=ds, jobs=1, show_progress=False)
    write_json_atomic(unit_dir / "check.json", strict_jsonable(check.to_dict()))
    lap("check_s")
    job = calibrate_rig(cs, board, RigJobOptions(jobs=1, detections=str(det_path)))
    write_results(unit_dir / "calib.json", job.results)
    lap("calibrate_s")
    baseline = gates.get("baseline")
    summary = build_summary(job.results, source=str(unit_dir / "calib.json"),
                            baselines=[baseline] if baseline else [], gates=list(gates.get("fail_if") or []))
    if gates.get("fail_if_absolute"):
        summary["gates"] = list(summary["gates"]) + strict_jsonable(
            evaluate_gates(list(gates["fail_if_absolute"]), job.results, None))
    check_fail = [a["message"] for a in check.summary["advice"] if a["level"] == "FAIL"]
    gate_rows = [{"gate": "capture_check", "metric": "capture_check", "passed": check.verdict != "FAIL",
                  "ours": check.verdict, "note": "; ".join(check_fail)}]
    gate_rows += [{k: g.get(k) for k in ("gate", "metric", "camera", "ours", "baseline", "change", "limit",
                                         "passed", "note")} for g in summary["gates"]]
    _write_report(unit_dir / "report", summary, job.results, bool(task.get("report_plots")), cs.root)
    lap("report_s")
    metrics, std = unit_metrics(job.results)
    failed = [g["metric"] for g in gate_rows if not g["passed"]]
    return {"status": "done", "verdict": "fail" if failed else "pass", "check_verdict": check.verdict,
            "gates": gate_rows, "failed_gates": ",".join(failed) or None, "metrics": metrics, "std": std,
            "calib": job.results, "n_warnings": len(job.warnings)}


def _write_report(out: Path, summary: dict[str, Any], results: dict[str, Any], plots: bool, root: Path) -> None:
    from ..report.html import write_report_dir

    figs: list = []
    if plots:
        from ..report.plots import make_plots

        figs, notes = make_plots(results, root=root)
        summary["notes"] = list(summary.get("notes") or []) + notes
    write_report_dir(out, summary, figs, force=True)


# --- the unit process --------------------------------------------------------------------------
def _child_main() -> None:
    """The unit process: read tasks on stdin, run them, send results on the original stdout
    (stdout itself goes to stderr, so nothing the libraries print can corrupt the channel)."""
    import ctypes
    import signal
    from multiprocessing.connection import Connection

    try:  # die with the worker that started us (Linux)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    out_fd = os.dup(1)
    os.dup2(2, 1)
    inp, outp = Connection(os.dup(0), writable=False), Connection(out_fd, readable=False)
    # import the pipeline before saying ready: the time limit then measures a unit's own work
    from .. import calibrate, report  # noqa: F401
    from ..check import run  # noqa: F401
    from ..detect import stage  # noqa: F401

    outp.send("ready")
    while True:
        try:
            task = inp.recv()
        except (EOFError, OSError):
            return
        outp.send(run_unit(task))


class UnitRunner:
    """A child process (``python -m tofcal.batch.unit``) that runs units one at a time; it is
    started on first use, and killed and restarted after a unit that times out or dies."""

    def __init__(self) -> None:
        self.proc = None
        self._send = self._recv = None

    def _start(self) -> None:
        import subprocess
        from multiprocessing.connection import Connection

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen([sys.executable, "-m", "tofcal.batch.unit"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env)
        self._send = Connection(os.dup(self.proc.stdin.fileno()), readable=False)
        self._recv = Connection(os.dup(self.proc.stdout.fileno()), writable=False)
        self.proc.stdin.close()
        self.proc.stdout.close()
        try:
            ok = self._recv.poll(300.0) and self._recv.recv() == "ready"
        except (EOFError, OSError):
            ok = False
        if not ok:
            rc = self.proc.poll()
            self.stop()
            raise RuntimeError(f"the unit process did not start (exit code {rc})")

    def stop(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            for c in (self._send, self._recv):
                try:
                    c.close()
                except OSError:
                    pass
        self.proc = None

    def run(self, task: dict[str, Any], time_limit_s: float | None) -> dict[str, Any]:
        t0 = time.time()
        if self.proc is None or self.proc.poll() is not None:
            self.stop()
            try:
                self._start()
            except RuntimeError as e:
                return {"id": task["id"], "status": "failed", "verdict": None, "started_at": t0, "timings": {},
                        "error": f"{task['path']}: {e}", "finished_at": time.time()}
        t0 = time.time()
        base = {"id": task["id"], "status": "failed", "verdict": None, "started_at": t0,
                "worker": f"{os.uname().nodename}:{self.proc.pid}", "timings": {}}
        try:
            self._send.send(task)
            ready = self._recv.poll(time_limit_s)
        except OSError as e:
            self.stop()
            return {**base, "error": f"{task['path']}: unit process lost ({e})", "finished_at": time.time()}
        if not ready:
            self.stop()
            now = time.time()
            return {**base, "error": f"{task['path']}: stopped after the time limit of {time_limit_s:g} s",
                    "finished_at": now, "wall_s": now - t0}
        try:
            return self._recv.recv()
        except (EOFError, OSError):
            rc = self.proc.wait()
            self.stop()
            now = time.time()
            how = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
            return {**base, "error": f"{task['path']}: the unit process died ({how})", "finished_at": now,
                    "wall_s": now - t0}


_local = threading.local()


def dask_unit(task: dict[str, Any]) -> dict[str, Any]:
    """The task a Dask worker runs: the unit in this worker thread's :class:`UnitRunner`."""
    runner = getattr(_local, "runner", None)
    if runner is None:
        runner = _local.runner = UnitRunner()
    return runner.run(task, task.get("time_limit_s"))


def noop(x: Any) -> Any:
    """A task that does nothing (the bench's scheduler-overhead measurement)."""
    return x


if __name__ == "__main__":
    _child_main()
