"""Hostile input and faults at the command line (issue 16): broken files give one line on
stderr, exit 1 and no traceback, and leave the -o target as it was; a run SIGKILLed during
detection, the solve or the write leaves the earlier output file or the complete new one
(never a partial one, and no temp file once the next run has written); a detection worker
that dies under --jobs becomes a warning naming the file and the view, not a traceback.

Real processes (subprocess, with timeouts: no hang) where a crash or a kill is the point;
the CLI in-process elsewhere. One small synthetic set (6 views, 640x480 RGB, 160x120 ToF).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from hostile import dumps_json, dumps_toml, mutated_bytes, mutated_tree

REPO = Path(__file__).resolve().parents[1]
BOARD = "checkerboard:9x6:40:480x360"
FEW = settings(max_examples=15, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example])


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("TOFCAL_TEST_WORKER_CRASH", None)  # the crash hook only where a test sets it
    env.update(PYTHONPATH=str(REPO), **extra)
    return env


def _tofcal(*args, timeout: float = 120, **env: str) -> subprocess.CompletedProcess:
    """The CLI in a real process; TimeoutExpired (a hang) fails the test."""
    return subprocess.run([sys.executable, "-m", "tofcal", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=_env(**env), cwd=REPO)


def _main(*args) -> tuple[int, str, str]:
    """The CLI in this process (usable inside @given, unlike the capsys fixture)."""
    from tofcal.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def _one_error_line(err: str, names: Path | None = None) -> str:
    """The last stderr line: 'tofcal: error: <file>: ...', no traceback, no internal error."""
    assert "Traceback" not in err and "internal error" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("tofcal: error: "), err
    if names is not None:
        assert str(names) in lines[-1], lines[-1]
    return lines[-1]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory) -> Path:
    from tofcal.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("hostile_cli") / "set"
    synthesize(SynthConfig(board=BOARD, n_views=6, seed=0, rgb_size=(640, 480), tof_size=(160, 120)), root)
    (root / "truth.json").unlink()
    return root


@pytest.fixture(scope="module")
def good_calib(tmp_path_factory) -> Path:
    from test_rig_results import stereo_v1

    from tofcal.formats.results import write_results

    return write_results(tmp_path_factory.mktemp("calib") / "calib.json", stereo_v1())


# --- broken files at the command line --------------------------------------------------------------

def test_report_and_export_of_mutated_results(tmp_path, good_calib):
    """report / export of a hand-broken calib.json: exit 0, or exit 1 with one line naming it;
    the earlier export files are byte-identical after a failed export, no temp file is left."""
    from test_rig_results import stereo_v1

    out = tmp_path / "out"
    code, _, err = _main("export", good_calib, "-f", "ros", "-o", out / "cam.yaml")
    assert code == 0, err
    before = _snapshot(out)
    bad = tmp_path / "bad.json"

    @FEW
    @given(mutated_tree(stereo_v1(), focus=("cameras", "extrinsics", "stereo", "residuals", "views")))
    def run(t):
        bad.write_text(dumps_json(t))
        code, _, err = _main("report", bad)
        if code != 0:
            assert code == 1 and _one_error_line(err, bad)
        code, _, err = _main("export", bad, "-f", "ros", "-o", out / "cam.yaml", "--force")
        if code != 0:
            assert code in (1, 2) and _one_error_line(err, bad)
            assert _snapshot(out) == before  # a failed export replaced nothing
        else:
            before.update(_snapshot(out))
        assert not list(out.glob(".*.tmp"))

    run()


def test_report_with_mutated_gates_and_baseline(tmp_path, good_calib):
    gates = tmp_path / "gates.toml"
    base = tmp_path / "base.yaml"
    code, _, err = _main("export", good_calib, "-f", "opencv", "--camera", "rgb", "-o", base)
    assert code == 0, err
    base_text = base.read_bytes()

    @FEW
    @given(mutated_tree({"fail_if": ["rms_px>+10%", "t_mm>2"]}), mutated_bytes(base_text))
    def run(g, b):
        gates.write_text(dumps_toml(g))
        base.write_bytes(b)
        code, _, err = _main("report", good_calib, "--gates", gates)
        assert code in (0, 3) or (code in (1, 2) and _one_error_line(err)), err
        code, _, err = _main("report", good_calib, "--baseline", base)
        assert code == 0 or (code == 1 and _one_error_line(err, base)), err

    run()


@pytest.mark.parametrize("name, text", [
    # a matrix with rows and no cols: cv2.FileNode.mat() asserted, and on some files corrupted
    # the heap ("malloc(): invalid size", the process killed by SIGABRT)
    ("no_cols.yaml", "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   dt: d\n"
                     "   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nimage_width: 640\nimage_height: 480\n"),
    ("nan_width.yaml", "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                       "   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nimage_width: .nan\nimage_height: 480\n"),
    ("ros_word.yaml", "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                      "  data: [500, 0, 320, 0, abc, 240, 0, 0, 1]\ndistortion_model: plumb_bob\n"
                      "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n"),
])
def test_bad_foreign_calibration_in_a_real_process(tmp_path, name, text):
    """Before: cv2.error / ValueError surfaced as 'internal error' lines (or the process died)."""
    p = tmp_path / name
    p.write_text(text)
    r = _tofcal("export", p, "-f", "json", "-o", tmp_path / "o.json", timeout=60)
    assert r.returncode == 1 and r.stdout == "", (r.returncode, r.stderr)
    assert _one_error_line(r.stderr, p).startswith(f"tofcal: error: {p}: ")
    assert not (tmp_path / "o.json").exists()


def test_bad_rig_toml_and_detections_at_the_command_line(tmp_path, synth_set):
    """calibrate with a broken rig.toml or --detections fails fast, naming the file, and the
    earlier -o file stays as it was."""
    root = tmp_path / "set"
    shutil.copytree(synth_set, root)
    out = tmp_path / "calib.json"
    out.write_text("earlier")
    for text in ("[depth]\nunit_mm = nan\n", "board = \"checkerboard:9x6:40\"\n[tof]\nfrequencies_mhz = [inf]\n",
                 "\xff\xfe"):
        (root / "rig.toml").write_bytes(text.encode("latin-1"))
        code, _, err = _main("calibrate", "stereo", root, "-o", out, "--force")
        assert code == 1 and _one_error_line(err, root / "rig.toml"), err
    (root / "rig.toml").write_text(f'board = "{BOARD}"\n')
    det = tmp_path / "det.json"
    det.write_text(json.dumps({"schema": "tofcal.detections", "schema_version": 1, "board": {"spec": 7},
                               "detections": []}))
    code, _, err = _main("calibrate", "stereo", root, "--detections", det, "-o", out, "--force")
    assert code == 1 and _one_error_line(err, det), err
    assert out.read_text() == "earlier"


# --- kill safety ------------------------------------------------------------------------------------

def _start(args, **env) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tofcal", *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=_env(**env), cwd=REPO, start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the command (as kill -9 would), then its leftover detection workers (its own
    process group: only processes this test started)."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.stderr.close()


def _check_output(path: Path, earlier: bytes, load) -> str:
    """The -o file after a kill: the earlier bytes, or a complete new file that loads."""
    now = path.read_bytes()
    if now == earlier:
        return "earlier"
    load(path)
    return "new"


def _kill_during(args, out: Path, load, fractions, full_s: float) -> list[str]:
    earlier = out.read_bytes()
    seen = []
    for f in fractions:
        proc = _start(args)
        time.sleep(f * full_s)
        _kill(proc)
        seen.append(_check_output(out, earlier, load))
        earlier = out.read_bytes()
    return seen


def _kill_in_the_write(args, out: Path, load, *, tries: int = 3) -> bool:
    """Kill the command the moment its temp file appears (the write itself): True when a temp
    file was seen and the process killed before its rename."""
    earlier = out.read_bytes()
    pattern = f".{out.name}.*.tmp"
    for _ in range(tries):
        stale = set(out.parent.glob(pattern))  # left by an earlier kill: not this run's write
        proc = _start(args)
        caught = False
        while proc.poll() is None:
            if set(out.parent.glob(pattern)) - stale:
                _kill(proc)
                caught = True
                break
            time.sleep(0.0005)
        if not caught:
            proc.wait(timeout=30)
            proc.stderr.close()
        _check_output(out, earlier, load)
        if caught:
            return True
        earlier = out.read_bytes()
    return False


def test_calibrate_killed_at_any_point_leaves_the_earlier_or_the_new_file(tmp_path, synth_set):
    from tofcal.formats.results import read_results

    out = tmp_path / "out" / "calib.json"
    t0 = time.monotonic()
    r = _tofcal("calibrate", "stereo", synth_set, "-o", out, "--fix-k3", timeout=300)
    full_s = time.monotonic() - t0  # one whole run, detection + solve + write, on this machine now
    assert r.returncode == 0, r.stderr
    args = ["calibrate", "stereo", synth_set, "-o", out, "--force"]
    # spread over the run: start-up and detection, the solve, the last moments (the write)
    seen = _kill_during(args, out, read_results, (0.2, 0.5, 0.8, 0.95), full_s)
    assert set(seen) <= {"earlier", "new"}
    _kill_in_the_write(args, out, read_results, tries=2)  # may leave a temp file: the next run removes it
    read_results(out)
    r = _tofcal("calibrate", "stereo", synth_set, "-o", out, "--force", timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.parent.iterdir()) == ["calib.json"]  # the next run cleaned up
    read_results(out)


def test_detect_killed_keeps_the_detections_cache_whole(tmp_path, synth_set):
    from tofcal.detect.stage import DetectionSet

    root = tmp_path / "set"
    shutil.copytree(synth_set, root)
    cache = root / "detections.json"
    t0 = time.monotonic()
    r = _tofcal("detect", root, "--jobs", "2", timeout=300)
    full_s = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    args = ["detect", root, "--jobs", "2", "--no-cache"]
    assert set(_kill_during(args, cache, DetectionSet.load, (0.5, 0.95), full_s)) <= {"earlier", "new"}
    _kill_in_the_write(args, cache, DetectionSet.load, tries=1)
    r = _tofcal("detect", root, timeout=300)
    assert r.returncode == 0, r.stderr
    assert not list(root.glob(".*.tmp"))
    DetectionSet.load(cache)


def test_a_killed_writers_temp_file_is_removed_by_the_next_write(tmp_path):
    """The temp file a SIGKILLed write leaves (its pid no longer runs) goes with the next
    write of the same file; another live process's temp file stays."""
    from tofcal.formats.results import write_text_atomic

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    target = tmp_path / "calib.json"
    stale = tmp_path / f".calib.json.{dead.pid}.abc123.tmp"
    stale.write_text("half")
    live = tmp_path / f".calib.json.{os.getppid()}.def456.tmp"  # our parent runs: not ours to remove
    live.write_text("in progress")
    write_text_atomic(target, "new")
    assert target.read_text() == "new" and not stale.exists() and live.exists()


# --- a crashing detection worker ----------------------------------------------------------------------

needs_two_cores = pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="--jobs 2 needs a worker process")


@needs_two_cores
def test_a_worker_that_dies_names_the_file_and_the_view(tmp_path, synth_set):
    """A worker killed by SIGSEGV on 0000.png (the test hook makes the decoder 'crash' there)
    under --jobs: the two files of view 0000 are undetected with a warning naming them and
    the view; every other view is detected; no traceback, no BrokenProcessPool."""
    root = tmp_path / "set"
    shutil.copytree(synth_set, root)
    r = _tofcal("detect", root, "--jobs", "2", "--no-cache", timeout=300, TOFCAL_TEST_WORKER_CRASH="0000.png")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "BrokenProcessPool" not in r.stderr, r.stderr
    for cam in ("rgb", "ir"):
        assert (f"warning: {root / cam / '0000.png'}: the detection worker crashed on this file (killed by "
                f"SIGSEGV; view 0000, camera {cam})") in r.stderr, r.stderr
    dets = json.loads((root / "detections.json").read_text())["detections"]
    crashed = {(d["view"], d["camera"]) for d in dets if "worker crashed" in d["error"]}
    assert crashed == {("0000", "rgb"), ("0000", "ir")}
    assert sum(d["found"] for d in dets if d["camera"] == "rgb") == 5  # the other five colour views


@needs_two_cores
def test_calibrate_goes_on_without_the_view_whose_worker_died(tmp_path, synth_set):
    out = tmp_path / "calib.json"
    # 0000 is the first view: its files are the first tasks handed to the pool (this process
    # takes its tasks from the end of the list), so a worker, not this process, reads them
    r = _tofcal("calibrate", "stereo", synth_set, "-o", out, timeout=300, TOFCAL_TEST_WORKER_CRASH="0000.png")
    assert "Traceback" not in r.stderr and "BrokenProcessPool" not in r.stderr, r.stderr
    assert f"{synth_set / 'rgb' / '0000.png'}: the detection worker crashed on this file" in r.stderr, r.stderr
    assert r.returncode == 0, r.stderr
    from tofcal.formats.results import read_results

    views = {p["view"] for p in read_results(out)["cameras"]["rgb"]["per_view"] if not p.get("excluded")}
    assert "0000" not in views and len(views) >= 4
