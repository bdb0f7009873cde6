"""Bad input as users produce it: every command answers with one line naming the file and
the problem, the right exit code, no traceback, and never loses or overwrites a file.

One small synthetic set (4 views, 640x480 RGB, 160x120 ToF) is rendered per module and
broken in copies.
"""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tofcal.errors import InputError
from tofcal.formats import load_any
from tofcal.formats.results import write_bytes_atomic, write_results

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "baselines"
BOARD = "checkerboard:9x6:40:480x360"


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory) -> Path:
    from tofcal.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("bad") / "set"
    synthesize(SynthConfig(board=BOARD, n_views=4, seed=0, rgb_size=(640, 480), tof_size=(160, 120)), root)
    return root


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    (dst / "truth.json").unlink()
    return dst


def _stereo_calib(tmp_path: Path) -> Path:
    d = load_any(EXAMPLES / "opencv_stereo.yaml")
    d.pop("source_format")
    d.pop("source")
    return write_results(tmp_path / "calib.json", d)


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("tofcal: error: "), err
    assert "Traceback" not in err and "internal error" not in err, err
    return lines[-1]


# --- capture sets ------------------------------------------------------------------------------

def test_a_file_given_as_the_capture_set(tmp_path, run_cli):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    for cmd in (["detect", f], ["capture-check", f], ["calibrate", "single", f, "-o", tmp_path / "c.json"]):
        code, out, err = run_cli(*cmd)
        assert code == 1 and out == ""
        assert _one_error_line(err) == f"tofcal: error: {f}: is a file, not a capture-set folder (rgb/, ir/, depth/)"


def test_empty_camera_folders(tmp_path, run_cli):
    root = tmp_path / "empty"
    for sub in ("rgb", "ir", "depth"):
        (root / sub).mkdir(parents=True)
    code, _, err = run_cli("detect", root, "--board", BOARD)
    assert code == 1 and "no image files in rgb/, ir/, depth/" in _one_error_line(err)
    assert not (root / "detections.json").exists()
    code, _, err = run_cli("calibrate", "single", root, "--board", BOARD, "-o", tmp_path / "c.json")
    assert code == 1 and f"{root / 'rgb'}: no images" in _one_error_line(err)  # was StopIteration
    code, _, err = run_cli("capture-check", root, "--board", BOARD)
    assert code == 1 and "no image files" in _one_error_line(err)  # bad input, not a FAIL verdict


def test_checkerboard_on_a_depth_only_set(tmp_path, run_cli, synth_set):
    root = tmp_path / "donly"
    shutil.copytree(synth_set / "depth", root / "depth")
    code, _, err = run_cli("detect", root, "--board", BOARD)
    assert code == 1 and "nothing to detect a checkerboard in" in _one_error_line(err)
    assert not (root / "detections.json").exists()  # no empty cache written


def test_board_found_nowhere_is_an_error_not_exit_0(tmp_path, run_cli, synth_set):
    root = _copy(synth_set, tmp_path / "noise")
    import cv2

    rng = np.random.default_rng(0)
    for p in sorted((root / "rgb").glob("*.png")):
        cv2.imwrite(str(p), rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
    for p in sorted((root / "ir").glob("*.png")):
        p.write_bytes(b"")  # zero-byte file
    code, _, err = run_cli("detect", root, "--jobs", "1")
    line = _one_error_line(err)
    assert code == 1 and "found in none of the 8 images" in line and "first: " in line
    assert f"{root / 'ir' / '0000.png'}: empty file" in err  # each file named in a warning
    assert (root / "detections.json").is_file()  # the cache of the failures is still written


def test_mixed_image_sizes_name_the_file(tmp_path, run_cli, synth_set):
    import cv2

    root = _copy(synth_set, tmp_path / "mixed")
    p = root / "rgb" / "0002.png"
    cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p)), (320, 240)))
    out = tmp_path / "c.json"
    code, _, err = run_cli("calibrate", "single", root, "-o", out)
    assert code == 1 and not out.exists()
    assert _one_error_line(err) == (
        f"tofcal: error: {p}: image size 320x240 differs from the 640x480 of the other rgb/ images "
        "(another camera?); remove it or pass --exclude 0002")


def test_depth_map_of_another_size_names_the_file(tmp_path, run_cli, synth_set):
    import cv2

    root = _copy(synth_set, tmp_path / "depth")
    p = root / "depth" / "0001.png"
    cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), (80, 60),
                                   interpolation=cv2.INTER_NEAREST))
    code, _, err = run_cli("calibrate", "stereo", root, "-o", tmp_path / "c.json")
    assert code == 1 and _one_error_line(err) == (
        f"tofcal: error: {p}: depth map is 80x60, the ToF camera's images are 160x120; "
        "remove it or pass --exclude 0001")


def test_solver_errors_name_the_folder(tmp_path, run_cli, synth_set):
    root = _copy(synth_set, tmp_path / "same")
    for sub in ("rgb", "ir", "depth"):
        for i in (1, 2, 3):
            shutil.copy(root / sub / "0000.png", root / sub / f"000{i}.png")
    code, _, err = run_cli("calibrate", "single", root, "-o", tmp_path / "c.json")
    line = _one_error_line(err)
    assert code == 1 and line.startswith(f"tofcal: error: {root / 'rgb'}: degenerate geometry")


# --- results files -----------------------------------------------------------------------------

@pytest.mark.parametrize("field, value, message", [
    ("K", [[1, 2], [3]], "field 'cameras.rgb.K' must be numbers"),
    ("K", [1, 2, 3], "field 'cameras.rgb.K' must be 3x3, got shape (3,)"),
    ("dist", "abc", "field 'cameras.rgb.dist' must be numbers"),
    ("image_size", [640], "field 'cameras.rgb.image_size' must be 2 numbers"),
    ("R", None, "field 'extrinsics.tof_to_rgb.R' must be 3x3, got shape ()"),
])
def test_hand_edited_results_fields(tmp_path, run_cli, synth_set, field, value, message):
    d = json.loads(_stereo_calib(tmp_path).read_text())
    if field == "R":
        d["extrinsics"]["tof_to_rgb"]["R"] = value
    else:
        d["cameras"]["rgb"][field] = value
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    cmds = [["report", bad], ["export", bad, "-f", "ros", "-o", tmp_path / "x.yaml"]]
    if field != "R":  # a prior uses only the cameras
        cmds.append(["capture-check", synth_set, "--rgb-prior", bad])
    for cmd in cmds:
        code, _, err = run_cli(*cmd)
        assert code == 1 and _one_error_line(err).startswith(f"tofcal: error: {bad}: {message}"), (cmd, err)


def test_garbage_mat_baseline(tmp_path, run_cli):
    calib = _stereo_calib(tmp_path)
    mat = tmp_path / "base.mat"
    mat.write_bytes(b"\x01\x02\x03")
    code, _, err = run_cli("report", calib, "--baseline", mat)
    assert code == 1 and _one_error_line(err).startswith(f"tofcal: error: {mat}: not a readable MATLAB .mat file")


def test_gate_failing_for_a_missing_metric_says_why(tmp_path, run_cli):
    d = json.loads(_stereo_calib(tmp_path).read_text())
    d["kind"] = "single"
    del d["extrinsics"], d["stereo"]
    single = tmp_path / "single.json"
    single.write_text(json.dumps(d))
    code, _, err = run_cli("report", single, "--baseline", tmp_path / "calib.json", "--fail-if", "t_mm>2")
    assert code == 3 and _one_error_line(err).endswith("t_mm (t_mm>2: no extrinsics in ours)")


def test_export_errors_name_the_input(tmp_path, run_cli):
    d = json.loads(_stereo_calib(tmp_path).read_text())
    d["kind"] = "single"
    del d["extrinsics"], d["stereo"], d["cameras"]["tof"]
    single = tmp_path / "single.json"
    single.write_text(json.dumps(d))
    for fmt in ("opencv", "ros"):  # opencv used to ignore --rectify silently
        code, _, err = run_cli("export", single, "-f", fmt, "--rectify", "-o", tmp_path / f"o_{fmt}.yaml")
        assert code == 1 and _one_error_line(err) == (
            f"tofcal: error: {single}: --rectify needs a stereo calibration and both cameras (--camera both)")
        assert not (tmp_path / f"o_{fmt}.yaml").exists()


# --- outputs -----------------------------------------------------------------------------------

def test_outputs_under_a_regular_file(tmp_path, run_cli, synth_set):
    """ENOTDIR: one line naming the path, before any slow work, nothing written."""
    blocker = tmp_path / "file"
    blocker.write_text("keep")
    calib = _stereo_calib(tmp_path)
    cases = [
        (["export", calib, "-f", "json", "-o", blocker / "o.json"], blocker / "o.json"),
        (["export", calib, "-f", "matlab", "-o", blocker / "o.mat"], blocker / "o.mat"),
        (["pattern", "checkerboard:9x6:40", "-o", blocker / "p.svg"], blocker / "p.svg"),
        (["calibrate", "single", synth_set, "-o", blocker / "c.json"], blocker / "c.json"),
        (["detect", synth_set, "-o", blocker / "d.json"], blocker / "d.json"),
        (["capture-check", synth_set, "--json", blocker / "cc.json"], blocker / "cc.json"),
        (["report", calib, "-o", blocker / "rep"], blocker / "rep" / "report.html"),
        (["synth", blocker / "s", "--views", "2"], blocker / "s" / "truth.json"),
    ]
    for args, named in cases:
        code, out, err = run_cli(*args)
        assert code == 1, (args, err)
        assert _one_error_line(err) == f"tofcal: error: {named}: cannot write: {blocker} is a file, not a folder"
        assert "detecting" not in err and out == "", args  # failed fast
    assert blocker.read_text() == "keep"


def test_single_file_output_that_is_a_folder(tmp_path, run_cli, synth_set):
    calib = _stereo_calib(tmp_path)
    d = tmp_path / "out.json"
    d.mkdir()
    for args in (["export", calib, "-f", "json", "-o", d, "--force"],
                 ["calibrate", "single", synth_set, "-o", d, "--force"],
                 ["capture-check", synth_set, "--json", d, "--force"]):
        code, _, err = run_cli(*args)
        assert code == 1 and _one_error_line(err) == f"tofcal: error: {d}: is a folder; expected a file name"
    svg = tmp_path / "p.svg"
    svg.mkdir()
    code, _, err = run_cli("pattern", "checkerboard:9x6:40", "-o", svg, "--force")
    assert code == 1 and _one_error_line(err) == f"tofcal: error: {svg}: is a folder; expected a file name"
    assert not list(tmp_path.glob(".*.tmp"))


def test_detections_cache_never_replaces_another_file(tmp_path, run_cli, synth_set):
    calib = _stereo_calib(tmp_path)
    before = calib.read_bytes()
    code, _, err = run_cli("detect", synth_set, "-o", calib)
    assert code == 1 and _one_error_line(err) == (
        f"tofcal: error: {calib}: exists and is not a tofcal detections file (schema 'tofcal.results'); "
        "refusing to replace it: give -o another file name or remove it")
    code, _, err = run_cli("capture-check", synth_set, "--detections", calib)
    assert code == 1 and "give --detections another file name" in _one_error_line(err)
    assert calib.read_bytes() == before


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path, monkeypatch):
    target = tmp_path / "calib.json"
    target.write_text("old")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("os.fsync", full)
    with pytest.raises(InputError) as e:
        write_bytes_atomic(target, b"new")
    assert str(e.value) == f"{target}: cannot write (No space left on device)"
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["calib.json"]


def test_unwrapped_os_error_is_one_line(run_cli, monkeypatch):
    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", "/srv/boards/p.svg")

    monkeypatch.setattr("tofcal.pattern.write_pattern", denied)
    code, out, err = run_cli("pattern", "checkerboard:9x6:40", "-o", "/srv/boards/p.svg")
    assert code == 1 and out == ""
    assert err.strip() == "tofcal: error: /srv/boards/p.svg: Permission denied"


# --- options and messages ----------------------------------------------------------------------

def test_enhance_bad_percentiles_are_usage_errors(tmp_path, run_cli, synth_set):
    code, _, err = run_cli("enhance", synth_set, "-o", tmp_path / "e", "--low", "90", "--high", "10")
    assert code == 2 and "--low/--high" in _one_error_line(err)
    code, _, err = run_cli("enhance", synth_set, "-o", tmp_path / "e", "--gamma", "0")
    assert code == 2 and "--gamma must be positive" in _one_error_line(err)
    assert not (tmp_path / "e").exists()


def test_warnings_print_brackets_literally(capsys):
    from tofcal.cli._common import info, state, warn

    state.quiet = False
    warn("set[1]/rig.toml: [depth] kind not set")
    info("reading [bold]x[/bold]")
    err = capsys.readouterr().err
    assert "warning: set[1]/rig.toml: [depth] kind not set" in err
    assert "reading [bold]x[/bold]" in err


def test_real_subprocess_has_no_traceback(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = subprocess.run([sys.executable, "-m", "tofcal", "pattern", "checkerboard:9x6:40", "-o",
                        str(blocker / "p.pdf")], capture_output=True, text=True)
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip() == f"tofcal: error: {blocker / 'p.pdf'}: cannot write: {blocker} is a file, not a folder"


def test_report_missing_capture_set_is_an_error(tmp_path, run_cli):
    calib = _stereo_calib(tmp_path)
    code, _, err = run_cli("report", calib, "-o", tmp_path / "rep", "--capture-set", tmp_path / "nope")
    assert code == 1 and _one_error_line(err) == (
        f"tofcal: error: {tmp_path / 'nope'}: no such capture-set folder (--capture-set)")
    assert not (tmp_path / "rep").exists()


def test_demo_with_failed_stages_exits_1(tmp_path, run_cli, monkeypatch):
    """typer.Exit(1) raised by a command reaches the shell (click returns it, not raises it)."""
    monkeypatch.setattr("tofcal.cli.demo.demo",
                        lambda *a, **k: {"stages": {"synth": "ok", "calibrate stereo": "exit 1"}, "paths": {}})
    code, _, err = run_cli("demo", "-o", tmp_path / "d")
    assert code == 1 and "demo: stages not completed: calibrate stereo" in err


def test_outputs_never_replace_the_raw_inputs_even_with_force(tmp_path, run_cli, synth_set):
    root = _copy(synth_set, tmp_path / "self")
    ir0, rgb0 = (root / "ir" / "0000.png").read_bytes(), (root / "rgb" / "0000.png").read_bytes()
    refused = "is an input image of"
    code, _, err = run_cli("enhance", root, "-o", root, "--force")
    assert code == 1 and refused in _one_error_line(err) and f"{root / 'ir' / '0000.png'}" in err
    code, _, err = run_cli("detect", root, "--debug-images", root, "--force")
    assert code == 1 and refused in _one_error_line(err)
    code, _, err = run_cli("calibrate", "single", root, "-o", root / "rgb" / "0000.png", "--force")
    assert code == 1 and refused in _one_error_line(err)
    assert (root / "ir" / "0000.png").read_bytes() == ir0 and (root / "rgb" / "0000.png").read_bytes() == rgb0
    assert not (root / "detections.json").exists()


def test_outputs_are_never_written_into_the_image_folders(tmp_path, run_cli, synth_set):
    """A set of TIFFs: debug images or enhanced PNGs written beside them would shadow the
    originals as the views of the next run, so any output inside an image folder is refused."""
    import cv2

    root = tmp_path / "tif"
    for cam in ("rgb", "ir"):
        (root / cam).mkdir(parents=True)
        for p in sorted((synth_set / cam).glob("*.png")):
            cv2.imwrite(str(root / cam / f"{p.stem}.tif"), cv2.imread(str(p), cv2.IMREAD_UNCHANGED))
    before = sorted(p.name for p in root.rglob("*"))
    for args in (["detect", root, "--board", "checkerboard:9x6:40", "-o", tmp_path / "d.json",
                  "--debug-images", root],
                 ["enhance", root, "-o", root],
                 ["detect", root, "--board", "checkerboard:9x6:40", "-o", root / "ir" / "d.json"]):
        code, _, err = run_cli(*args)
        assert code == 1 and "an image folder of the set" in _one_error_line(err), (args, err)
    assert sorted(p.name for p in root.rglob("*")) == before


def test_rig_toml_typos_are_reported_and_the_board_error_names_the_file(tmp_path, run_cli, synth_set):
    """An unknown rig.toml key is a warning naming it (it was silently ignored), and without a
    board the error names the rig.toml that lacks it; an unknown --depth-model is a usage error."""
    root = _copy(synth_set, tmp_path / "typo")
    (root / "rig.toml").write_text('boardd = "checkerboard:9x6:40"\n[depth]\nunit_mm = 1.0\nknd = "z"\n')
    code, _, err = run_cli("calibrate", "single", root, "-o", tmp_path / "c.json")
    assert code == 1
    assert (f"set 'board' in {root / 'rig.toml'} (it has no 'board' key; unknown keys: 'boardd', "
            "'depth.knd')") in _one_error_line(err)
    code, _, err = run_cli("detect", root, "--board", BOARD, "-o", tmp_path / "d.json")
    assert code == 0
    assert "unknown key 'boardd' ignored" in err and "unknown key 'depth.knd' ignored" in err
    code, _, err = run_cli("calibrate", "stereo", root, "--board", BOARD, "-o", tmp_path / "s.json",
                           "--depth-model", "cubic")
    assert code == 2 and "unknown depth model 'cubic'" in err and not (tmp_path / "s.json").exists()
