"""capture-check: figures on known geometry, verdict logic, bad files as rows, CLI, --watch."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.check import (CheckThresholds, ViewCheck, board_pose, board_region_mask, coverage_grid,
                          guessed_camera, heatmap_lines, near_duplicates, quadrant_coverage,
                          resolve_thresholds, ros_parameters, ros_progress, run_check, sharpness_px,
                          square_levels, summarize, watch)
from tofcal.check.metrics import depth_on_board, enhance_ir8
from tofcal.detect import Detection
from tofcal.errors import InputError, UsageError
from tofcal.geometry import R_from_rvec, rays_from_pixels, transform

BOARD = Board.parse("checkerboard:9x6:40")
CAM = CameraModel((320, 240), 250.0, 250.0, 159.5, 119.5)


# ---------------------------------------------------------------------------------------
# helpers: detections and images from known geometry
# ---------------------------------------------------------------------------------------
def pose(rx_deg=0.0, ry_deg=0.0, rz_deg=0.0, centre=(0.0, 0.0, 800.0)):
    """R_cam_board, t: board centre at ``centre`` (camera frame), tilted about x, y, z."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [rx_deg, ry_deg, rz_deg], degrees=True).as_matrix()
    c_b = np.array([*BOARD.centre_mm, 0.0])
    t = np.asarray(centre, float) - R @ c_b
    return R, t


def det_from_pose(R, t, *, cam=CAM, camera="rgb", view="0000", board=BOARD):
    pts = cam.project(transform(R, t, board.object_points()))
    return Detection(view, camera, True, cam.image_size, np.arange(board.n_points), pts)


def render(R, t, *, cam=CAM, board=BOARD, ss=3, black=0.1, white=0.9, bg=0.5, blur=0.0):
    """Float image (h, w) 0..1 of the board: supersampled ray casting."""
    import cv2

    w, h = cam.image_size
    u, v = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
    rays = rays_from_pixels(np.column_stack([u.ravel(), v.ravel()]), cam)
    n = R[:, 2]
    s = (n @ t) / (rays @ n)
    Xb = (rays * s[:, None] - t) @ R
    val = np.where(BOARD.is_black(Xb[:, 0], Xb[:, 1]), black, white)
    val = np.where(board.on_plate(Xb[:, 0], Xb[:, 1]), val, bg)
    img = val.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return cv2.GaussianBlur(img, (0, 0), blur) if blur > 0 else img


def row_from(view, dets: dict, *, cams=("rgb", "ir"), cam_models=None, depth_median=None):
    """A ViewCheck as check_view makes it, from detections only (no images)."""
    r = ViewCheck(view=view)
    cam_models = cam_models or {}
    r.figures = {"pose": {}, "ros": {}}
    for c in cams:
        d = dets.get(c)
        r.files[c] = f"{c}/{view}.png"
        r.found[c] = None if d is None else bool(d.found)
        r.sizes[c] = tuple(d.image_size) if d is not None else None
        if d is None:
            continue
        r.detections[c] = d
        if not d.found:
            r.add(f"{c}_not_found")
            continue
        m = cam_models.get(c, CAM)
        r.figures["pose"][c] = board_pose(d, BOARD, m)
        r.figures["ros"][c] = ros_parameters(d, BOARD, d.image_size)
    if depth_median is not None:
        r.figures["depth"] = {"median_mm": depth_median}
    return r


def good_poses(n=16, seed=0):
    """n varied poses: tilted +-35 deg, spread over the image, 500-1100 mm."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        z = 500 + 600 * (i / max(1, n - 1))
        ax, ay = rng.uniform(-35, 35, 2)
        fx = rng.uniform(-0.35, 0.35)
        fy = rng.uniform(-0.3, 0.3)
        out.append(pose(ax, ay, rng.uniform(-20, 20), (fx * z, fy * z, z)))
    return out


def rows_for(poses, *, cams=("rgb", "ir")):
    rows = []
    for i, (R, t) in enumerate(poses):
        v = f"{i:04d}"
        rows.append(row_from(v, {c: det_from_pose(R, t, camera=c, view=v) for c in cams}, cams=cams))
    return rows


def codes(summary):
    return {a["code"]: a for a in summary["advice"]}


# ---------------------------------------------------------------------------------------
# figures on known geometry
# ---------------------------------------------------------------------------------------
def test_ros_parameters_fronto_parallel_rectangle():
    # a 9x6 grid at 10 px spacing, top-left corner at (40, 30), in a 320x240 image
    c, r = np.meshgrid(np.arange(9), np.arange(6))
    pts = np.column_stack([40 + 10.0 * c.ravel(), 30 + 10.0 * r.ravel()])
    d = Detection("v", "rgb", True, (320, 240), np.arange(54), pts)
    x, y, size, skew = ros_parameters(d, BOARD, (320, 240))
    area = 80.0 * 50.0
    border = math.sqrt(area)
    assert size == pytest.approx(math.sqrt(area / (320 * 240)))
    assert skew == pytest.approx(0.0, abs=1e-12)
    assert x == pytest.approx((80.0 - border / 2) / (320 - border))
    assert y == pytest.approx((55.0 - border / 2) / (240 - border))


def test_ros_skew_grows_with_shear_and_progress():
    c, r = np.meshgrid(np.arange(9), np.arange(6))
    pts = np.column_stack([40 + 10.0 * c.ravel() + 3.0 * r.ravel(), 30 + 10.0 * r.ravel()])
    d = Detection("v", "rgb", True, (320, 240), np.arange(54), pts)
    skew = ros_parameters(d, BOARD, (320, 240))[3]
    # at the second outer corner the sheared right edge leans atan(3/10) from the right angle
    ang = math.atan2(3.0, 10.0)
    assert skew == pytest.approx(min(1.0, 2 * ang), rel=1e-9)
    prog = ros_progress([[0.1, 0.2, 0.1, 0.0], [0.8, 0.5, 0.3, 0.25]])
    assert prog["X"]["progress"] == pytest.approx(1.0)
    assert prog["Y"]["progress"] == pytest.approx(0.3 / 0.7)
    assert prog["size"]["progress"] == pytest.approx(0.3 / 0.4)   # counted from 0, as ROS does
    assert prog["skew"]["progress"] == pytest.approx(0.25 / 0.5)


def test_coverage_grid_heatmap_quadrants():
    pts = np.array([[1.0, 1.0], [1.0, 1.0], [319.0, 239.0], [170.0, 10.0]])
    g = coverage_grid(pts, (320, 240), cols=8, rows=6)
    assert g.shape == (6, 8) and g.sum() == 4
    assert g[0, 0] == 2 and g[5, 7] == 1 and g[0, 4] == 1
    lines = heatmap_lines(g)
    assert lines[0] == "|9...5...|" and lines[5] == "|.......5|"
    q = quadrant_coverage(g)
    assert q["lower-left"] == 0 and q["upper-left"] == pytest.approx(1 / 12)


def test_board_pose_distance_and_tilt_signs():
    R, t = pose(20.0, 0.0, 0.0, (30.0, -20.0, 900.0))
    p = board_pose(det_from_pose(R, t), BOARD, CAM)
    assert p["distance_mm"] == pytest.approx(math.sqrt(30 ** 2 + 20 ** 2 + 900 ** 2), rel=1e-6)
    assert p["tilt_deg"] == pytest.approx(20.0, abs=1e-4)
    assert p["tilt_x_deg"] == pytest.approx(20.0, abs=1e-4)  # bottom edge farther
    assert p["tilt_y_deg"] == pytest.approx(0.0, abs=1e-4)
    R, t = pose(0.0, 25.0, 0.0, (0.0, 0.0, 700.0))
    p = board_pose(det_from_pose(R, t), BOARD, CAM)
    assert p["tilt_y_deg"] == pytest.approx(25.0, abs=1e-3)  # left edge farther
    assert p["tilt_x_deg"] == pytest.approx(0.0, abs=1e-3)
    # rolling the board about its normal does not change the tilt
    R2, t2 = pose(0.0, 25.0, 0.0, (0.0, 0.0, 700.0))
    R2 = R2 @ R_from_rvec([0, 0, 0.5])
    t2 = np.array([0.0, 0.0, 700.0]) - R2 @ np.array([*BOARD.centre_mm, 0.0])
    assert board_pose(det_from_pose(R2, t2), BOARD, CAM)["tilt_y_deg"] == pytest.approx(25.0, abs=1e-3)
    # distance scales with the focal length used (guessed intrinsics are documented so)
    p2 = board_pose(det_from_pose(R, t), BOARD, CAM.with_(fx=500.0, fy=500.0))
    assert p2["distance_mm"] == pytest.approx(2 * p["distance_mm"], rel=0.02)


def test_guessed_camera():
    g = guessed_camera((640, 480))
    assert g.fx == pytest.approx(640 / (2 * math.tan(math.radians(35))))
    assert (g.cx, g.cy) == (319.5, 239.5)


def test_region_levels_and_sharpness_on_rendered_board():
    R, t = pose(15, -10, 5, (0, 0, 700))
    d = det_from_pose(R, t)
    region = board_region_mask(d, BOARD, CAM.image_size)
    # the region is the printed checker area (grid hull + one square): compare with its area
    outline = CAM.project(transform(R, t, BOARD.pattern_outline_mm()))
    x, y = outline[:, 0], outline[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert region.sum() == pytest.approx(area, rel=0.03)
    sharp = render(R, t)
    img8 = np.round(sharp * 255).astype(np.uint8)
    lv = square_levels(img8, d, BOARD)
    assert lv["black"] == pytest.approx(0.1 * 255, abs=2) and lv["white"] == pytest.approx(0.9 * 255, abs=2)
    assert lv["contrast"] == pytest.approx(0.8, abs=0.02)
    s0 = sharpness_px(img8, d, BOARD)
    s2 = sharpness_px(np.round(render(R, t, blur=2.0) * 255).astype(np.uint8), d, BOARD)
    assert s0 < 2.5 < 4.0 < s2
    # partial detections have no sharpness figure
    part = Detection("v", "rgb", True, d.image_size, d.ids[:20], d.points_px[:20])
    assert sharpness_px(img8, part, BOARD) is None


def test_ir_dark_contrast_and_noise():
    """A dark 16-bit IR: raw contrast tiny, enhanced contrast high; noise lowers the CNR."""
    R, t = pose(10, 10, 0, (0, 0, 700))
    d = det_from_pose(R, t, camera="ir")
    rng = np.random.default_rng(1)
    base = render(R, t, black=0.5, white=1.0, bg=0.3) * 600
    ir_clean = np.round(base + rng.normal(0, 3, base.shape)).clip(0).astype(np.uint16)
    ir_noisy = np.round(base + rng.normal(0, 150, base.shape)).clip(0).astype(np.uint16)
    raw = square_levels(ir_clean, d, BOARD)
    assert raw["contrast"] == pytest.approx(300 / 65535, rel=0.05)
    e_clean = square_levels(enhance_ir8(ir_clean)[0], d, BOARD)
    e_noisy = square_levels(enhance_ir8(ir_noisy)[0], d, BOARD)
    assert e_clean["contrast"] > 0.4 and e_clean["cnr"] > 20
    assert e_noisy["cnr"] < 4


def test_depth_on_board_plane_and_bent():
    R, t = pose(20, 0, 0, (0, 0, 800))
    d = det_from_pose(R, t, camera="ir")
    region = board_region_mask(d, BOARD, CAM.image_size)
    w, h = CAM.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = rays_from_pixels(np.column_stack([u.ravel(), v.ravel()]), CAM)
    n = R[:, 2]
    z = ((n @ t) / (rays @ n)).reshape(h, w)
    rng = np.random.default_rng(0)
    depth = z + rng.normal(0, 2.0, z.shape)
    depth[:10, :] = np.nan
    f = depth_on_board(depth, region, CAM)
    assert f["valid_fraction"] == pytest.approx(1.0)
    assert f["plane_rms_mm"] == pytest.approx(2.0, rel=0.15)
    assert f["inlier_fraction"] > 0.95
    assert f["plane_tilt_deg"] == pytest.approx(20.0, abs=1.0)
    bent = depth + 0.02 * ((u - 160) ** 2)  # a bowed board: ~75 mm deep over its ~125 px width
    bent[region & (rng.random(z.shape) < 0.4)] = np.nan
    fb = depth_on_board(bent, region, CAM)
    assert fb["valid_fraction"] == pytest.approx(0.6, abs=0.05)
    assert fb["plane_rms_mm"] > 5.0 or fb["inlier_fraction"] < 0.8


# ---------------------------------------------------------------------------------------
# verdict logic on constructed detections
# ---------------------------------------------------------------------------------------
def test_good_constructed_set_passes():
    rows = rows_for(good_poses(16))
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert s["verdict"] == "PASS", s["advice"]
    assert s["n_usable"] == 16 and s["n_distinct"] == 16
    assert s["tilt"]["max_deg"] > 30


def test_too_few_pairs_fail_and_warn():
    rows = rows_for(good_poses(6))
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert s["verdict"] == "FAIL"
    assert codes(s)["too_few_views"]["message"].startswith("only 6 usable pairs; 15 or more recommended")
    rows = rows_for(good_poses(12))
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert codes(s)["few_views"]["message"] == "only 12 usable pairs; 15 or more recommended"
    assert codes(s)["few_views"]["level"] == "WARN"


def test_ir_missing_views_are_not_usable_and_named():
    P = good_poses(16)
    rows = rows_for(P)
    for k in (7, 12):
        R, t = P[k]
        v = f"{k:04d}"
        rows[k] = row_from(v, {"rgb": det_from_pose(R, t, view=v),
                               "ir": Detection(v, "ir", False, CAM.image_size, error="board not found")})
        rows[k].add("ir_dark", "IR too dark even after enhancement (contrast 0.05 < 0.25)")
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    c = codes(s)
    assert c["ir_dark"]["message"] == "views 0007, 0012: IR too dark even after enhancement"
    assert c["ir_not_found"]["views"] == ["0007", "0012"]
    assert s["n_usable"] == 14 and s["verdict"] == "WARN"


def test_no_tilt_fails():
    rng = np.random.default_rng(3)
    P = [pose(rng.uniform(-4, 4), rng.uniform(-4, 4), 0,
              (rng.uniform(-0.35, 0.35) * z, rng.uniform(-0.3, 0.3) * z, z))
         for z in np.linspace(500, 1100, 16)]
    s = summarize(rows_for(P), cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert s["verdict"] == "FAIL"
    assert codes(s)["no_tilt"]["message"].startswith(
        "all boards within 15 degrees of fronto-parallel: focal length will be poorly determined")


def test_poor_coverage_and_empty_quadrant():
    # every board in the upper half of the image, far away (small)
    rng = np.random.default_rng(4)
    P = [pose(rng.uniform(-30, 30), rng.uniform(-30, 30), 0, (rng.uniform(-0.2, 0.2) * 1400, -0.2 * 1400, 1400))
         for _ in range(16)]
    s = summarize(rows_for(P), cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    msgs = [a["message"] for a in s["advice"]]
    assert "no view covers the lower-left quarter of the ToF image" in msgs
    assert "no view covers the lower-right quarter of the RGB image" in msgs
    assert s["verdict"] == "FAIL" and "coverage_ir" in codes(s)
    assert s["coverage"]["ir"]["fraction"] < 0.35


def test_near_duplicates_flagged_and_not_counted():
    P = good_poses(16)
    R, t = P[3]
    P.append((R_from_rvec([0.01, 0, 0]) @ R, t + np.array([2.0, 0, 0])))  # ~0.6 deg, 2 mm
    rows = rows_for(P)
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert s["duplicates"] == {"0016": "0003"}
    assert s["n_usable"] == 17 and s["n_distinct"] == 16
    assert codes(s)["duplicate"]["views"] == ["0016"]
    # summarize twice (as --watch does): the duplicate issue is not repeated
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert sum(i["code"] == "duplicate" for i in rows[16].issues) == 1
    poses = {"a": board_pose(det_from_pose(*P[0]), BOARD, CAM), "b": board_pose(det_from_pose(*P[1]), BOARD, CAM)}
    assert near_duplicates(poses, rotation_deg=2.0, translation_frac=0.03) == {}


def test_distance_spread_warning_uses_depth():
    P = good_poses(16)
    rows = rows_for(P)
    for r in rows:
        r.figures["depth"] = {"median_mm": 800.0 + float(r.view) * 5}
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    assert s["distance"]["source"] == "depth"
    assert "distance_spread" in codes(s) and s["verdict"] == "WARN"


def test_thresholds_precedence_and_errors():
    t = resolve_thresholds(rig_check={"pairs_warn": 12, "plane_rms_warn_mm": 5},
                           overrides=["pairs_warn=20", "coverage_cols=10"])
    assert t.pairs_warn == 20 and t.plane_rms_warn_mm == 5.0 and t.coverage_cols == 10
    assert isinstance(t.pairs_warn, int)
    with pytest.raises(UsageError, match="unknown threshold 'nope'"):
        resolve_thresholds(overrides=["nope=1"])
    with pytest.raises(UsageError, match="name=value"):
        resolve_thresholds(overrides=["pairs_warn"])
    with pytest.raises(InputError, match="must be a number"):
        resolve_thresholds(rig_check={"pairs_warn": "many"})
    rows = rows_for(good_poses(10))
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard",
                  thresholds=resolve_thresholds(overrides=["pairs_warn=10", "pairs_fail=5"]))
    assert "too_few_views" not in codes(s)
    assert "few_views" not in codes(s)


# ---------------------------------------------------------------------------------------
# whole sets on disk (synthetic), bad files as rows, CLI and --watch
# ---------------------------------------------------------------------------------------
SPEC = "checkerboard:9x6:40:480x360"


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    """3 synthetic views (small images; the board is found in RGB and IR in all three)."""
    from tofcal.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("cc") / "set"
    cfg = SynthConfig(n_views=3, seed=0, rgb_size=(480, 360), tof_size=(240, 180), supersample=2,
                      tof_supersample=2)
    synthesize(cfg, out)
    return out


class Dets:
    """Detections of a finished check, reusable as a detection set (.get(view, camera))."""

    def __init__(self, rows):
        self.d = {(r.view, c): det for r in rows for c, det in r.detections.items()}

    def get(self, view, camera):
        return self.d.get((view, camera))


@pytest.fixture(scope="module")
def synth_cache(synth_set, tmp_path_factory):
    """The detection cache of the synthetic set (detections.json, as `tofcal detect` writes)."""
    from tofcal.capture import load_capture_set
    from tofcal.check.run import detections_for

    path = tmp_path_factory.mktemp("det") / "detections.json"
    cs = load_capture_set(synth_set)
    ds = detections_for(cs, Board.parse(SPEC), cs.views, cache=path, jobs=1, show_progress=False)
    return path, ds


@pytest.fixture(scope="module")
def synth_report(synth_set, synth_cache):
    return run_check(synth_set, Board.parse(SPEC), jobs=1, detection_set=synth_cache[1])


def copy_set(src: Path, dst: Path, stems=None) -> Path:
    for sub in ("rgb", "ir", "depth"):
        (dst / sub).mkdir(parents=True)
        for p in sorted((src / sub).iterdir()):
            if stems is None or p.stem in stems:
                shutil.copy(p, dst / sub / p.name)
    shutil.copy(src / "rig.toml", dst / "rig.toml")
    return dst


def test_synthetic_set_rows(synth_report):
    rep = synth_report
    assert len(rep.rows) == 3
    for r in rep.rows:
        assert r.found == {"rgb": True, "ir": True, "depth": None}
        ir, dep = r.figures["ir"], r.figures["depth"]
        assert ir["contrast_raw"] < 0.02 < 0.25 < ir["contrast_enhanced"]  # dark raw IR, rescued
        assert ir["saturated_board"] == 0 and ir["nosignal_board"] < 0.01
        assert dep["valid_fraction"] > 0.9 and dep["plane_rms_mm"] < 10 and dep["inlier_fraction"] > 0.9
        assert 300 < r.figures["pose"]["rgb"]["distance_mm"] < 2000
        assert 1.0 < r.figures["rgb"]["sharpness_px"] < 3.0
    assert rep.verdict == "FAIL" and rep.summary["n_usable"] == 3
    d = rep.to_dict()
    json.dumps(d, allow_nan=False)  # every figure is plain JSON


def test_bad_files_are_rows(synth_set, synth_report, tmp_path):
    s = copy_set(synth_set, tmp_path / "bad")
    (s / "rgb" / "0001.png").write_bytes(b"")                                  # empty
    data = (s / "ir" / "0002.png").read_bytes()
    (s / "ir" / "0002.png").write_bytes(data[: len(data) // 3])               # truncated
    (s / "depth" / "0000.png").unlink()                                        # unpaired
    import cv2
    small = cv2.imread(str(s / "rgb" / "0000.png"))
    cv2.imwrite(str(s / "rgb" / "0009.png"), cv2.resize(small, (100, 80)))    # unpaired + wrong size
    rep = run_check(s, Board.parse(SPEC), jobs=1, detection_set=Dets(synth_report.rows))
    by = {r.view: r for r in rep.rows}
    assert set(by) == {"0000", "0001", "0002", "0009"}
    assert any("empty file" in i["message"] for i in by["0001"].issues)
    assert by["0001"].found["rgb"] is False
    assert any("unreadable" in i["message"] or "truncated" in i["message"] for i in by["0002"].issues)
    assert any(i["code"] == "missing_file" and "depth/" in i["message"] for i in by["0000"].issues)
    assert by["0000"].found["rgb"] and by["0000"].found["ir"] and "depth" not in by["0000"].figures
    assert by["0009"].has("size_mismatch") and by["0009"].has("missing_file")
    assert "0009" not in rep.summary["usable_views"]
    from tofcal.check import format_report
    text = format_report(rep)
    assert "ERR" in text and "unpaired" in text


def test_saturated_and_blank_ir_get_the_right_advice(synth_set, synth_report, tmp_path):
    """An all-65535 IR frame needs less light, an all-0 frame is no signal: neither is the
    'raise the exposure' of a merely dim frame."""
    import cv2

    s = copy_set(synth_set, tmp_path / "sat")
    cv2.imwrite(str(s / "ir" / "0001.png"), np.full((180, 240), 65535, np.uint16))
    cv2.imwrite(str(s / "ir" / "0002.png"), np.zeros((180, 240), np.uint16))
    rep = run_check(s, Board.parse(SPEC), jobs=1)
    by = {r.view: r for r in rep.rows}
    assert by["0001"].has("ir_saturated_image") and not by["0001"].has("ir_low_range")
    assert "lower the exposure" in next(i["message"] for i in by["0001"].issues if i["code"] == "ir_saturated_image")
    assert by["0002"].has("ir_no_image") and not by["0002"].has("ir_low_range")
    assert not by["0000"].has("ir_saturated_image") and not by["0000"].has("ir_no_image")


def test_cli_exit_codes_json_and_shared_cache(synth_set, synth_cache, tmp_path, run_cli):
    from tofcal.detect.stage import DetectionSet

    det = tmp_path / "detections.json"
    shutil.copy(synth_cache[0], det)
    before = det.read_text()
    common = ["capture-check", synth_set, "--board", SPEC, "-j", "1", "--detections", det]
    js = tmp_path / "cc.json"
    code, out, err = run_cli(*common, "--json", js)
    assert code == 3 and "verdict: FAIL" in out and "only 3 usable pairs" in err
    d = json.loads(js.read_text())
    assert d["verdict"] == "FAIL" and len(d["views"]) == 3 and d["thresholds"]["pairs_warn"] == 15
    assert d["views"][0]["figures"]["ir"]["contrast_enhanced"] > 0.25 and "provenance" in d
    # the cache was reused and is still a detections file calibrate can load
    ds = DetectionSet.load(det)
    assert len(ds.found("rgb")) == 3 and len(ds.found("ir")) == 3
    assert json.loads(before)["detections"] == json.loads(det.read_text())["detections"]
    # an existing --json is not replaced without --force
    code, _, err = run_cli(*common, "--json", js)
    assert code == 1 and "already exists" in err
    # loosened pair/pose limits: no FAIL left; WARN is exit 0, or 3 with --strict
    loose = ["-t", "pairs_fail=1", "-t", "pairs_warn=2", "-t", "coverage_fail=0", "-t", "tilt_max_fail_deg=0"]
    code, out, _ = run_cli(*common, *loose)
    assert out.strip().splitlines()[-1] in ("verdict: WARN", "verdict: PASS") and code == 0
    code, out, _ = run_cli(*common, "--strict", *loose, "-t", "coverage_warn=1.01", "--json", js, "--force")
    assert code == 3 and out.strip().endswith("verdict: WARN")
    assert json.loads(js.read_text())["verdict"] == "WARN"


def test_cli_bad_input_one_line(tmp_path, run_cli, synth_set):
    code, out, err = run_cli("capture-check", tmp_path / "nope", "--board", "checkerboard:9x6:40")
    assert code == 1 and "no such capture-set folder" in err and len(err.strip().splitlines()) == 1
    code, out, err = run_cli("capture-check", synth_set, "--board", "checkerboard:9x6")
    assert code == 1 and "bad board spec" in err and len(err.strip().splitlines()) == 1
    code, out, err = run_cli("capture-check", synth_set, "-t", "bogus=1")
    assert code == 2 and "unknown threshold" in err


def test_watch_picks_up_new_file(synth_set, synth_report, tmp_path):
    s = copy_set(synth_set, tmp_path / "w", stems={"0000", "0001"})
    reports = []
    calls = []

    def fake_sleep(_):
        calls.append(1)
        if len(calls) == 1:  # a new view arrives while watching
            for sub in ("rgb", "ir", "depth"):
                shutil.copy(synth_set / sub / "0002.png", s / sub / "0002.png")

    seen = []
    import tofcal.check.run as run_mod
    orig = run_mod.check_rows

    def spy(cs, board, views, **kw):
        seen.append([v.stem for v in views])
        return orig(cs, board, views, **kw)

    run_mod.check_rows = spy
    try:
        last = watch(s, Board.parse(SPEC), on_report=reports.append, iterations=3, sleep=fake_sleep,
                     jobs=1, detection_set=Dets(synth_report.rows))
    finally:
        run_mod.check_rows = orig
    assert [len(r.rows) for r in reports] == [2, 3]   # the third poll saw no change
    assert seen == [["0000", "0001"], ["0002"]]        # only the new view was re-checked
    assert reports[-1].rows[2].found["ir"] is True
    assert last is reports[-1] and len(calls) == 2


def test_cli_watch_iterations(synth_set, synth_cache, tmp_path, run_cli):
    det = tmp_path / "detections.json"
    shutil.copy(synth_cache[0], det)
    code, out, err = run_cli("capture-check", synth_set, "--watch", "--watch-iterations", "2",
                             "--watch-interval", "0.01", "-j", "1", "--detections", det)
    assert out.count("verdict: FAIL") == 1 and code == 3  # printed once: nothing changed between polls


# ---------------------------------------------------------------------------------------
# thresholds against calibration accuracy (the synthetic rig, exact corners + 0.1 px noise)
# ---------------------------------------------------------------------------------------
def _synthetic_detections(cfg, *, noise_px=0.1, seed=0):
    from tofcal.geometry import invert
    from tofcal.synth import sample_poses, true_rig

    rig = true_rig(cfg)
    b = cfg.board_obj
    rng = np.random.default_rng(seed)
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    out = []
    for i, p in enumerate(sample_poses(cfg, rig)):
        X = transform(p.R_rgb_board, p.t_rgb_board_mm, b.object_points())
        ids = np.arange(b.n_points)
        rgb = rig.rgb.project(X) + rng.normal(0, noise_px, (b.n_points, 2))
        tof = rig.tof.project(transform(R_tof_rgb, t_tof_rgb, X)) + rng.normal(0, noise_px, (b.n_points, 2))
        v = f"{i:04d}"
        out.append({"rgb": Detection(v, "rgb", True, cfg.rgb_size, ids, rgb),
                    "ir": Detection(v, "ir", True, cfg.tof_size, ids, tof)})
    return rig, out


def _verdict_and_errors(cfg, n_views=None):
    from tofcal.solve.stereo import StereoView, calibrate_stereo

    rig, dets = _synthetic_detections(cfg)
    dets = dets[:n_views] if n_views else dets
    b = cfg.board_obj
    rows = []
    for d in dets:  # what capture-check sees: rough (guessed) intrinsics, no depth
        r = ViewCheck(view=d["rgb"].view)
        r.figures = {"pose": {}, "ros": {}}
        for c, det in d.items():
            r.files[c], r.found[c], r.sizes[c] = f"{c}/{det.view}.png", True, det.image_size
            r.detections[c] = det
            r.figures["pose"][c] = board_pose(det, b, guessed_camera(det.image_size))
            r.figures["ros"][c] = ros_parameters(det, b, det.image_size)
        rows.append(r)
    s = summarize(rows, cameras=("rgb", "ir"), board_kind="checkerboard", thresholds=CheckThresholds())
    res = calibrate_stereo([StereoView(d["rgb"].view, d["rgb"].ids, d["rgb"].points_px, d["ir"].ids,
                                       d["ir"].points_px) for d in dets], b,
                           rgb_size=cfg.rgb_size, tof_size=cfg.tof_size)
    err = {"t_mm": float(np.linalg.norm(res.t_rgb_tof_mm - rig.t_rgb_tof_mm)),
           "tof_f": abs(res.tof.fx / rig.tof.fx - 1), "rgb_f": abs(res.rgb.fx / rig.rgb.fx - 1)}
    return s, err


def _within_goals(e):
    """The accuracy goals (issue 4) that a solve without depth residuals can be held to."""
    return e["t_mm"] <= 0.5 and e["tof_f"] <= 1e-3 and e["rgb_f"] <= 3e-4


def test_thresholds_separate_sets_that_calibrate_from_sets_that_do_not():
    """Measured on the default synthetic rig (docs/capture-check.md has the full table)."""
    from tofcal.synth import SynthConfig

    s, e = _verdict_and_errors(SynthConfig(n_views=20, seed=0))
    assert s["verdict"] != "FAIL", s["advice"]
    assert _within_goals(e), e
    cases = {"few views": (SynthConfig(n_views=20, seed=0), 6, "too_few_views"),
             "ten views": (SynthConfig(n_views=20, seed=0), 10, "too_few_views"),
             "no tilt": (SynthConfig(n_views=20, seed=0, max_tilt_deg=6.0), None, "no_tilt"),
             "far, small boards": (SynthConfig(n_views=20, seed=0, distance_mm=(1700.0, 1900.0)), None,
                                   "board_size_rgb")}
    for name, (cfg, n, code) in cases.items():
        s, e = _verdict_and_errors(cfg, n)
        assert s["verdict"] == "FAIL" and code in codes(s), (name, s["advice"])
        assert not _within_goals(e), (name, e)


def test_single_camera_set_counts_views():
    rows = rows_for(good_poses(8), cams=("rgb",))
    s = summarize(rows, cameras=("rgb",), board_kind="checkerboard", thresholds=CheckThresholds())
    assert codes(s)["too_few_views"]["message"].startswith("only 8 usable views;")
    assert "ir" not in s["coverage"] and s["n_usable"] == 8


def test_hole_board_depth_leaves_the_holes_out():
    holes = Board.parse("holes:6x5:60:30:420x360")
    R, t = pose(15, -10, 0, (0, 0, 900))
    t = np.array([0.0, 0.0, 900.0]) - R @ np.array([*holes.centre_mm, 0.0])
    pts = CAM.project(transform(R, t, holes.object_points()))
    d = Detection("v", "depth", True, CAM.image_size, np.arange(holes.n_points), pts)
    region = board_region_mask(d, holes, CAM.image_size)
    w, h = CAM.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = rays_from_pixels(np.column_stack([u.ravel(), v.ravel()]), CAM)
    n = R[:, 2]
    s = (n @ t) / (rays @ n)
    Xb = (rays * s[:, None] - t) @ R
    z = s.reshape(h, w).copy()
    through = holes.in_hole(Xb[:, 0], Xb[:, 1]).reshape(h, w)
    z[through] = 2500.0  # the wall seen through the holes
    with_holes = depth_on_board(z, region, CAM, det=d, board=holes)
    as_checker = depth_on_board(z, region, CAM)
    assert with_holes["inlier_fraction"] > 0.97 and with_holes["plane_rms_mm"] < 1.0
    assert as_checker["inlier_fraction"] < with_holes["inlier_fraction"] - 0.1
    # a detection with holes missing (a partial grid) is handled the same way
    part = Detection("v", "depth", True, CAM.image_size, np.arange(holes.n_points)[3:], pts[3:])
    partial = depth_on_board(z, region, CAM, det=part, board=holes)
    assert partial["inlier_fraction"] > 0.97
    assert abs(partial["n_pixels"] - with_holes["n_pixels"]) <= 0.01 * with_holes["n_pixels"]


def test_priors_from_results_file_and_inline_table(tmp_path):
    from tofcal.check import load_prior
    from tofcal.check.view import _camera_for

    tof = CameraModel((320, 240), 241.7, 241.2, 161.4, 118.3)
    (tmp_path / "calib.json").write_text(json.dumps(
        {"schema": "tofcal.results", "schema_version": 1, "kind": "stereo",
         "cameras": {"rgb": CAM.with_(image_size=(640, 480)).to_dict(), "tof": tof.to_dict()}}))
    got = load_prior(tmp_path / "calib.json", camera="tof")
    assert got.fx == pytest.approx(241.7) and got.image_size == (320, 240)
    inline = load_prior({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "image_size": [640, 480]}, camera="rgb")
    assert inline.fx == 500
    with pytest.raises(InputError, match="no such prior file"):
        load_prior(tmp_path / "missing.json", camera="rgb")
    with pytest.raises(InputError, match="image_size"):
        load_prior({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}, camera="rgb")
    # a prior for another resolution is scaled to the image (pixel-centre convention)
    cam, how = _camera_for("ir", (160, 120), {"ir": tof})
    assert how == "prior-scaled" and cam.fx == pytest.approx(241.7 / 2)
    assert cam.cx == pytest.approx((161.4 + 0.5) / 2 - 0.5)
    cam, how = _camera_for("rgb", (640, 480), {})
    assert how == "guessed"


def test_cli_priors_give_true_distances(synth_set, synth_cache, tmp_path, run_cli):
    det = tmp_path / "detections.json"
    shutil.copy(synth_cache[0], det)
    js = tmp_path / "cc.json"
    truth = synth_set / "truth.json"
    code, out, _ = run_cli("capture-check", synth_set, "-j", "1", "--detections", det, "--json", js,
                           "--rgb-prior", truth, "--tof-prior", truth)
    assert code == 3
    d = json.loads(js.read_text())
    true_views = json.loads(truth.read_text())["views"]
    for v, tv in zip(d["views"], true_views):
        p = v["figures"]["pose"]["rgb"]
        assert p["intrinsics"] == "prior"
        c_true = np.asarray(tv["R_rgb_board"]) @ np.array([*Board.parse(SPEC).centre_mm, 0]) + tv["t_rgb_board_mm"]
        assert p["distance_mm"] == pytest.approx(np.linalg.norm(c_true), rel=0.01)
        # the sensor-measured distance on the board agrees too (depth is along z, centre ~ median)
        assert v["figures"]["depth"]["median_mm"] == pytest.approx(c_true[2], rel=0.1)
    assert d["summary"]["distance"]["source"] == "depth"


def test_unexpected_failure_is_a_row(synth_set, monkeypatch):
    import tofcal.check.run as run_mod

    def boom(view, board, **kw):
        if view.stem == "0001":
            raise ValueError("odd content")
        return orig(view, board, **kw)

    orig = run_mod.check_view
    monkeypatch.setattr(run_mod, "check_view", boom)
    from tofcal.capture import load_capture_set

    cs = load_capture_set(synth_set)
    rows = run_mod.check_rows(cs, Board.parse(SPEC), cs.views[:2], thresholds=CheckThresholds(),
                              priors={}, detection_set=None, jobs=1)
    assert rows[1].has("check_error") and "odd content" in rows[1].issues[0]["message"]
    assert rows[1].found == {"rgb": False, "ir": False, "depth": False}
