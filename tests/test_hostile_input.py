"""Every loader under hostile input (issue 16, "Hostile input and faults"): VALID files --
results JSON v1/v2, every format `export` writes, the baselines in examples/, rig.toml,
detections.json, gates TOML, images of every format, raw ToF frames -- are broken by
hypothesis (tests/hostile.py: truncated, bytes flipped or inserted, fields replaced by a
wrong type, NaN, inf, a huge number or a wrong shape, keys deleted) and each loader must
return a sound value or raise the project's user error (TofcalError) with one line naming
the file: never another exception, a hang (SIGALRM) or a crash.

Consumers are run on what a loader accepts (the report's summary, every exporter, a prior,
a baseline comparison): a loader that lets a wrong type through is a bug found there.
Examples are derandomized (same inputs every run) and few; the file runs in about 40 s on
an idle machine.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from hostile import dumps_json, dumps_toml, mutated_bytes, mutated_text, mutated_tree
from tofcal.errors import TofcalError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "baselines"
BOARD = "checkerboard:9x6:40:480x360"
FOCUS_RESULTS = ("cameras", "extrinsics", "stereo", "depth_model", "depth_kind", "residuals", "views",
                 "depth_residuals", "rig", "rig_stats", "board", "solve")

# A few examples per loader and seed keep the file near 40 s; derandomize=True draws the same
# inputs on every run (CI is deterministic) and database=None keeps no state between runs.
# The health checks suppressed: too_slow and large_base_example (a mutated 10 kB results file
# is a large example by design); data_too_large never triggers with these strategies.
FEW = settings(max_examples=25, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example])
SOME = settings(FEW, max_examples=40)


@contextmanager
def _no_hang(seconds: int = 20):
    """Fail (TimeoutError) when a loader runs longer than ``seconds``: the 'no hang' check.
    20 s is 100x what any of these loaders needs on a file this small."""
    def _alarm(signum, frame):
        raise TimeoutError(f"loader still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def ok_or_user_error(fn, path, *, named: bool = True):
    """``fn()``'s value, or the TofcalError it raised (one line, naming ``path`` when
    ``named``); any other exception fails the test."""
    with _no_hang():
        try:
            return fn()
        except TofcalError as e:
            msg = str(e)
            assert "\n" not in msg, f"multi-line error: {msg!r}"
            if named:
                assert str(path) in msg, f"error does not name {path}: {msg!r}"
            return e


# --- seeds -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("hostile")


def _stereo_v2() -> dict:
    from tofcal.formats import load_any

    d = load_any(EXAMPLES / "opencv_stereo.yaml")
    d.pop("source_format")
    d.pop("source")
    return d


def _seed_results() -> dict[str, dict]:
    from test_rig_results import rig_results, stereo_v1

    return {"stereo_v1": stereo_v1(), "rig_v2": rig_results(residuals=True), "stereo_v2": _stereo_v2()}


@pytest.fixture(scope="module")
def exported(work) -> dict[str, Path]:
    """Every file `tofcal export` writes (all six formats), from a stereo and a rig file,
    and the baselines shipped in examples/ (OpenCV sample, MATLAB, Bouguet .m)."""
    from test_rig_results import rig_results

    from tofcal.formats import export

    out = work / "exported"
    seeds = _seed_results()
    radtan = json.loads(json.dumps(seeds["stereo_v1"]))
    for c in radtan["cameras"].values():
        c["dist"][4] = 0.0  # Kalibr's radtan has no k3
    files = []
    for fmt, ext in (("json", "json"), ("opencv", "yaml"), ("ros", "yaml"), ("mrcal", "cameramodel"),
                     ("matlab", "mat")):
        files += export(seeds["stereo_v1"], fmt, out / f"stereo_{fmt}.{ext}")
    files += export(radtan, "kalibr", out / "stereo_kalibr.yaml")
    rig = rig_results()
    for c in rig["cameras"].values():
        if c.get("lens_model") != "fisheye":
            c["dist"][4] = 0.0
    files += export(rig, "kalibr", out / "rig_kalibr.yaml")
    for f in ("opencv_sample_camera.yml", "matlab_camera_legacy.mat", "bouguet_calib_results.m"):
        shutil.copy(EXAMPLES / f, out / f)
        files.append(out / f)
    return {p.name: p for p in files}


# --- results files (calib.json v1 / v2) ----------------------------------------------------------

def _consume_results(path: Path, out: Path) -> None:
    """read_results, then what the report and every exporter do with the dict it returned."""
    from tofcal.formats import export
    from tofcal.formats.results import read_results
    from tofcal.report import build_summary

    d = ok_or_user_error(lambda: read_results(path), path)
    if isinstance(d, TofcalError):
        return
    ok_or_user_error(lambda: build_summary(d, source=str(path)), path, named=False)
    for fmt, ext in (("opencv", "yaml"), ("ros", "yaml"), ("mrcal", "cameramodel"), ("matlab", "mat"),
                     ("json", "json"), ("kalibr", "yaml")):
        shutil.rmtree(out, ignore_errors=True)
        # export() is given a dict, not a file: its errors say "results: ..." (the CLI names the file)
        ok_or_user_error(lambda: export(d, fmt, out / f"o.{ext}", force=True), path, named=False)


@pytest.mark.parametrize("seed", ["stereo_v1", "rig_v2", "stereo_v2"])
def test_results_fields_mutated(work, seed):
    tree = _seed_results()[seed]
    path = work / f"results_{seed}.json"

    @SOME
    @given(mutated_tree(tree, focus=FOCUS_RESULTS))
    def run(t):
        path.write_text(dumps_json(t))
        _consume_results(path, work / f"out_{seed}")

    run()


def test_results_bytes_mutated(work):
    from tofcal.formats import load_any

    data = dumps_json(_seed_results()["stereo_v1"]).encode()
    path = work / "results_bytes.json"

    @FEW
    @given(mutated_bytes(data))
    def run(b):
        path.write_bytes(b)
        _consume_results(path, work / "out_bytes")
        ok_or_user_error(lambda: load_any(path), path)

    run()


# --- every format export writes, and the baselines ----------------------------------------------

def _consume_calibration(path: Path, ours: dict, out: Path) -> None:
    """load_any, and the dict it returns as a prior, a baseline and an export."""
    from tofcal.formats import export, load_any
    from tofcal.priors import prior_camera
    from tofcal.report import build_summary
    from tofcal.report.baseline import load_baseline

    d = ok_or_user_error(lambda: load_any(path), path)
    for cam in ("rgb", "tof"):
        ok_or_user_error(lambda: prior_camera(path, camera=cam), path)
    b = ok_or_user_error(lambda: load_baseline(path), path)
    if not isinstance(b, TofcalError):
        ok_or_user_error(lambda: build_summary(ours, source="ours", baselines=[path]), path)
    if not isinstance(d, TofcalError):
        for fmt, ext in (("opencv", "yaml"), ("ros", "yaml"), ("mrcal", "cameramodel"), ("matlab", "mat"),
                         ("kalibr", "yaml")):
            shutil.rmtree(out, ignore_errors=True)
            ok_or_user_error(lambda: export(d, fmt, out / f"o.{ext}", force=True), path, named=False)


TEXT_FORMATS = ["stereo_opencv.yaml", "stereo_opencv_rgb.yaml", "stereo_ros_tof.yaml",
                "stereo_mrcal_rgb.cameramodel", "stereo_kalibr.yaml", "rig_kalibr.yaml",
                "opencv_sample_camera.yml", "bouguet_calib_results.m"]


@pytest.mark.parametrize("name", TEXT_FORMATS)
def test_export_formats_text_mutated(work, exported, name):
    """Numbers replaced by NaN, inf, 1e999, a word, an empty list; lines deleted or repeated.
    (Found: OpenCV's FileNode.mat() asserted on a matrix without 'cols' and could corrupt
    the heap -- "malloc(): invalid size" -- so matrices are now built in Python.)"""
    src = exported[name]
    text = src.read_text()
    path = work / f"text_{name}"
    ours = _seed_results()["stereo_v1"]

    @FEW
    @given(mutated_text(text))
    def run(t):
        path.write_text(t)
        _consume_calibration(path, ours, work / f"out_{name}")

    run()


@pytest.mark.parametrize("name", TEXT_FORMATS + ["stereo_matlab.mat", "matlab_camera_legacy.mat"])
def test_export_formats_bytes_mutated(work, exported, name):
    data = exported[name].read_bytes()
    path = work / f"bytes_{name}"
    ours = _seed_results()["stereo_v1"]

    @settings(FEW, max_examples=15)
    @given(mutated_bytes(data))
    def run(b):
        path.write_bytes(b)
        _consume_calibration(path, ours, work / f"outb_{name}")

    run()


@pytest.mark.parametrize("name", ["stereo_ros_rgb.yaml", "stereo_kalibr.yaml"])
def test_plain_yaml_fields_mutated(work, exported, name):
    import yaml

    tree = yaml.safe_load(exported[name].read_text())
    path = work / f"tree_{name}"
    ours = _seed_results()["stereo_v1"]

    @FEW
    @given(mutated_tree(tree))
    def run(t):
        path.write_text(yaml.safe_dump(t))
        _consume_calibration(path, ours, work / f"outt_{name}")

    run()


# --- rig.toml ----------------------------------------------------------------------------------

RIG = {"board": BOARD, "depth": {"unit_mm": 1.0, "kind": "z"},
       "tof": {"frequencies_mhz": [20, 100], "phase_offset_rad": [0.1, 0.2], "bucket_phases_deg": [0, 90, 180, 270]},
       "priors": {"rgb": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0, 0, 0, 0, 0],
                          "image_size": [640, 480]}}}


@pytest.fixture(scope="module")
def capture_root(work) -> Path:
    """A capture set of three 80x60 views (enough for the loaders: nothing is solved)."""
    import cv2

    root = work / "set"
    rng = np.random.default_rng(0)
    for cam, dtype in (("rgb", np.uint8), ("ir", np.uint16), ("depth", np.uint16)):
        (root / cam).mkdir(parents=True)
        for i in range(3):
            shape = (60, 80, 3) if cam == "rgb" else (60, 80)
            cv2.imwrite(str(root / cam / f"{i:04d}.png"), rng.integers(1, 1000, shape).astype(dtype))
    return root


def _consume_rig_toml(root: Path) -> None:
    from tofcal.capture import load_capture_set, read_rig_toml
    from tofcal.priors import load_priors

    path = root / "rig.toml"
    cfg = ok_or_user_error(lambda: read_rig_toml(path), path)
    if not isinstance(cfg, TofcalError):  # what it accepts is sound
        assert np.isfinite(cfg.depth_unit_mm) and cfg.depth_unit_mm > 0, cfg.depth_unit_mm
        assert cfg.depth_kind in ("z", "radial")
        if cfg.tof is not None:
            assert all(np.isfinite(f) and f > 0 for f in cfg.tof.frequencies_mhz), cfg.tof
            assert all(np.isfinite(x) for x in cfg.tof.phase_offset_rad or ()), cfg.tof
    cs = ok_or_user_error(lambda: load_capture_set(root), path)
    if not isinstance(cs, TofcalError):
        # inline priors: named "rig.toml [priors.rgb]" (the table, not the path)
        ok_or_user_error(lambda: load_priors([], cs.config, root, ["rgb", "tof"]), path, named=False)


def test_rig_toml_fields_mutated(capture_root):
    @SOME
    @given(mutated_tree(RIG, focus=("depth", "tof", "priors")))
    def run(t):
        (capture_root / "rig.toml").write_text(dumps_toml(t))
        _consume_rig_toml(capture_root)

    run()


def test_rig_toml_bytes_mutated(capture_root):
    data = dumps_toml(RIG).encode()

    @FEW
    @given(mutated_bytes(data))
    def run(b):
        (capture_root / "rig.toml").write_bytes(b)
        _consume_rig_toml(capture_root)

    run()


@pytest.mark.parametrize("text, message", [
    ("[depth]\nunit_mm = nan\n", "field 'depth.unit_mm' must be a positive number, got nan"),
    ("[depth]\nunit_mm = inf\n", "field 'depth.unit_mm' must be a positive number, got inf"),
    ("[depth]\nunit_mm = true\n", "field 'depth.unit_mm' must be a positive number, got True"),
    ("[tof]\nfrequencies_mhz = [nan, 20]\n", "field 'tof.frequencies_mhz' must be a list of finite numbers"),
    ("[tof]\nfrequencies_mhz = [20]\nphase_offset_rad = [inf]\n", "field 'tof.phase_offset_rad' must be a list of finite"),
])
def test_rig_toml_non_finite_numbers_are_refused(tmp_path, text, message):
    """Before: NaN / inf / true were accepted as the depth unit and the frequencies (NaN <= 0 is False)."""
    from tofcal.capture import read_rig_toml
    from tofcal.errors import InputError

    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        read_rig_toml(p)
    assert str(e.value).startswith(f"{p}: {message}")


def test_rig_toml_not_utf8_folder_and_loop(tmp_path):
    from tofcal.capture import read_rig_toml
    from tofcal.errors import InputError

    bad = tmp_path / "latin1.toml"
    bad.write_bytes('board = "caf\u00e9"\n'.encode("latin-1"))
    with pytest.raises(InputError, match=f"^{bad}: not a TOML text file"):  # was UnicodeDecodeError
        read_rig_toml(bad)
    d = tmp_path / "dir.toml"
    d.mkdir()
    with pytest.raises(InputError, match=f"^{d}: cannot read"):  # was IsADirectoryError
        read_rig_toml(d)
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    with pytest.raises(InputError, match=f"^{loop}: cannot read"):  # was OSError ELOOP
        read_rig_toml(loop)


# --- detections.json ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def detections_file(work) -> Path:
    """A detections file of two views, one found (54 corners) and one not."""
    from tofcal.board import Board
    from tofcal.detect import Detection
    from tofcal.detect.stage import DetectionSet

    board = Board.parse(BOARD)
    pts = board.object_points()[:, :2] * 2 + 100
    dets = [Detection("0000", "rgb", True, (640, 480), np.arange(54), pts, "sb", image_path="rgb/0000.png",
                      image_sha256="0" * 64, quality={"sharpness": 2.0}),
            Detection("0001", "ir", False, (160, 120), error="ir/0001.png: no board")]
    return DetectionSet(board=board, detections=dets, root="set", options={"refine": "saddle"}).save(
        work / "detections.json")


def _consume_detections(path: Path) -> None:
    from tofcal.detect.stage import DetectionSet

    ds = ok_or_user_error(lambda: DetectionSet.load(path), path)
    if isinstance(ds, TofcalError):
        return
    n = ds.board.n_points
    for d in ds.detections:  # what it accepts a solve can use
        assert len(d.ids) == len(d.points_px) and np.all(np.isfinite(d.points_px))
        assert len(d.ids) == 0 or (d.ids.min() >= 0 and d.ids.max() < n)


def test_detections_fields_mutated(work, detections_file):
    tree = json.loads(detections_file.read_text())
    path = work / "det_tree.json"

    @SOME
    @given(mutated_tree(tree, focus=("detections", "board", "options")))
    def run(t):
        path.write_text(dumps_json(t))
        _consume_detections(path)

    run()


def test_detections_bytes_mutated(work, detections_file):
    data = detections_file.read_bytes()
    path = work / "det_bytes.json"

    @FEW
    @given(mutated_bytes(data))
    def run(b):
        path.write_bytes(b)
        _consume_detections(path)

    run()


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["board"].update(spec={"a": 1}), "field 'board': bad board spec"),  # was AttributeError
    (lambda d: d["board"].update(spec="checkerboard:99999x99999:40"), "at most 1000 per side"),  # 1e10 points
    (lambda d: d["detections"][0].update(ids=list(range(100, 154))), "ids must be distinct point indices"),
    (lambda d: d["detections"][0]["points_px"][0].__setitem__(0, float("nan")), "points must be finite"),
    (lambda d: d["detections"][0].update(image_size=[640]), "malformed detections file (IndexError"),
    (lambda d: d.update(options=5), "malformed detections file (TypeError"),
])
def test_detections_that_a_solve_cannot_use(tmp_path, detections_file, edit, message):
    from tofcal.detect.stage import DetectionSet
    from tofcal.errors import InputError

    d = json.loads(detections_file.read_text())
    edit(d)
    p = tmp_path / "d.json"
    p.write_text(dumps_json(d))
    with pytest.raises(InputError) as e:
        DetectionSet.load(p)
    assert str(e.value).startswith(f"{p}: ") and message in str(e.value), str(e.value)


# --- gates TOML --------------------------------------------------------------------------------------

def test_gates_file_mutated(work):
    from tofcal.report.gates import evaluate_gates, read_gates_file

    ours = _seed_results()["stereo_v1"]
    path = work / "gates.toml"
    tree = {"fail_if": ["rms_px>+10%", "t_mm>2", "rgb.fx>1"]}

    def consume():
        gates = ok_or_user_error(lambda: read_gates_file(path), path)
        if not isinstance(gates, TofcalError):
            ok_or_user_error(lambda: evaluate_gates(gates, ours, ours), path, named=False)

    @FEW
    @given(mutated_tree(tree))
    def run_tree(t):
        path.write_text(dumps_toml(t))
        consume()

    @FEW
    @given(mutated_bytes(dumps_toml(tree).encode()))
    def run_bytes(b):
        path.write_bytes(b)
        consume()

    run_tree()
    run_bytes()


# --- images of every format -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def image_seeds(work) -> dict[str, Path]:
    """Small valid images: 8-bit colour and grey, 16-bit grey (IR, depth), float32, in every
    format OpenCV writes here (PNG, TIFF, JPEG, BMP, PGM, PPM, WebP, EXR) and .npy."""
    import cv2

    d = work / "images"
    d.mkdir()
    rng = np.random.default_rng(1)
    arrays = {"rgb8": rng.integers(0, 256, (24, 32, 3)).astype(np.uint8),
              "grey8": rng.integers(0, 256, (24, 32)).astype(np.uint8),
              "ir16": rng.integers(0, 4000, (24, 32)).astype(np.uint16),
              "f32": rng.random((24, 32)).astype(np.float32)}
    fits = {".png": ("rgb8", "grey8", "ir16"), ".tif": ("rgb8", "ir16", "f32"), ".jpg": ("rgb8", "grey8"),
            ".bmp": ("rgb8",), ".pgm": ("grey8", "ir16"), ".ppm": ("rgb8",), ".webp": ("rgb8",), ".exr": ("f32",)}
    out = {}
    for ext, names in fits.items():
        for n in names:
            p = d / f"{n}{ext}"
            try:
                ok = cv2.imwrite(str(p), arrays[n])
            except cv2.error:
                ok = False
            if ok and cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None:
                out[p.name] = p
    for n in ("ir16", "f32", "rgb8"):
        p = d / f"{n}.npy"
        np.save(p, arrays[n])
        out[p.name] = p
    return out


def _consume_image(path: Path) -> None:
    from tofcal.capture import read_confidence, read_depth, read_image
    from tofcal.detect.stage import detect_one

    img = ok_or_user_error(lambda: read_image(path), path)
    if not isinstance(img, TofcalError):
        assert img.size > 0 and img.ndim in (2, 3) and (img.ndim == 2 or img.shape[2] == 3), img.shape
        assert img.dtype in (np.uint8, np.uint16) or img.dtype.kind == "f", img.dtype
        grey = ok_or_user_error(lambda: read_image(path, grey=True), path)
        assert grey.ndim == 2
    ok_or_user_error(lambda: read_depth(path), path)
    ok_or_user_error(lambda: read_confidence(path), path)
    # the detection stage never raises: a bad file is an undetected view whose error names it,
    # and no failure of the detector itself ("detector failed") hides behind it
    d = detect_one(str(path), "ir", "0000", BOARD, {"upsample": None, "fast_large": None, "refine": "saddle"})
    if d["error"]:
        assert d["error"].startswith(str(path)) and "detector failed" not in d["error"], d["error"]


def test_images_every_format_bytes_mutated(work, image_seeds):
    assert len(image_seeds) >= 12, sorted(image_seeds)  # the formats this OpenCV writes
    for name, src in sorted(image_seeds.items()):
        data = src.read_bytes()
        path = work / f"mut_{name}"

        @settings(FEW, max_examples=8)
        @given(mutated_bytes(data))
        def run(b):
            path.write_bytes(b)
            _consume_image(path)

        run()


def _png_with_size(width: int, height: int) -> bytes:
    """A valid 4x4 PNG whose IHDR declares width x height (CRC fixed, so only the size lies)."""
    import cv2

    png = bytearray(cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1].tobytes())
    body = bytearray(png[16:29])
    body[0:8] = struct.pack(">II", width, height)
    return bytes(png[:16] + body + struct.pack(">I", zlib.crc32(b"IHDR" + bytes(body)) & 0xFFFFFFFF) + png[33:])


def _npy_declaring(shape: tuple[int, ...]) -> bytes:
    header = f"{{'descr': '|u1', 'fortran_order': False, 'shape': {shape}, }}"
    header += " " * (117 - len(header)) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + bytes(16)


def _npy(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _tiff(a: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".tif", a)[1].tobytes()


HOSTILE_IMAGES = {  # name -> (bytes, what read_image must say; None: reads)
    "huge.png": (_png_with_size(60000, 60000), "declared size exceeds OpenCV's limit"),  # was cv2.error
    "big.png": (_png_with_size(30000, 30000), "unreadable or truncated image"),
    "zero_width.png": (_png_with_size(0, 4), "unreadable or truncated image"),
    "huge.npy": (_npy_declaring((200000, 200000)), "header declares shape (200000, 200000)"),  # was a 37 GiB allocation
    "empty_rows.npy": (_npy(np.zeros((0, 5), np.int32)), "image has no pixels"),  # was ValueError (min of empty)
    "no_channels.npy": (_npy(np.zeros((4, 4, 0), np.uint8)), "image has no pixels"),
    "five_channels.npy": (_npy(np.zeros((4, 4, 5), np.float32)), "5 channels"),  # was cv2.error with grey=True
    "grey_alpha.npy": (_npy(np.zeros((4, 4, 2), np.uint8)), None),  # grey + alpha: the grey channel
    "four_d.npy": (_npy(np.zeros((2, 2, 2, 2), np.uint8)), "expected a 2-D numeric array"),
    "complex.npy": (_npy(np.zeros((4, 4), complex)), "expected a 2-D numeric array"),
    "bool.npy": (_npy(np.zeros((4, 4), bool)), "expected a 2-D numeric array"),
    "int64.npy": (_npy(-np.ones((4, 4), np.int64)), "unsupported dtype int64"),
    "nan.npy": (_npy(np.full((4, 4), np.nan, np.float32)), None),  # a float IR / depth may hold NaN
    "int8.tif": (_tiff(-np.ones((4, 4), np.int8)), "unsupported dtype int8"),
    "text.png": (b"hello, not a PNG", "unreadable or truncated image"),
    "empty.tif": (b"", "empty file"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_IMAGES))
def test_hostile_images(tmp_path, name):
    from tofcal.capture import read_image

    data, message = HOSTILE_IMAGES[name]
    p = tmp_path / name
    p.write_bytes(data)
    if message is None:
        assert read_image(p, grey=True).ndim == 2
    else:
        with pytest.raises(TofcalError) as e:
            read_image(p, grey=True)
        assert str(e.value).startswith(f"{p}: ") and message in str(e.value), str(e.value)
    _consume_image(p)  # the depth / confidence readers and the detection stage too


def test_folders_and_symlink_loops_where_images_are_expected(tmp_path):
    from tofcal.capture import read_image

    d = tmp_path / "0000.png"
    d.mkdir()
    with pytest.raises(TofcalError, match=f"^{d}: is a folder, not an image file$"):
        read_image(d)
    loop = tmp_path / "0001.png"
    loop.symlink_to(loop)
    with pytest.raises(TofcalError, match=f"^{loop}: no such file \\(a broken or looping symlink\\)$"):
        read_image(loop)


# --- raw ToF frames (tof-depth) -------------------------------------------------------------------

def test_raw_frames_mutated(work):
    from tofcal.depth.tof import raw_frames

    src = work / "raw_seed.npy"
    np.save(src, np.ones((8, 12, 16), np.float32))
    path = work / "raw.npy"

    @FEW
    @given(mutated_bytes(src.read_bytes()))
    def run(b):
        path.write_bytes(b)
        for mmap in (False, True):
            a = ok_or_user_error(lambda: raw_frames(path, 2, mmap=mmap), path)
            if not isinstance(a, TofcalError):
                assert a.shape[0] == 8

    run()


def test_no_temp_files_left_by_the_loaders(work):
    """The exporters above wrote through temp files: none is left in any output folder."""
    left = [p for p in work.rglob(".*.tmp")]
    assert not left, left
    assert os.listdir(work)
