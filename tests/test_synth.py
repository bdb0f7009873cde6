"""The synthetic RGB-ToF rig: determinism, truth file, and truth matching what was rendered."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.capture import load_capture_set, read_depth, read_image
from tofcal.errors import InputError
from tofcal.formats.results import read_json, read_results
from tofcal.geometry import compose, invert, project_points, rays_from_pixels
from tofcal.synth import (SynthConfig, distance_range_mm, sample_poses, subsample_rays, synthesize,
                          true_rig, wall_distance_mm, _outline_samples)

SMALL = dict(n_views=3, rgb_size=(640, 480), tof_size=(160, 120), seed=7)


@pytest.fixture(scope="module")
def noisy_sets(tmp_path_factory):
    """The same small noisy config rendered twice into two folders."""
    cfg = SynthConfig(**SMALL)
    a, b = tmp_path_factory.mktemp("synth_a"), tmp_path_factory.mktemp("synth_b")
    return cfg, synthesize(cfg, a), a, b, synthesize(cfg, b)


@pytest.fixture(scope="module")
def clean_set(tmp_path_factory):
    """Default image sizes, no noise: the truth must match the rendered images."""
    cfg = SynthConfig(n_views=4, noise=False, seed=3)
    out = tmp_path_factory.mktemp("synth_clean")
    return cfg, synthesize(cfg, out), out


@pytest.fixture(scope="module")
def hole_set(tmp_path_factory):
    cfg = SynthConfig(board="holes:8x8:70:40:800x600", n_views=2, rgb_size=(640, 480),
                      tof_size=(320, 240), seed=5)
    out = tmp_path_factory.mktemp("synth_holes")
    return cfg, synthesize(cfg, out), out


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_same_seed_same_bytes(noisy_sets):
    cfg, truth_a, a, b, truth_b = noisy_sets
    names = _files(a)
    assert names == _files(b)
    images = [n for n in names if n.endswith(".png")]
    assert len(images) == 3 * cfg.n_views
    for n in images + ["rig.toml"]:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    ta, tb = read_json(a / "truth.json"), read_json(b / "truth.json")
    ta.pop("provenance"), tb.pop("provenance")
    assert ta == tb
    assert truth_a["files"] == truth_b["files"]


def test_other_seed_other_images(noisy_sets, tmp_path):
    cfg, truth, a, _, _ = noisy_sets
    other = synthesize(SynthConfig(**{**SMALL, "seed": 8, "n_views": 1}), tmp_path)
    assert other["files"]["rgb/0000.png"] != truth["files"]["rgb/0000.png"]
    assert other["views"][0]["R_rgb_board"] != truth["views"][0]["R_rgb_board"]


def test_truth_file_schema_and_capture_set(noisy_sets):
    cfg, truth, a, _, _ = noisy_sets
    d = read_results(a / "truth.json")
    assert d["kind"] == "truth" and d["depth_kind"] == "z"
    rig = true_rig(cfg)
    assert CameraModel.from_dict(d["cameras"]["rgb"]) == rig.rgb
    assert CameraModel.from_dict(d["cameras"]["tof"]) == rig.tof
    assert np.allclose(d["extrinsics"]["tof_to_rgb"]["R"], rig.R_rgb_tof)
    assert np.allclose(d["extrinsics"]["tof_to_rgb"]["t_mm"], rig.t_rgb_tof_mm)
    assert d["depth_model"]["scale"] == cfg.depth_scale
    assert d["depth_model"]["offset_mm"] == cfg.depth_offset_mm
    assert SynthConfig.from_dict(d["synth"]) == cfg and "provenance" in d
    board = Board.from_dict(d["board"])
    obj = board.object_points()
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    assert [v["view"] for v in d["views"]] == ["0000", "0001", "0002"]
    for v in d["views"]:
        R, t = np.array(v["R_rgb_board"]), np.array(v["t_rgb_board_mm"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        rgb_px, tof_px = np.array(v["rgb_points_px"]), np.array(v["tof_points_px"])
        assert rgb_px.shape == tof_px.shape == (board.n_points, 2)
        Rt, tt = compose(R_tof_rgb, t_tof_rgb, R, t)
        assert np.allclose(project_points(obj @ Rt.T + tt, rig.tof), tof_px, atol=1e-9)
        near, far = distance_range_mm(cfg)
        assert near <= v["distance_mm"] <= far and v["tilt_deg"] <= cfg.max_tilt_deg + 1e-9
    cs = load_capture_set(a)
    assert not cs.problems
    assert [v.stem for v in cs.views] == ["0000", "0001", "0002"]
    assert cs.config.board == board.spec and cs.config.depth_kind == "z" and cs.config.depth_unit_mm == 1.0
    rgb = read_image(cs.views[0].rgb)
    ir = read_image(cs.views[0].ir)
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert ir.shape == (120, 160) and ir.dtype == np.uint16


def test_subsample_rays_invert_the_true_distortion():
    cam = CameraModel((64, 48), 50.0, 50.5, 32.2, 23.6, dist=(-0.25, 0.08, 1e-3, -5e-4, 0.0))
    xs, ys = subsample_rays(cam, 3)
    assert xs.shape == (9, 48, 64)
    rays = np.column_stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    px = project_points(rays, cam).reshape(9, 48, 64, 2)
    sub_u = px[..., 0] - np.arange(64)[None, None, :]
    sub_v = px[..., 1] - np.arange(48)[None, :, None]
    # each sub-sample sits at a fixed offset inside its pixel (float32 storage: ~1e-5 px)
    assert np.ptp(sub_u, axis=(1, 2)).max() < 1e-4 and np.ptp(sub_v, axis=(1, 2)).max() < 1e-4
    off_u, off_v = sub_u[:, 0, 0], sub_v[:, 0, 0]
    assert np.all(np.abs(off_u) < 0.5) and np.all(np.abs(off_v) < 0.5)
    assert len(np.unique(np.round(off_u, 4))) == 9 == len(np.unique(np.round(off_v, 4)))
    assert abs(off_u.mean()) < 1e-4 and abs(off_v.mean()) < 1e-4


def test_tof_intrinsics_scale_with_size():
    a = true_rig(SynthConfig(tof_size=(320, 240))).tof
    b = true_rig(SynthConfig(tof_size=(160, 120))).tof
    assert b.image_size == (160, 120)
    assert b.fx == pytest.approx(a.fx / 2) and b.fy == pytest.approx(a.fy / 2)
    assert b.cx == pytest.approx((a.cx + 0.5) / 2 - 0.5) and b.dist == a.dist
    fov = 2 * np.degrees(np.arctan(a.width / 2 / a.fx))
    assert 60 < fov < 70


def test_poses_stay_inside_both_images_and_cover_them():
    cfg = SynthConfig(n_views=20, seed=11)
    rig = true_rig(cfg)
    poses = sample_poses(cfg, rig)
    board = cfg.board_obj
    outline = _outline_samples(board)
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    near, far = distance_range_mm(cfg)
    seen = []
    for p in poses:
        P = outline @ p.R_rgb_board.T + p.t_rgb_board_mm
        for cam, Q in ((rig.rgb, P), (rig.tof, P @ R_tof_rgb.T + t_tof_rgb)):
            assert np.all(Q[:, 2] > 0)
            px = project_points(Q, cam)
            w, h = cam.image_size
            assert px.min() >= 10 and np.all(px.max(axis=0) <= np.array([w - 11, h - 11]))
        assert near <= p.distance_mm <= far and p.tilt_deg <= 45 + 1e-9 and abs(p.roll_deg) <= 30
        seen.append(project_points(board.object_points() @ p.R_rgb_board.T + p.t_rgb_board_mm, rig.rgb))
    seen = np.concatenate(seen)
    assert np.ptp(seen[:, 0]) > 0.75 * rig.rgb.width and np.ptp(seen[:, 1]) > 0.7 * rig.rgb.height
    d = [p.distance_mm for p in poses]
    t = [p.tilt_deg for p in poses]
    assert max(d) - min(d) > 0.5 * (far - near) and max(t) > 30


def _match_error(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    dist, _ = cKDTree(truth).query(found)
    return dist


def test_zero_noise_corners_match_truth(clean_set):
    """OpenCV's SB corners on the rendered images against the true projections."""
    cfg, truth, out = clean_set
    board = cfg.board_obj
    err_rgb, err_ir, found_rgb, found_ir = [], [], 0, 0
    for v in truth["views"]:
        grey = cv2.imread(str(out / "rgb" / f"{v['view']}.png"), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=cv2.CALIB_CB_ACCURACY)
        if ok:
            found_rgb += 1
            err_rgb.append(_match_error(c.reshape(-1, 2), np.array(v["rgb_points_px"])))
        ir = cv2.imread(str(out / "ir" / f"{v['view']}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        ir8 = np.rint((ir - ir.min()) / (ir.max() - ir.min()) * 255).astype(np.uint8)
        f = 3
        up = cv2.resize(ir8, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)
        ok, c = cv2.findChessboardCornersSB(up, board.pattern_size,
                                            flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if ok:
            found_ir += 1
            err_ir.append(_match_error((c.reshape(-1, 2) + 0.5) / f - 0.5, np.array(v["tof_points_px"])))
    assert found_rgb == cfg.n_views and found_ir >= cfg.n_views - 1
    med_rgb, med_ir = np.median(np.concatenate(err_rgb)), np.median(np.concatenate(err_ir))
    assert med_rgb < 0.05, med_rgb
    assert med_ir < 0.1, med_ir


def _square_centres(board: Board) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) centres of every checker square (board frame) and whether each is black."""
    i, j = np.meshgrid(np.arange(-1, board.cols), np.arange(-1, board.rows))
    x, y = (i.ravel() + 0.5) * board.pitch_mm, (j.ravel() + 0.5) * board.pitch_mm
    return np.column_stack([x, y, np.zeros_like(x)]), board.is_black(x, y)


def _tof_pose(rig, v):
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    return compose(R_tof_rgb, t_tof_rgb, np.array(v["R_rgb_board"]), np.array(v["t_rgb_board_mm"]))


def test_ir_is_dark_with_weak_contrast(noisy_sets):
    cfg, truth, a, _, _ = noisy_sets
    rig = true_rig(cfg)
    centres, black = _square_centres(cfg.board_obj)
    for v in truth["views"]:
        ir = cv2.imread(str(a / "ir" / f"{v['view']}.png"), cv2.IMREAD_UNCHANGED)
        assert ir.dtype == np.uint16
        R, t = _tof_pose(rig, v)
        px = np.rint(project_points(centres @ R.T + t, rig.tof)).astype(int)
        amp = ir[px[:, 1], px[:, 0]].astype(float)
        white, dark = np.median(amp[~black]), np.median(amp[black])
        assert np.percentile(amp, 99) < 0.02 * 65535
        assert 0.35 < dark / white < 0.65, (dark, white)
        assert white > 100  # dark, not black: the board is still above the noise
    # no hot pixels by default: nothing far brighter than the board
    ir = cv2.imread(str(a / "ir" / "0000.png"), cv2.IMREAD_UNCHANGED)
    assert np.count_nonzero(ir > 3000) == 0


def test_hot_pixels_when_asked():
    from tofcal.synth import hot_pixels

    cfg = SynthConfig(ir_hot_fraction=2e-4, tof_size=(320, 240))
    rows, cols, values = hot_pixels(cfg)
    assert len(rows) == round(2e-4 * 320 * 240) and np.all((values >= 2000) & (values <= 6000))


def test_depth_has_invalid_pixels_and_noise(noisy_sets):
    cfg, truth, a, _, _ = noisy_sets
    for v in truth["views"]:
        d = read_depth(a / "depth" / f"{v['view']}.png")
        assert np.isnan(d).any()
        assert np.mean(np.isfinite(d)) > 0.5


def test_depth_systematic_error_as_the_model_says(clean_set):
    cfg, truth, out = clean_set
    rig = true_rig(cfg)
    model = rig.depth_model
    centres, _ = _square_centres(cfg.board_obj)
    resid_model, resid_true, expected = [], [], []
    for v in truth["views"]:
        depth = cv2.imread(str(out / "depth" / f"{v['view']}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        R, t = _tof_pose(rig, v)
        px = np.rint(project_points(centres @ R.T + t, rig.tof))
        ray = rays_from_pixels(px, rig.tof)
        n = R[:, 2]
        z_true = (n @ t) / (ray @ n)  # the board plane along each pixel-centre ray
        meas = depth[px[:, 1].astype(int), px[:, 0].astype(int)]
        assert np.all(meas > 0)
        resid_model.append(meas - model.measured_from_true(z_true))
        resid_true.append(meas - z_true)
        expected.append(model.measured_from_true(z_true) - z_true)
    resid_model, resid_true = np.concatenate(resid_model), np.concatenate(resid_true)
    expected = np.concatenate(expected)
    assert np.median(np.abs(resid_model)) < 0.35  # uint16 mm rounding only
    assert np.median(np.abs(expected)) > 1.5  # the bias is there ...
    assert abs(np.median(resid_true) - np.median(expected)) < 0.3  # ... and is the model's


def test_holes_show_the_wall_in_rgb_ir_and_depth(hole_set):
    cfg, truth, out = hole_set
    rig = true_rig(cfg)
    board = cfg.board_obj
    obj = board.object_points()
    # points on the plate between holes: half a pitch to the right of every hole centre
    solid = obj + np.array([board.pitch_mm / 2, 0, 0])
    z_wall = wall_distance_mm(cfg)
    for v in truth["views"]:
        R_rgb, t_rgb = np.array(v["R_rgb_board"]), np.array(v["t_rgb_board_mm"])
        grey = cv2.imread(str(out / "rgb" / f"{v['view']}.png"), cv2.IMREAD_GRAYSCALE).astype(float)
        hole_px = np.rint(np.array(v["rgb_points_px"])).astype(int)
        plate_px = np.rint(project_points(solid @ R_rgb.T + t_rgb, rig.rgb)).astype(int)
        g_hole, g_plate = grey[hole_px[:, 1], hole_px[:, 0]], grey[plate_px[:, 1], plate_px[:, 0]]
        assert np.all(g_hole < g_plate.min() - 40), (g_hole.max(), g_plate.min())
        ir = cv2.imread(str(out / "ir" / f"{v['view']}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        depth = read_depth(out / "depth" / f"{v['view']}.png")
        R, t = _tof_pose(rig, v)
        hole_tof = np.rint(np.array(v["tof_points_px"])).astype(int)
        plate_tof = np.rint(project_points(solid @ R.T + t, rig.tof)).astype(int)
        a_hole, a_plate = ir[hole_tof[:, 1], hole_tof[:, 0]], ir[plate_tof[:, 1], plate_tof[:, 0]]
        assert np.median(a_hole) < 0.25 * np.median(a_plate)
        d_hole = depth[hole_tof[:, 1], hole_tof[:, 0]]
        d_plate = depth[plate_tof[:, 1], plate_tof[:, 0]]
        assert np.mean(np.isfinite(d_hole)) > 0.9 and np.all(np.isfinite(d_plate))
        # through every valid hole: the wall (>= 1.5 m behind the board), not the plate
        assert np.nanmin(d_hole) > np.max(d_plate) + 1000
        assert np.nanmedian(d_hole) == pytest.approx(z_wall, rel=0.05)


def test_refuses_non_empty_out_and_force_replaces(tmp_path):
    cfg = SynthConfig(n_views=2, rgb_size=(320, 240), tof_size=(160, 120), seed=1)
    synthesize(cfg, tmp_path)
    with pytest.raises(InputError, match="not empty"):
        synthesize(cfg, tmp_path)
    truth = synthesize(dataclasses.replace(cfg, n_views=1), tmp_path, force=True)
    assert len(truth["views"]) == 1
    assert sorted(p.name for p in (tmp_path / "rgb").iterdir()) == ["0000.png"]


def test_force_never_replaces_a_real_capture_set(tmp_path, run_cli):
    """--force replaces an earlier synthetic set only: real captures (no truth.json) are kept."""
    real = tmp_path / "real"
    (real / "ir").mkdir(parents=True)
    (real / "ir" / "0001.png").write_bytes(b"a real frame")
    cfg = SynthConfig(n_views=1, rgb_size=(320, 240), tof_size=(160, 120), seed=1)
    with pytest.raises(InputError, match="not a tofcal synth set"):
        synthesize(cfg, real, force=True)
    code, _, err = run_cli("synth", real, "--views", "1", "--force")
    assert code == 1 and "not a tofcal synth set" in err and "Traceback" not in err
    assert (real / "ir" / "0001.png").read_bytes() == b"a real frame"
    assert sorted(p.name for p in real.rglob("*")) == ["0001.png", "ir"]


def test_cli_synth(run_cli, tmp_path):
    out = tmp_path / "set"
    code, stdout, stderr = run_cli("synth", out, "--views", "1", "--rgb-size", "320x240",
                                   "--tof-size", "160x120", "--seed", "2", "--no-noise")
    assert code == 0, stderr
    assert "1 views rendered" in stdout and f"Wrote {out / 'truth.json'}" in stderr
    assert read_results(out / "truth.json")["synth"]["noise"] is False
    code, _, stderr = run_cli("synth", out, "--views", "1")
    assert code == 1 and "not empty" in stderr and len(stderr.strip().splitlines()) == 1


def test_cli_bad_board_and_bad_size(run_cli, tmp_path):
    code, _, stderr = run_cli("synth", tmp_path / "x", "--board", "checkerboard:9x")
    assert code == 1 and len(stderr.strip().splitlines()) == 1
    assert "bad board spec" in stderr and "checkerboard:COLSxROWS" in stderr
    code, _, stderr = run_cli("synth", tmp_path / "x", "--tof-size", "320")
    assert code == 2 and "--tof-size" in stderr
    assert not (tmp_path / "x").exists()


def test_radial_depth_kind(tmp_path):
    cfg = SynthConfig(n_views=1, rgb_size=(320, 240), tof_size=(160, 120), noise=False, depth_kind="radial")
    truth = synthesize(cfg, tmp_path)
    assert truth["depth_kind"] == "radial" and load_capture_set(tmp_path).config.depth_kind == "radial"
    rig = true_rig(cfg)
    centres, _ = _square_centres(cfg.board_obj)
    R, t = _tof_pose(rig, truth["views"][0])
    px = np.rint(project_points(centres @ R.T + t, rig.tof))
    ray = rays_from_pixels(px, rig.tof)
    z = (R[:, 2] @ t) / (ray @ R[:, 2])
    radial = z * np.linalg.norm(ray, axis=1)
    meas = read_depth(tmp_path / "depth" / "0000.png")[px[:, 1].astype(int), px[:, 0].astype(int)]
    assert np.median(np.abs(meas - rig.depth_model.measured_from_true(radial))) < 0.35
    assert np.median(meas - rig.depth_model.measured_from_true(z)) > 5  # not z-depth


def test_mixed_pixels_at_depth_edges(clean_set):
    """Pixels straddling the plate edge report depths between the board and the wall."""
    cfg, truth, out = clean_set
    rig = true_rig(cfg)
    model = rig.depth_model
    corners = cfg.board_obj.outline_mm()
    wall = model.measured_from_true(wall_distance_mm(cfg))
    for v in truth["views"]:
        depth = read_depth(out / "depth" / f"{v['view']}.png")
        R, t = _tof_pose(rig, v)
        board_far = model.measured_from_true((corners @ R.T + t)[:, 2].max())
        mixed = (depth > board_far + 30) & (depth < wall - 300)
        assert 5 <= np.count_nonzero(mixed) < 0.05 * depth.size
