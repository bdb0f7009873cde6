"""Checkerboard detection: canonical order, accuracy and bias on rendered images, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.detect.checkerboard import (canonical_order, corner_bias, detect_checkerboard,
                                        original_from_resampled)
from tofcal.geometry import project_points

BOARD = Board.parse("checkerboard:9x6:40")


# --- a small exact renderer (supersampled checkerboard through a homography) --------------

def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def look_pose(board: Board, *, distance_mm: float, tilt_deg=(0.0, 0.0), roll_deg: float = 0.0,
              offset_mm=(0.0, 0.0)):
    """(R_cam_board, t_cam_board_mm): board centre at (offset, distance), tilted and rolled."""
    R = _rot("z", roll_deg) @ _rot("x", tilt_deg[0]) @ _rot("y", tilt_deg[1])
    c = np.array([*board.centre_mm, 0.0])
    t = np.array([offset_mm[0], offset_mm[1], distance_mm]) - R @ c
    return R, t


def render(board: Board, cam: CameraModel, R: np.ndarray, t: np.ndarray, *, ss: int = 4,
           blur_px: float = 0.6, noise: float = 0.0, rng=None, dark: float = 0.1,
           bright: float = 0.9, margin: float = 0.3):
    """(float32 image in [0, 1], true corner px). Pinhole camera (no distortion), box-filtered
    ss x ss sub-samples per pixel, Gaussian blur, additive noise."""
    import cv2

    w, h = cam.image_size
    H = cam.K @ np.column_stack([R[:, 0], R[:, 1], t])
    Hi = np.linalg.inv(H)
    img = np.zeros((h, w), np.float32)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    for y0 in range(0, h, 256):
        y1 = min(h, y0 + 256)
        u = np.arange(w, dtype=float)[None, :]
        v = np.arange(y0, y1, dtype=float)[:, None]
        acc = np.zeros((y1 - y0, w), np.float32)
        for oy in offs:
            for ox in offs:
                X = Hi[0, 0] * (u + ox) + Hi[0, 1] * (v + oy) + Hi[0, 2]
                Y = Hi[1, 0] * (u + ox) + Hi[1, 1] * (v + oy) + Hi[1, 2]
                Z = Hi[2, 0] * (u + ox) + Hi[2, 1] * (v + oy) + Hi[2, 2]
                bx, by = X / Z, Y / Z
                val = np.where(board.is_black(bx, by), dark, bright).astype(np.float32)
                val[~board.on_plate(bx, by)] = margin
                acc += val
        img[y0:y1] = acc / (ss * ss)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise > 0:
        img = img + (rng or np.random.default_rng(0)).normal(0, noise, img.shape).astype(np.float32)
    true = project_points(board.object_points() @ R.T + t, cam)
    return img, true


def to8(img):
    return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)


def to_ir16(img, counts=3000.0):
    return np.clip(np.rint(img * counts), 0, 65535).astype(np.uint16)


RGB_CAM = CameraModel((640, 480), 520.0, 520.0, 319.7, 240.2)
IR_CAM = CameraModel((320, 240), 262.0, 262.0, 160.3, 119.6)
# the ToF camera sits 25 mm to the side, rotated 2 deg about y (R_tof_rgb)
R_TOF_RGB = _rot("y", 2.0) @ _rot("z", 1.0)
T_TOF_RGB = np.array([-25.0, 3.0, 1.0])


def rgb_ir_pair(roll_deg: float, *, tilt=(10.0, -15.0), distance=800.0, noise=0.0, rng=None):
    R, t = look_pose(BOARD, distance_mm=distance, tilt_deg=tilt, roll_deg=roll_deg, offset_mm=(10.0, -5.0))
    rgb, true_rgb = render(BOARD, RGB_CAM, R, t, noise=noise, rng=rng)
    R_ir, t_ir = R_TOF_RGB @ R, R_TOF_RGB @ t + T_TOF_RGB
    ir, true_ir = render(BOARD, IR_CAM, R_ir, t_ir, ss=8, blur_px=0.5, noise=noise, rng=rng)
    return (to8(rgb), true_rgb), (to_ir16(ir), true_ir)


# --- canonical order ------------------------------------------------------------------------

@pytest.mark.parametrize("roll", [-30.0, -15.0, 0.0, 15.0, 30.0])
def test_same_physical_corner_same_id_in_rgb_and_ir(roll):
    (rgb, true_rgb), (ir, true_ir) = rgb_ir_pair(roll)
    d_rgb = detect_checkerboard(rgb, BOARD, camera="rgb", view="v")
    d_ir = detect_checkerboard(ir, BOARD, camera="ir", view="v")
    assert d_rgb.found and d_ir.found, (d_rgb.error, d_ir.error)
    for d, true in ((d_rgb, true_rgb), (d_ir, true_ir)):
        assert np.array_equal(d.ids, np.arange(BOARD.n_points))
        err = np.linalg.norm(d.points_px - true[d.ids], axis=1)
        assert err.max() < 0.2  # a reversed or shifted grid would be off by squares


def _grid(cols, rows, roll_deg, *, sq=20.0):
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    p = np.column_stack([c.ravel(), r.ravel()]) * sq
    a = np.radians(roll_deg)
    Rz = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return p @ Rz.T + 300.0


@pytest.mark.parametrize("roll", [-80.0, -30.0, 0.0, 30.0, 80.0])
def test_canonical_order_undoes_every_detector_ordering(roll):
    cols, rows = 9, 6
    truth = _grid(cols, rows, roll)
    G = truth.reshape(rows, cols, 2)
    for variant in (G, G[::-1, ::-1], G[::-1, :], G[:, ::-1]):
        out, _ = canonical_order(variant.reshape(-1, 2), cols, rows)
        np.testing.assert_allclose(out, truth)


@pytest.mark.parametrize("roll", [-40.0, 0.0, 40.0])
def test_canonical_order_square_grid_all_eight(roll):
    n = 7
    truth = _grid(n, n, roll)
    G = truth.reshape(n, n, 2)
    T = G.transpose(1, 0, 2)
    for variant in (G, G[::-1, ::-1], G[::-1], G[:, ::-1], T, T[::-1, ::-1], T[::-1], T[:, ::-1]):
        out, _ = canonical_order(variant.reshape(-1, 2), n, n)
        np.testing.assert_allclose(out, truth)


def test_resampled_coordinates_map_back_exactly():
    p = np.array([[0.0, 0.0], [10.25, 3.5], [-0.5, -0.5]])
    for f in (3.0, 0.3125, 2.0):
        up = (p + 0.5) * f - 0.5
        np.testing.assert_allclose(original_from_resampled(up, f, f), p, atol=1e-12)


# --- the saddle fit's arithmetic (issue 16: speed) ------------------------------------------

def test_fast_erf_and_the_saddle_jacobian():
    """The erf from exp(-z^2) (A&S 7.1.26) is within its published 1.5e-7 of scipy's and odd;
    the saddle model's Jacobian agrees with central differences in float64."""
    from scipy.special import erf

    from tofcal.detect import checkerboard as cb

    z = np.linspace(-8.0, 8.0, 40001)
    e = cb._erf_q(z, np.exp(-z * z))
    assert np.max(np.abs(e - erf(z))) <= 1.5e-7
    np.testing.assert_array_equal(e, -cb._erf_q(-z, np.exp(-z * z)))
    rng = np.random.default_rng(2)
    X, Y = rng.uniform(-8, 8, (3, 200)), rng.uniform(-8, 8, (3, 200))
    P = np.zeros((3, 11))
    P[:, 0:2] = rng.uniform(-0.5, 0.5, (3, 2))
    P[:, 2], P[:, 3], P[:, 4] = rng.uniform(0, 3, 3), rng.uniform(3, 6, 3), np.log(rng.uniform(0.6, 2, 3))
    P[:, 5:] = rng.uniform(-1, 1, (3, 6)) * [100, 2, 2, 60, 1, 1]
    _, J = cb._saddle_model(P, X, Y, X - 0.3, Y + 0.2, True)
    for i in range(11):
        h = 1e-6 * max(1.0, abs(P[0, i]))
        Pp, Pm = P.copy(), P.copy()
        Pp[:, i] += h
        Pm[:, i] -= h
        fd = (cb._saddle_model(Pp, X, Y, X - 0.3, Y + 0.2, False)[0]
              - cb._saddle_model(Pm, X, Y, X - 0.3, Y + 0.2, False)[0]) / (2 * h)
        # the approximate erf's derivative differs from the exact Gaussian by <= ~1e-6 of
        # the amplitude; central differences in float64 add ~1e-8 relative
        np.testing.assert_allclose(J[:, i], fd, rtol=0, atol=2e-5 * (1 + np.abs(fd).max()))


def test_float32_saddle_fit_matches_float64():
    """The fit in float32 (each window's own frame) gives the float64 corners to 1e-4 px (the
    LM's last step limit; float32 resolves ~1e-6 px at window offsets <= 15 px), far below the
    0.01-0.05 px the detector reaches (noise-free IR view, every corner)."""
    from tofcal.detect import checkerboard as cb

    img, _ = _views(IR_CAM, 1, 5, ss=8, blur=0.5, noise=0.0)[0]
    ir = to_ir16(img)
    d32 = detect_checkerboard(ir, BOARD, camera="ir")
    saved = cb.FIT_DTYPE
    try:
        cb.FIT_DTYPE = np.float64
        d64 = detect_checkerboard(ir, BOARD, camera="ir")
    finally:
        cb.FIT_DTYPE = saved
    assert d32.found and d64.found
    assert np.max(np.linalg.norm(d32.points_px - d64.points_px, axis=1)) < 1e-4


def test_contrast_figure_is_the_per_window_percentiles():
    """_contrast_at (all windows at once) equals np.percentile window by window."""
    from tofcal.detect.checkerboard import _contrast_at

    rng = np.random.default_rng(4)
    for k in range(20):
        h, w = rng.integers(20, 120, 2)
        g = rng.integers(0, 65535 if k % 2 else 255, (h, w)).astype(np.uint16 if k % 2 else np.uint8)
        c = np.column_stack([rng.uniform(-0.5, w - 0.5, 30), rng.uniform(-0.5, h - 0.5, 30)])
        rad = rng.uniform(0.5, 12, 30)
        ref = []
        for (x, y), r in zip(c, rad):
            r = max(2, int(r))
            x0, y0 = int(round(x)), int(round(y))
            patch = g[max(0, y0 - r): y0 + r + 1, max(0, x0 - r): x0 + r + 1].astype(float)
            p5, p95 = np.percentile(patch, [5, 95])
            ref.append((p95 - p5) / (p95 + p5) if p95 + p5 > 0 else 0.0)
        assert _contrast_at(g, c, rad) == pytest.approx(float(np.median(ref)), rel=1e-12, abs=1e-15)


# --- accuracy and bias on rendered images --------------------------------------------------

def _views(cam, n, seed, *, ss, blur, noise):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R, t = look_pose(BOARD, distance_mm=rng.uniform(650, 1050), tilt_deg=rng.uniform(-30, 30, 2),
                         roll_deg=rng.uniform(-30, 30), offset_mm=rng.uniform(-60, 60, 2))
        out.append(render(BOARD, cam, R, t, ss=ss, blur_px=blur, noise=noise, rng=rng))
    return out


def test_ir_320x240_accuracy_and_bias_beat_sb():
    views = _views(IR_CAM, 4, 3, ss=8, blur=0.5, noise=0.0)
    errs, errs_sb, bias = [], [], []
    for img, true in views:
        ir = to_ir16(img)
        d = detect_checkerboard(ir, BOARD, camera="ir")
        d_sb = detect_checkerboard(ir, BOARD, camera="ir", refine="none")
        assert d.found and d_sb.found
        errs.append(np.linalg.norm(d.points_px - true, axis=1))
        errs_sb.append(np.linalg.norm(d_sb.points_px - true, axis=1))
        bias.append(corner_bias(d.points_px, true))
    med = np.median(np.concatenate(errs))
    assert med <= 0.05
    assert med < np.median(np.concatenate(errs_sb))
    # the systematic part: common shift and pull toward the centre, per view
    assert max(b["shift_px"] for b in bias) < 0.005
    assert max(b["scale_px"] for b in bias) < 0.005


def test_rgb_640x480_accuracy_with_noise():
    views = _views(RGB_CAM, 3, 4, ss=4, blur=0.6, noise=0.01)
    errs = []
    for img, true in views:
        d = detect_checkerboard(to8(img), BOARD, camera="rgb")
        assert d.found, d.error
        assert d.quality["refine_failed"] == 0
        assert 0 < d.quality["sharpness_px"] < 5 and 0.5 < d.quality["contrast"] <= 1
        errs.append(np.linalg.norm(d.points_px - true, axis=1))
    assert np.median(np.concatenate(errs)) <= 0.03


def test_fast_large_path_is_accurate():
    """A 3 MP image is searched on a downscaled copy and refined at full resolution; its
    corners must be at least as accurate as findChessboardCornersSB + ACCURACY at full size."""
    import cv2

    cam = CameraModel((2000, 1500), 1600.0, 1600.0, 999.6, 750.3)
    R, t = look_pose(BOARD, distance_mm=900, tilt_deg=(20, -15), roll_deg=10, offset_mm=(30, -20))
    img, true = render(BOARD, cam, R, t, ss=2, blur_px=1.2, noise=0.01)
    im8 = to8(img)
    d = detect_checkerboard(cv2.cvtColor(im8, cv2.COLOR_GRAY2BGR), BOARD, camera="rgb")
    assert d.found and "@0.64x" in d.method, d.method
    err = np.linalg.norm(d.points_px - true, axis=1)
    ok, c = cv2.findChessboardCornersSB(
        im8, BOARD.pattern_size,
        flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert ok
    c, _ = canonical_order(c.reshape(-1, 2), BOARD.cols, BOARD.rows)
    err_sb = np.linalg.norm(c - true, axis=1)
    assert np.median(err) <= 0.03
    assert np.median(err) <= np.median(err_sb)


def test_corner_bias_recovers_shift_and_scale():
    rng = np.random.default_rng(0)
    true = _grid(9, 6, 12.0)
    c = true.mean(0)
    det = true + np.array([0.02, -0.01]) + (-3e-4) * (true - c) + rng.normal(0, 1e-4, true.shape)
    b = corner_bias(det, true)
    assert b["shift_x_px"] == pytest.approx(0.02, abs=1e-4)
    assert b["shift_y_px"] == pytest.approx(-0.01, abs=1e-4)
    assert b["scale"] == pytest.approx(-3e-4, abs=2e-6)
    assert b["scale_px"] == pytest.approx(3e-4 * b["half_extent_px"], rel=0.02)
    assert b["residual_rms_px"] < 3e-4


# --- bad input and hints --------------------------------------------------------------------

def test_spec_counting_squares_gets_a_hint():
    (rgb, _), _ = rgb_ir_pair(5.0)
    d = detect_checkerboard(rgb, Board.parse("checkerboard:10x7:40"), camera="rgb",
                            image_path="rgb/0001.png")
    assert not d.found
    assert d.error.startswith("rgb/0001.png: ")
    assert "found a 9x6 board" in d.error and "inner corners, not squares" in d.error
    assert "\n" not in d.error


def test_a_grid_laid_across_the_squares_is_not_the_board():
    """cell_alternation: 1 on the true corners; a lattice of the same size shifted by half a
    square (cells centred on corners and edges) does not alternate."""
    from tofcal.detect.checkerboard import cell_alternation

    (rgb, true_rgb), _ = rgb_ir_pair(5.0)
    assert cell_alternation(rgb, true_rgb, BOARD.cols, BOARD.rows) == 1.0
    G = true_rgb.reshape(BOARD.rows, BOARD.cols, 2)
    half = 0.5 * (G[:, 1:] - G[:, :-1]).mean(axis=(0, 1))
    assert cell_alternation(rgb, true_rgb + half, BOARD.cols, BOARD.rows) < 0.9


@pytest.mark.realdata
def test_wrong_specs_on_a_real_ir_set_get_the_board_count():
    """poveryang-tof100 (a 5x4 board): searched as 6x5 (squares) or 4x3 nothing is found,
    and the hint names 5x4 (it named 4x3, a sub-grid, and 4x3 'found' 5 grids across the
    squares)."""
    from conftest import real_set
    from tofcal.capture import load_capture_set, read_image

    views = load_capture_set(real_set("poveryang-tof100")).views[:5]
    for spec in ("checkerboard:6x5:40", "checkerboard:4x3:40"):
        for v in views:
            d = detect_checkerboard(read_image(v.ir), Board.parse(spec), camera="ir", view=v.stem)
            assert not d.found and "try checkerboard:5x4:40" in d.error, (spec, v.stem, d.error)


def test_refine_none_searches_large_rgb_at_full_size():
    """Without the saddle refinement the corners are SB+ACCURACY's, so no 0.5x first attempt."""
    cam = CameraModel((1280, 960), 1040.0, 1040.0, 639.5, 479.5)
    R, t = look_pose(BOARD, distance_mm=900.0, tilt_deg=(10.0, -10.0))
    img, true = render(BOARD, cam, R, t, ss=2, blur_px=0.8)
    d = detect_checkerboard(to8(img), BOARD, camera="rgb", refine="none")
    assert d.found and "@0.5x" not in d.method, d.method
    assert "@0.5x" in detect_checkerboard(to8(img), BOARD, camera="rgb").method


def test_sharpness_is_measured_at_full_resolution():
    """A board found on the 0.5x copy: its edge width is OpenCV's on the full image (it was
    measured on the copy, 3.9 px against 2.6 px here)."""
    import cv2

    cam = CameraModel((1280, 960), 1040.0, 1040.0, 639.5, 479.5)
    R, t = look_pose(BOARD, distance_mm=900.0, tilt_deg=(10.0, -10.0))
    img, _ = render(BOARD, cam, R, t, ss=2, blur_px=0.8)
    g = to8(img)
    d = detect_checkerboard(g, BOARD, camera="rgb")
    assert "@0.5x" in d.method
    ref = cv2.estimateChessboardSharpness(g, BOARD.pattern_size,
                                          d.points_px.astype(np.float32).reshape(-1, 1, 2))[0][0]
    assert d.quality["sharpness_px"] == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("case", ["zero", "constant", "saturated", "noise", "bool", "tiny"])
def test_bad_images_are_undetected_with_one_line(case):
    rng = np.random.default_rng(1)
    img = {"zero": np.zeros((240, 320), np.uint16),
           "constant": np.full((240, 320), 700, np.uint16),
           "saturated": np.full((240, 320), 65535, np.uint16),
           "noise": rng.integers(0, 2000, (240, 320)).astype(np.uint16),
           "bool": np.zeros((240, 320), bool),
           "tiny": np.zeros((4, 4), np.uint16)}[case]
    d = detect_checkerboard(img, BOARD, camera="ir", image_path="ir/0003.png")
    assert not d.found
    assert d.error.startswith("ir/0003.png: ") and "\n" not in d.error
    if case == "zero":
        assert "all zero" in d.error
    if case == "saturated":
        assert "saturated" in d.error


# --- the synthetic rig (tofcal.synth) -------------------------------------------------------

@pytest.fixture(scope="module")
def synth_sets(tmp_path_factory):
    synth = pytest.importorskip("tofcal.synth")
    out = {}
    for noise in (True, False):
        root = tmp_path_factory.mktemp(f"synth_noise{int(noise)}")
        cfg = synth.SynthConfig(n_views=6, seed=11, rgb_size=(640, 480), tof_size=(320, 240), noise=noise)
        out[noise] = (root, synth.synthesize(cfg, root))
    return out


def _synth_errors(root, truth, camera, *, refine="saddle"):
    from tofcal.capture import read_image

    key = "rgb_points_px" if camera == "rgb" else "tof_points_px"
    board = Board.parse(truth["board"]["spec"])
    found, errs, wrong, bias = 0, [], 0, []
    for v in truth["views"]:
        img = read_image(root / camera / f"{v['view']}.png")
        d = detect_checkerboard(img, board, camera=camera, view=v["view"], refine=refine)
        if not d.found:
            continue
        found += 1
        true = np.asarray(v[key])
        e = np.linalg.norm(d.points_px - true[d.ids], axis=1)
        wrong += int(np.median(e) > 1.0)
        errs.append(e)
        bias.append(corner_bias(d.points_px, true[d.ids]))
    return found, np.concatenate(errs), wrong, bias


def test_synth_rgb_detection_rate_order_and_accuracy(synth_sets):
    root, truth = synth_sets[True]
    found, errs, wrong, _ = _synth_errors(root, truth, "rgb")
    assert found >= 0.95 * len(truth["views"])
    assert wrong == 0
    assert np.median(errs) <= 0.03


def test_synth_ir_detection_rate_order_and_accuracy(synth_sets):
    root, truth = synth_sets[True]
    found, errs, wrong, _ = _synth_errors(root, truth, "ir")
    assert found >= 0.95 * len(truth["views"])
    assert wrong == 0
    # with the synthetic sensor noise the IR error is noise-limited (docs/detection.md):
    # the saddle fit must still beat SB + ACCURACY on the same images
    _, errs_sb, _, _ = _synth_errors(root, truth, "ir", refine="none")
    assert np.median(errs) < 0.85 * np.median(errs_sb)


def test_synth_ir_noise_free_error_and_systematic_part(synth_sets):
    root, truth = synth_sets[False]
    found, errs, wrong, bias = _synth_errors(root, truth, "ir")
    assert found == len(truth["views"]) and wrong == 0
    assert np.median(errs) <= 0.05
    # systematic part (docs/detection.md): per-view common shift and pull toward the centre
    assert max(b["shift_px"] for b in bias) < 0.005
    assert max(b["scale_px"] for b in bias) < 0.005
