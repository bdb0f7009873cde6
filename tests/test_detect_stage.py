"""The detection stage: bad files per view, the hash cache, parallel runs, the CLI, real sets."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from test_checkerboard import BOARD, rgb_ir_pair
from tofcal.board import Board
from tofcal.capture import load_capture_set
from tofcal.detect.stage import DetectionSet, detect_set
from tofcal.errors import InputError


def _write(path: Path, img) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


@pytest.fixture()
def capture(tmp_path):
    """3 good views (RGB 640x480, IR 320x240 16-bit) and 3 bad ones."""
    root = tmp_path / "set"
    for i, roll in enumerate((-20.0, 5.0, 25.0)):
        (rgb, _), (ir, _) = rgb_ir_pair(roll)
        _write(root / "rgb" / f"000{i}.png", rgb)
        _write(root / "ir" / f"000{i}.png", ir)
    # 0003: empty RGB file and an all-zero IR; 0004: truncated PNG and a blank IR;
    # 0005: no board in either
    (root / "rgb" / "0003.png").write_bytes(b"")
    _write(root / "ir" / "0003.png", np.zeros((240, 320), np.uint16))
    good = (root / "rgb" / "0000.png").read_bytes()
    (root / "rgb" / "0004.png").write_bytes(good[: len(good) // 3])
    _write(root / "ir" / "0004.png", np.full((240, 320), 65535, np.uint16))
    rng = np.random.default_rng(0)
    _write(root / "rgb" / "0005.png", rng.integers(0, 255, (480, 640)).astype(np.uint8))
    _write(root / "ir" / "0005.png", rng.integers(100, 900, (240, 320)).astype(np.uint16))
    return root


def test_bad_views_are_marked_and_the_rest_continue(capture):
    ds = detect_set(load_capture_set(capture), BOARD, jobs=1, progress=False)
    assert ds.views == ["0000", "0001", "0002", "0003", "0004", "0005"]
    assert [d.view for d in ds.found("rgb")] == ["0000", "0001", "0002"]
    assert [d.view for d in ds.found("ir")] == ["0000", "0001", "0002"]
    for view, cam, what in (("0003", "rgb", "empty file"), ("0003", "ir", "all zero"),
                            ("0004", "rgb", "truncated"), ("0004", "ir", "saturated"),
                            ("0005", "rgb", "no 9x6 checkerboard"), ("0005", "ir", "no 9x6 checkerboard")):
        d = ds.get(view, cam)
        assert not d.found
        assert d.error.startswith(str(capture / cam / f"{view}.png")), d.error
        assert what in d.error and "\n" not in d.error
    d = ds.get("0001", "ir")
    assert d.image_size == (320, 240) and d.n_points == 54 and len(d.image_sha256) == 64
    assert ds.get("0001", "depth") is None


def test_cache_reuses_unchanged_and_redetects_changed(capture, tmp_path):
    cs = load_capture_set(capture)
    cs.views[:] = cs.views[:2]
    cache = tmp_path / "detections.json"
    ds = detect_set(cs, BOARD, jobs=1, progress=False, cache=cache)
    assert ds.reused == 0
    ds.save(cache)
    again = detect_set(cs, BOARD, jobs=1, progress=False, cache=cache)
    assert again.reused == len(ds.detections)
    # change one image: only it is detected again
    (rgb, _), _ = rgb_ir_pair(-10.0)
    _write(capture / "rgb" / "0001.png", rgb)
    third = detect_set(cs, BOARD, jobs=1, progress=False, cache=cache)
    assert third.reused == len(ds.detections) - 1
    assert third.get("0001", "rgb").image_sha256 != ds.get("0001", "rgb").image_sha256
    # another board spec or options: nothing reused
    other = detect_set(cs, Board.parse("checkerboard:9x6:41"), jobs=1, progress=False, cache=cache)
    assert other.reused == 0


def test_save_load_round_trip(capture, tmp_path):
    cs = load_capture_set(capture)
    cs.views[:] = cs.views[2:4]
    ds = detect_set(cs, BOARD, jobs=1, progress=False, cameras=["ir"])
    assert ds.cameras == ["ir"] and ds.views == ["0002", "0003"]
    p = ds.save(tmp_path / "d.json")
    back = DetectionSet.load(p)
    assert back.board == ds.board and back.views == ds.views
    for a, b in zip(ds.detections, back.detections):
        assert a.to_dict() == b.to_dict()
    (tmp_path / "bad.json").write_text('{"schema": "other"}')
    with pytest.raises(InputError, match="not a tofcal detections file"):
        DetectionSet.load(tmp_path / "bad.json")


def test_parallel_equals_serial(capture):
    cs = load_capture_set(capture)
    cs.views[:] = cs.views[:2]
    serial = detect_set(cs, BOARD, jobs=1, progress=False)
    par = detect_set(cs, BOARD, jobs=2, progress=False)
    for a, b in zip(serial.detections, par.detections):
        assert (a.view, a.camera, a.found) == (b.view, b.camera, b.found)
        np.testing.assert_allclose(a.points_px, b.points_px, atol=1e-9)


class _FakePool:
    """Stands in for ProcessPoolExecutor: runs tasks inline; ``mode`` "broken" breaks the
    pool at the second submit, "fails" makes every worker task raise."""

    mode = "broken"

    def __init__(self, *a, **kw):
        self.n = 0

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False

    def submit(self, fn, *args):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        self.n += 1
        if self.mode == "broken" and self.n >= 2:
            raise BrokenProcessPool("a worker died")
        f = Future()
        if self.mode == "fails":
            f.set_exception(RuntimeError("boom"))
        else:
            f.set_result(fn(*args))
        return f


@pytest.mark.parametrize("mode", ["broken", "fails"])
def test_parallel_survives_a_broken_or_failing_pool(capture, monkeypatch, mode):
    """Workers that cannot start: this process detects the rest, same result as serial.
    A task that raises in a worker: that view only is undetected, naming the file."""
    import concurrent.futures

    cs = load_capture_set(capture)
    cs.views[:] = cs.views[:3]
    serial = detect_set(cs, BOARD, jobs=1, progress=False)
    monkeypatch.setattr(_FakePool, "mode", mode)
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", _FakePool)
    par = detect_set(cs, BOARD, jobs=2, progress=False)
    assert [(d.view, d.camera) for d in par.detections] == [(d.view, d.camera) for d in serial.detections]
    failed = [d for d in par.detections if d.error and "detection worker failed" in d.error]
    if mode == "broken":
        assert not failed
        for a, b in zip(serial.detections, par.detections):
            assert a.found == b.found
            np.testing.assert_allclose(a.points_px, b.points_px, atol=1e-9)
    else:  # the first tasks went to the "workers", the rest ran here
        assert failed and all(d.image_path in d.error and "RuntimeError: boom" in d.error for d in failed)
        assert len(failed) < len(par.detections)
        failed_ids = {id(d) for d in failed}
        here = [(a, b) for a, b in zip(serial.detections, par.detections) if id(b) not in failed_ids]
        assert all(a.found == b.found for a, b in here)


def test_hole_board_views_get_depth_entries(capture):
    cs = load_capture_set(capture)
    cs.views[:] = cs.views[:1]
    ds = detect_set(cs, Board.parse("holes:8x8:70:40:800x600"), jobs=1, progress=False)
    # no depth folder here: RGB and IR are tried with the hole detector, nothing crashes
    assert {d.camera for d in ds.detections} == {"rgb", "ir"}
    assert all(d.error or d.found for d in ds.detections)


def test_cli_detect_table_json_and_debug_images(capture, tmp_path, capsys):
    from tofcal.cli import main

    out = tmp_path / "det.json"
    dbg = tmp_path / "dbg"
    code = main(["detect", str(capture), "--board", BOARD.spec, "-o", str(out), "--jobs", "1",
                 "--debug-images", str(dbg)])
    assert code == 0
    cap = capsys.readouterr()
    assert "rgb: 3/6 found, ir: 3/6 found" in cap.out
    assert f"Wrote {out}" in cap.err and "Wrote" not in cap.out
    assert (dbg / "rgb" / "0000.png").is_file() and (dbg / "ir" / "0005.png").is_file()
    assert DetectionSet.load(out).get("0002", "ir").found
    # second run: reuses the cache; debug images exist -> needs --force
    assert main(["detect", str(capture), "--board", BOARD.spec, "-o", str(out), "--jobs", "1",
                 "--debug-images", str(dbg)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["detect", str(capture), "--board", BOARD.spec, "-o", str(out), "--jobs", "1"]) == 0
    assert "reused 12 cached detections" in capsys.readouterr().err


def test_draw_detection_marks_points():
    from tofcal.detect.checkerboard import detect_checkerboard
    from tofcal.detect.draw import draw_detection

    _, (ir, _) = rgb_ir_pair(0.0)
    d = detect_checkerboard(ir, BOARD, camera="ir", view="0")
    pic = draw_detection(ir, d, cols=BOARD.cols)
    assert pic.dtype == np.uint8 and pic.ndim == 3 and pic.shape[1] >= 960
    assert (pic[..., 1] == 255).any()  # green circles
    d.found = False
    d.error = "x: not found"
    assert draw_detection(ir, d).shape == pic.shape


# --- real data: counts never drop ------------------------------------------------------------

def _shared_data() -> Path:
    env = os.environ.get("TOFCAL_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


# (set, board, {camera: views detected}); the plain OpenCV baselines of each SOURCE.md are
# bouguet SB 20/20, digua IR SB 9/9 claimed (1/9 reproduced here at native size),
# poveryang IR SB 11/15 native, primesense SB 17/19
REAL = [
    ("bouguet-calib-example", "checkerboard:13x12:30", {"rgb": 20}),
    ("digua-tof-rgb", "checkerboard:11x8:30", {"rgb": 9, "ir": 9}),
    ("poveryang-tof100", "checkerboard:5x4:40", {"ir": 15}),
    ("primesense-rgbd-taodu", "checkerboard:8x6:28", {"rgb": 19}),
]


@pytest.mark.realdata
@pytest.mark.parametrize("name, spec, expect", REAL, ids=[r[0] for r in REAL])
def test_real_sets_detection_counts(name, spec, expect):
    root = _shared_data() / name
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    ds = detect_set(load_capture_set(root), Board.parse(spec), jobs=2, progress=False)
    for cam, n in expect.items():
        assert len(ds.found(cam)) >= n, [d.error for d in ds.of(cam) if not d.found]
        for d in ds.found(cam):
            # canonical order: row direction along +x-ish, column direction along +y-ish
            b = Board.parse(spec)
            G = d.points_px.reshape(b.rows, b.cols, 2)
            u = (G[:, 1:] - G[:, :-1]).reshape(-1, 2).mean(0)
            v = (G[1:] - G[:-1]).reshape(-1, 2).mean(0)
            assert u[0] * v[1] - u[1] * v[0] > 0
            assert d.quality.get("refine_failed", 0) <= 0.1 * d.n_points


def test_hole_board_stage_uses_amplitude_and_cross_checks(tmp_path):
    """Depth holes are detected with the IR amplitude of the same view, IR dots and depth
    holes are cross-checked, and a changed IR file re-detects the depth holes."""
    import cv2
    import numpy as np

    from tofcal.board import Board
    from tofcal.capture import load_capture_set
    from tofcal.detect.stage import detect_set
    from tofcal.synth import SynthConfig, synthesize

    board = Board.parse("holes:5x4:70:40:420x350")
    cfg = SynthConfig(board=board.spec, n_views=2, seed=5, rgb_size=(640, 480), tof_size=(320, 240))
    synthesize(cfg, tmp_path / "set")
    cs = load_capture_set(tmp_path / "set")
    ds = detect_set(cs, board, jobs=1, progress=False)
    for v in ("0000", "0001"):
        ir, depth = ds.get(v, "ir"), ds.get(v, "depth")
        assert ir.found and depth.found
        assert depth.quality.get("amplitude_sha256")
        assert not [f for f in ir.flags if "disagree" in f]  # they agree on clean synthetic data
    cache = tmp_path / "det.json"
    ds.save(cache)
    # change only the IR of view 0000: its depth detection must be redone
    p = tmp_path / "set" / "ir" / "0000.png"
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(p), (img.astype(np.float64) * 1.01).astype(np.uint16))
    ds2 = detect_set(load_capture_set(tmp_path / "set"), board, jobs=1, progress=False, cache=cache)
    assert ds2.reused == 4  # rgb+ir+depth of 0001, rgb of 0000


def test_cli_detect_keeps_other_cameras_and_another_sets_file(capture, tmp_path, run_cli):
    """`-o` names a detections file: --cameras rgb keeps its IR entries; a file made from
    another set is not replaced without --force."""
    import json
    import shutil

    out = tmp_path / "d.json"
    spec = BOARD.spec
    assert run_cli("detect", capture, "--board", spec, "-o", out)[0] == 0
    assert len(json.loads(out.read_text())["detections"]) == 12
    code, _, err = run_cli("detect", capture, "--board", spec, "-o", out, "--cameras", "rgb")
    assert code == 0 and "kept the 6 detections of ir" in err
    d = json.loads(out.read_text())["detections"]
    assert [(x["view"], x["camera"]) for x in d][:4] == [("0000", "rgb"), ("0000", "ir"), ("0001", "rgb"),
                                                        ("0001", "ir")]
    other = tmp_path / "other"
    shutil.copytree(capture, other)
    before = out.read_bytes()
    code, _, err = run_cli("detect", other, "--board", spec, "-o", out)
    assert code == 1 and "holds the detections of another set" in err and out.read_bytes() == before
    assert run_cli("detect", other, "--board", spec, "-o", out, "--force")[0] == 0
