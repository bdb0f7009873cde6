"""Hole-board detection: IR dots, depth holes, RGB holes, bias correction, cross-check.

Own renderer (supersampled plate with round holes under a pinhole camera) plus, when
tofcal.synth exists, its capture sets. Numbers measured here are quoted in docs/holeboard.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.detect import Detection
from tofcal.detect.holes import (conic_centre_offsets, correct_centre_bias, cross_check,
                                 detect_holes_depth, detect_holes_ir, detect_holes_rgb)
from tofcal.geometry import R_from_rvec

BOARD = Board.parse("holes:8x8:70:40:800x600")
WALL_Z_MM = 2600.0


# ----------------------------------------------------------------------------------------
# a small renderer: exact projective geometry, area-integrated pixels
# ----------------------------------------------------------------------------------------
def pose(*, tilt_x=0.0, tilt_y=0.0, roll=0.0, z=1300.0, off=(0.0, 0.0), board=BOARD):
    """R_cam_board, t_cam_board_mm putting the board centre at (off, z)."""
    R = (R_from_rvec([0, 0, np.radians(roll)]) @ R_from_rvec([np.radians(tilt_x), 0, 0])
         @ R_from_rvec([0, np.radians(tilt_y), 0]))
    cb = np.array([*board.centre_mm, 0.0])
    t = np.array([off[0], off[1], z]) - R @ cb
    return R, t


def homography(K, R, t):
    """board (x, y, 1) mm -> image px."""
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def truth_px(K, R, t, board=BOARD):
    H = homography(K, R, t)
    p = np.column_stack([board.object_points()[:, :2], np.ones(board.n_points)]) @ H.T
    return p[:, :2] / p[:, 2:3]


def render(K, R, t, size, *, kind, board=BOARD, ss=6, noise=0.0, seed=0, blur=0.0, plate=205.0, wall=70.0,
           plate_bgr=None, wall_bgr=None):
    """Render IR amplitude (uint16, dark), depth (float mm, mixed pixels) or RGB (uint8 BGR,
    textured wall of mean level ``wall`` behind a plate of level ``plate``; or colours
    ``plate_bgr`` / ``wall_bgr``)."""
    import cv2

    w, h = size
    rng = np.random.default_rng(seed)
    Hinv = np.linalg.inv(homography(K, R, t))
    Kinv = np.linalg.inv(K)
    acc = 0.0
    for a in range(ss):
        for b in range(ss):
            u, v = np.meshgrid(np.arange(w) + (a + 0.5) / ss - 0.5, np.arange(h) + (b + 0.5) / ss - 0.5)
            q = np.stack([u, v, np.ones_like(u)], -1)
            X = q @ Hinv.T
            x, y = X[..., 0] / X[..., 2], X[..., 1] / X[..., 2]
            front = X[..., 2] * np.sign(np.linalg.det(Hinv)) > 0
            on = board.on_plate(x, y) & ~board.in_hole(x, y) & front
            ray = q @ Kinv.T
            # z of the board point along this ray: plane n.X = n.t with n = R[:, 2]
            n = R[:, 2]
            z_plate = (n @ t) / (ray @ n)
            if kind == "ir":
                val = np.where(on, 4.0e9 / z_plate ** 2, 4.0e9 / WALL_Z_MM ** 2 * 0.6)
            elif kind == "depth":
                val = np.where(on, z_plate, WALL_Z_MM)
            elif plate_bgr is not None:
                val = np.where(on[..., None], np.asarray(plate_bgr, float), np.asarray(wall_bgr, float))
            else:
                wx, wy = ray[..., 0] * WALL_Z_MM, ray[..., 1] * WALL_Z_MM
                tex = wall + 25 * np.sin(wx / 9.0) * np.cos(wy / 13.0)
                val = np.where(on, plate, tex)
            acc = acc + val
    img = acc / ss ** 2
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = np.asarray(img)
    if kind == "ir":
        img = img + rng.normal(0, noise * img.max(), img.shape)
        return np.clip(np.round(img), 0, 65535).astype(np.uint16)
    if kind == "depth":
        return img + rng.normal(0, noise, img.shape)
    img = np.clip(np.round(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)
    return img if img.ndim == 3 else np.dstack([img, img, img])


K_TOF = np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]])
K_RGB = np.array([[520.0, 0, 319.5], [0, 520.0, 239.5], [0, 0, 1]])
POSES = [dict(), dict(tilt_y=45.0), dict(tilt_x=35.0, roll=20.0), dict(tilt_y=-30.0, tilt_x=20.0, roll=-30.0),
         dict(tilt_x=-40.0, roll=10.0, z=1150.0), dict(roll=30.0, tilt_y=20.0, off=(60.0, -40.0))]


def _errors(det: Detection, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(det.points_px - truth[det.ids], axis=1)


def _uncorrected_errors(det: Detection, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.array(det.quality["points_px_uncorrected"]) - truth[det.ids], axis=1)


def _tilted(p: dict) -> bool:
    return max(abs(p.get("tilt_x", 0.0)), abs(p.get("tilt_y", 0.0))) >= 20.0


# ----------------------------------------------------------------------------------------
# the conic maths
# ----------------------------------------------------------------------------------------
def _fit_conic_centre(pts: np.ndarray) -> np.ndarray:
    """Centre of the conic a x^2 + b xy + c y^2 + d x + e y + f = 0 through (N, 2) points."""
    x, y = pts[:, 0], pts[:, 1]
    A = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    _, _, vt = np.linalg.svd(A)
    a, b, c, d, e, _ = vt[-1]
    return np.linalg.solve([[2 * a, b], [b, 2 * c]], [-d, -e])


def test_conic_centre_offsets_match_the_projected_ellipse():
    R, t = pose(tilt_y=45.0, tilt_x=20.0, roll=15.0, z=900.0)
    H = homography(K_RGB, R, t)
    xy = BOARD.object_points()[:, :2]
    off = conic_centre_offsets(H, xy, 20.0)
    ang = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    for k in (0, 27, 63):
        circ = np.column_stack([xy[k, 0] + 20 * np.cos(ang), xy[k, 1] + 20 * np.sin(ang), np.ones(50)]) @ H.T
        centre = _fit_conic_centre(circ[:, :2] / circ[:, 2:3])
        p = H @ [xy[k, 0], xy[k, 1], 1.0]
        np.testing.assert_allclose(centre - p[:2] / p[2], off[k], atol=1e-7)
    assert np.median(np.linalg.norm(off, axis=1)) > 0.05           # the bias is real here
    # an affine map has no bias
    A = np.array([[2.0, 0.3, 100], [-0.2, 1.5, 50], [0, 0, 1]])
    assert np.abs(conic_centre_offsets(A, xy, 20.0)).max() < 1e-9


def test_correct_centre_bias_recovers_the_projected_centres():
    R, t = pose(tilt_x=-40.0, roll=25.0, z=1000.0)
    H = homography(K_TOF, R, t)
    xy = BOARD.object_points()[:, :2]
    true = truth_px(K_TOF, R, t)
    ellipse_centres = true + conic_centre_offsets(H, xy, 20.0)
    corrected, bias, _ = correct_centre_bias(ellipse_centres, xy, 20.0)
    assert np.abs(corrected - true).max() < 1e-6
    np.testing.assert_allclose(bias, ellipse_centres - corrected)
    from tofcal.camera import CameraModel

    cam = CameraModel(image_size=(320, 240), fx=260, fy=260, cx=159.5, cy=119.5)
    corrected_k, _, _ = correct_centre_bias(ellipse_centres, xy, 20.0, intrinsics=cam)
    assert np.abs(corrected_k - true).max() < 1e-6


# ----------------------------------------------------------------------------------------
# own renderer
# ----------------------------------------------------------------------------------------
def test_ir_holes_on_rendered_views():
    rows = []
    for i, p in enumerate(POSES):
        R, t = pose(**p)
        truth = truth_px(K_TOF, R, t)
        ir = render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, blur=0.5, seed=i)
        assert ir.dtype == np.uint16 and ir.max() < 6000            # dark 16-bit amplitude
        det = detect_holes_ir(ir, BOARD, view=f"v{i}")
        assert det.found, det.error
        assert det.camera == "ir" and det.image_size == (320, 240)
        assert det.n_points == BOARD.n_points
        e, eu = _errors(det, truth), _uncorrected_errors(det, truth)
        assert e.max() < 0.1                                          # right order, every hole
        rows.append((np.median(e), np.median(eu)))
        if _tilted(p):
            assert np.median(e) < 0.6 * np.median(eu), (p, np.median(e), np.median(eu))
    med = np.array(rows)
    print("IR rendered: median error corrected", np.round(med[:, 0], 4), "uncorrected", np.round(med[:, 1], 4))
    assert np.median(med[:, 0]) <= 0.02
    assert med[:, 0].max() <= 0.05


def test_hole_zero_is_top_left_and_order_is_canonical_under_roll():
    board = Board.parse("holes:7x5:60:30:560x420")
    for roll in (-30.0, -10.0, 10.0, 30.0):
        for tilt in (0.0, 40.0):
            R, t = pose(roll=roll, tilt_y=tilt, board=board, z=1000.0)
            truth = truth_px(K_TOF, R, t, board=board)
            ir = render(K_TOF, R, t, (320, 240), kind="ir", board=board, noise=0.003, seed=3)
            det = detect_holes_ir(ir, board)
            assert det.found, (roll, tilt, det.error)
            assert _errors(det, truth).max() < 0.1, (roll, tilt)
            p0 = det.points_px[det.ids == 0][0]
            assert p0[0] < np.median(det.points_px[:, 0]) and p0[1] < np.median(det.points_px[:, 1])


@pytest.mark.parametrize("tilt_x,tilt_y,roll", [(32.0, 32.0, 0.0), (-32.0, 32.0, 25.0), (32.0, -32.0, -30.0),
                                                (40.0, 25.0, 15.0)])
def test_strongly_sheared_grids(tilt_x, tilt_y, roll):
    """Tilt about the board diagonal: the image grid is sheared, a diagonal can be the
    shortest image vector (seen on the synthetic rig); the order must still be right."""
    R, t = pose(tilt_x=tilt_x, tilt_y=tilt_y, roll=roll, z=1200.0)
    truth = truth_px(K_TOF, R, t)
    det = detect_holes_ir(render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, ss=4), BOARD)
    assert det.found, det.error
    assert det.n_points == BOARD.n_points and _errors(det, truth).max() < 0.1


def test_depth_holes_on_rendered_views():
    mixed, sampled = [], []
    for i, p in enumerate(POSES):
        R, t = pose(**p)
        truth = truth_px(K_TOF, R, t)
        for ss, acc in ((6, mixed), (1, sampled)):                   # mixed pixels / point samples
            depth = render(K_TOF, R, t, (320, 240), kind="depth", noise=2.0, ss=ss, seed=i)
            det = detect_holes_depth(depth, BOARD, view=f"v{i}")
            assert det.found, det.error
            assert det.camera == "depth" and det.n_points == BOARD.n_points
            e = _errors(det, truth)
            assert e.max() < 0.5
            acc.append(np.median(e))
    print("depth rendered: median error, mixed pixels", np.round(mixed, 4), "point-sampled", np.round(sampled, 4))
    assert max(mixed) <= 0.03
    assert max(sampled) <= 0.15


def test_depth_holes_with_invalid_wall():
    R, t = pose(tilt_y=30.0)
    depth = render(K_TOF, R, t, (320, 240), kind="depth", noise=2.0, ss=4)
    depth[depth > 2000] = np.nan                                      # no return from the wall
    det = detect_holes_depth(depth, BOARD)
    assert det.found, det.error
    assert np.median(_errors(det, truth_px(K_TOF, R, t))) < 0.15


@pytest.mark.parametrize("plate,wall", [(205.0, 70.0), (60.0, 190.0)])
def test_rgb_holes_on_rendered_views(plate, wall):
    errs = []
    for i, p in enumerate(POSES[:4]):
        R, t = pose(**p)
        truth = truth_px(K_RGB, R, t)
        img = render(K_RGB, R, t, (640, 480), kind="rgb", noise=2.0, blur=0.5, ss=4, seed=i, plate=plate, wall=wall)
        det = detect_holes_rgb(img, BOARD, view=f"v{i}")
        assert det.found, det.error
        assert det.camera == "rgb" and det.n_points == BOARD.n_points
        assert det.quality["polarity"] == ("dark" if wall < plate else "bright")
        e = _errors(det, truth)
        assert e.max() < 0.25
        errs.append(np.median(e))
    print("RGB rendered (textured wall): median error", np.round(errs, 4))
    assert max(errs) <= 0.06


def test_ir_and_depth_cross_check():
    R, t = pose(tilt_x=30.0, roll=10.0)
    ir = detect_holes_ir(render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, seed=1), BOARD, view="v")
    depth = detect_holes_depth(render(K_TOF, R, t, (320, 240), kind="depth", noise=2.0, seed=1), BOARD, view="v")
    assert cross_check(ir, depth) == []
    assert ir.quality["ir_depth_median_px"] < 0.1
    shifted = Detection.from_dict(depth.to_dict())
    shifted.points_px = shifted.points_px + [1.5, 0.0]
    flags = cross_check(ir, shifted, tol_px=1.0)
    assert len(flags) == 1 and "disagree" in flags[0] and "\n" not in flags[0]
    assert flags[0] in shifted.flags and flags[0] in ir.flags
    one_off = Detection.from_dict(depth.to_dict())
    one_off.points_px[5] += [3.0, 0.0]
    assert "differ by more than" in cross_check(Detection.from_dict(ir.to_dict()), one_off)[0]
    missing = Detection(view="v", camera="depth", found=False, image_size=(320, 240), error="x")
    assert "only in IR" in cross_check(Detection.from_dict(ir.to_dict()), missing)[0]
    other = Detection.from_dict(depth.to_dict())
    other.image_size = (640, 480)
    assert "cannot cross-check" in cross_check(Detection.from_dict(ir.to_dict()), other)[0]


def test_bad_inputs_give_one_line_errors():
    rng = np.random.default_rng(0)
    R, t = pose()
    plain = render(K_TOF, R, t, (320, 240), kind="ir", board=Board.parse("holes:2x2:70:1:800x600"), ss=1)
    saturated = np.full((240, 320), 65535, np.uint16)
    saturated[:100, :100] = 100
    cases = [
        (detect_holes_ir, np.zeros((240, 320), np.uint16), "all zero"),
        (detect_holes_ir, np.full((240, 320), 700, np.uint16), "no contrast"),
        (detect_holes_ir, np.full((240, 320), 65535, np.uint16), "no contrast"),
        (detect_holes_ir, saturated, "saturated"),
        (detect_holes_ir, rng.integers(0, 1000, (240, 320)).astype(np.uint16), "hole"),
        (detect_holes_ir, plain, "hole"),                              # a plate without (visible) holes
        (detect_holes_depth, np.full((240, 320), np.nan), "no valid"),
        (detect_holes_depth, np.zeros((240, 320)), "no valid"),
        (detect_holes_rgb, np.zeros((0, 0, 3), np.uint8), "shape"),
        (detect_holes_rgb, np.zeros((4, 240, 320, 3), np.uint8), "shape"),
        (detect_holes_ir, np.zeros((240, 320), bool), "dtype"),
        (detect_holes_ir, [[1, 2], [3, 4]], "array"),
    ]
    for fn, img, word in cases:
        det = fn(img, BOARD, view="0007")
        assert not det.found
        assert det.error.startswith("0007: ") and word in det.error, det.error
        assert "\n" not in det.error and det.n_points == 0


def test_wrong_board_spec_is_reported():
    R, t = pose(tilt_y=20.0)
    ir = render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005)
    det = detect_holes_ir(ir, Board.parse("holes:7x8:70:40:800x600"))
    assert not det.found and "board spec" in det.error
    det = detect_holes_ir(ir, Board.parse("holes:9x8:70:40:800x600"))
    assert not det.found and "9x8" in det.error
    from tofcal.errors import InputError

    with pytest.raises(InputError, match="hole board"):
        detect_holes_ir(ir, Board.parse("checkerboard:9x6:40"))


def test_detection_round_trips_through_json():
    import json

    R, t = pose(tilt_y=30.0)
    det = detect_holes_ir(render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005), BOARD, view="v")
    back = Detection.from_dict(json.loads(json.dumps(det.to_dict())))
    np.testing.assert_array_equal(back.ids, det.ids)
    np.testing.assert_allclose(back.points_px, det.points_px)


# ----------------------------------------------------------------------------------------
# tofcal.synth capture sets
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    synth = pytest.importorskip("tofcal.synth")
    out = tmp_path_factory.mktemp("holes_synth")
    cfg = synth.SynthConfig(board=BOARD.spec, n_views=5, seed=11, rgb_size=(640, 480), tof_size=(320, 240))
    truth = synth.synthesize(cfg, out)
    return out, truth


def test_synth_hole_board_all_cameras(synth_set):
    from tofcal.capture import read_depth, read_image

    out, truth = synth_set
    stats = {"ir": [], "ir_unc": [], "depth": [], "depth_amp": [], "rgb": [], "rgb_unc": []}
    found = {"ir": 0, "depth": 0, "depth_amp": 0, "rgb": 0}
    tilted = {"ir": [], "rgb": []}
    for v in truth["views"]:
        s = v["view"]
        tof, rgbp = np.array(v["tof_points_px"]), np.array(v["rgb_points_px"])
        ir_img, depth_img = read_image(out / "ir" / f"{s}.png"), read_depth(out / "depth" / f"{s}.png")
        ir = detect_holes_ir(ir_img, BOARD, view=s)
        depth = detect_holes_depth(depth_img, BOARD, view=s)
        depth_amp = detect_holes_depth(depth_img, BOARD, view=s, amplitude=ir_img)
        rgb = detect_holes_rgb(read_image(out / "rgb" / f"{s}.png"), BOARD, view=s)
        for name, det, tr in (("ir", ir, tof), ("depth", depth, tof), ("depth_amp", depth_amp, tof),
                              ("rgb", rgb, rgbp)):
            if not det.found:
                continue
            found[name] += 1
            e = _errors(det, tr)
            assert e.max() < 0.5, (s, name)                          # never a wrong order
            stats[name].append(np.median(e))
            if name in ("ir", "rgb"):
                eu = np.median(_uncorrected_errors(det, tr))
                stats[name + "_unc"].append(eu)
                if v["tilt_deg"] > 30:
                    tilted[name].append((np.median(e), eu))
                    if name == "rgb":                               # bias >> noise in RGB
                        assert np.median(e) < eu, (s, name, np.median(e), eu)
        if ir.found and depth.found:
            assert cross_check(ir, depth) == [], s
    print("synth holes: found", found, {k: np.round(x, 4).tolist() for k, x in stats.items()},
          "tilts", [round(v["tilt_deg"]) for v in truth["views"]])
    n = len(truth["views"])
    for name in found:
        assert found[name] >= 0.95 * n, (name, found)
    assert np.median(stats["ir"]) <= 0.1 and max(stats["ir"]) <= 0.1
    for name in tilted:                                              # the correction helps when tilted
        assert len(tilted[name]) >= 2
        corr, unc = np.mean(tilted[name], axis=0)
        assert corr < unc, (name, tilted[name])
    assert max(stats["depth"]) <= 0.05
    assert np.median(stats["depth_amp"]) <= np.median(stats["depth"])   # mixed pixels linearized
    assert max(stats["rgb"]) <= 0.05


def test_hot_and_dead_pixels_inside_holes_do_not_move_centres():
    R, t = pose(tilt_y=30.0)
    truth = truth_px(K_TOF, R, t)
    ir = render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, seed=5)
    clean = detect_holes_ir(ir, BOARD)
    bad = ir.copy()
    for k, (u, v) in enumerate(np.round(truth[::5]).astype(int)):
        bad[v + 1, u - 1] = 40000 if k % 2 else 0                  # hot / dead pixel in a hole
        bad[v + 6, u + 6] = 0 if k % 2 else 40000                  # and on the plate next to it
    det = detect_holes_ir(bad, BOARD)
    assert det.found, det.error
    e = _errors(det, truth)
    assert e.max() < 0.05 and np.median(e) <= np.median(_errors(clean, truth)) + 0.002
    depth = render(K_TOF, R, t, (320, 240), kind="depth", noise=2.0, seed=5)
    holes = np.round(truth[::3]).astype(int)
    depth[holes[:, 1] + 1, holes[:, 0]] = np.nan                   # dropouts inside holes: far anyway
    depth[holes[:, 1] + 5, holes[:, 0] + 5] = np.nan                # dropouts on the plate
    det = detect_holes_depth(depth, BOARD)
    assert det.found and _errors(det, truth).max() < 0.05


def test_depth_amplitude_must_match():
    R, t = pose(tilt_y=20.0)
    depth = render(K_TOF, R, t, (320, 240), kind="depth", noise=2.0, ss=2)
    det = detect_holes_depth(depth, BOARD, view="3", amplitude=np.ones((120, 160)))
    assert not det.found and det.error == "3: amplitude image is 160x120 but depth is 320x240"
    ir = render(K_TOF, R, t, (320, 240), kind="ir", ss=2)
    ir[::37, ::41] = 60000                                            # hot pixels in the amplitude
    det = detect_holes_depth(depth, BOARD, amplitude=ir)
    assert det.found and det.method.endswith("+amplitude") and det.quality["polarity"] == "far"
    assert np.median(_errors(det, truth_px(K_TOF, R, t))) < 0.1


def test_rgb_wall_of_another_colour_but_the_same_brightness():
    plate, wall = (60.0, 160.0, 120.0), (200.0, 112.4, 160.0)          # equal luminance (BT.601)
    assert abs(np.dot(plate, [0.114, 0.587, 0.299]) - np.dot(wall, [0.114, 0.587, 0.299])) < 0.1
    R, t = pose(tilt_y=35.0, roll=-15.0)
    img = render(K_RGB, R, t, (640, 480), kind="rgb", noise=2.0, blur=0.5, ss=3, plate_bgr=plate, wall_bgr=wall)
    det = detect_holes_rgb(img, BOARD)
    assert det.found, det.error
    assert det.quality["channel"] in ("red-green", "blue-yellow")
    assert np.median(_errors(det, truth_px(K_RGB, R, t))) < 0.05


def test_occluded_holes_and_board_out_of_view():
    R, t = pose(tilt_y=25.0)
    truth = truth_px(K_TOF, R, t)
    ir = render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, ss=4)
    covered = ir.copy()
    for k in (18, 27, 45):                                           # three inner holes covered
        u, v = np.round(truth[k]).astype(int)
        covered[v - 6:v + 7, u - 6:u + 7] = np.median(ir[v - 12:v + 13, u + 9:u + 14])
    det = detect_holes_ir(covered, BOARD)
    assert det.found, det.error
    assert det.quality["n_missing"] == 3 and not {18, 27, 45} & set(det.ids.tolist())
    assert _errors(det, truth).max() < 0.1
    # a whole row out of the image: the part in view, labelled right (the grid's top end,
    # plate edge and wall beyond it, is in view), never a guessed grid (the ambiguous case:
    # tests/test_holes_ir.py)
    R, t = pose(tilt_y=25.0, off=(0.0, 450.0))
    truth = truth_px(K_TOF, R, t)
    assert (truth[:, 1] > 239.5).sum() >= 8
    det = detect_holes_ir(render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, ss=4), BOARD, view="9")
    assert det.found, det.error
    assert det.n_points < BOARD.n_points and np.all(truth[det.ids, 1] < 239.5)
    assert _errors(det, truth).max() < 0.1


def test_refine_moments_and_edge_agree():
    R, t = pose(tilt_x=30.0, roll=-20.0)
    truth = truth_px(K_TOF, R, t)
    ir = render(K_TOF, R, t, (320, 240), kind="ir", noise=0.005, blur=0.5, ss=4, seed=9)
    edge = detect_holes_ir(ir, BOARD)
    moments = detect_holes_ir(ir, BOARD, refine="moments")
    assert edge.method == "holes-ir-edge+conic" and moments.method == "holes-ir-moments+conic"
    assert edge.quality["edge_fit_fallbacks"] == 0
    np.testing.assert_array_equal(edge.ids, moments.ids)
    assert np.abs(edge.points_px - moments.points_px).max() < 0.1
    assert np.median(_errors(edge, truth)) < 0.02 and np.median(_errors(moments, truth)) < 0.02
    from tofcal.errors import InputError

    with pytest.raises(InputError, match="refine"):
        detect_holes_ir(ir, BOARD, refine="fancy")


def test_disagreeing_ir_and_depth_are_shown_by_detect_and_capture_check(synth_set, tmp_path, run_cli):
    """A depth map shifted 2 px against its IR frame: `detect` warns on stderr and lists the
    flag in --json, capture-check gives the view an ir!=depth issue."""
    import shutil

    import cv2

    from tofcal.check import run_check

    out, _ = synth_set
    s = tmp_path / "shifted"
    shutil.copytree(out, s)
    (s / "truth.json").unlink()
    p = s / "depth" / "0002.png"
    cv2.imwrite(str(p), np.roll(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), 2, axis=1))
    code, stdout, err = run_cli("detect", s, "--board", BOARD.spec, "-o", tmp_path / "d.json", "--json")
    assert code == 0, err
    assert "view 0002: IR dots and depth holes disagree" in err
    rows = {r["view"]: r for r in json.loads(stdout)["views"]}
    assert any("disagree" in f for f in rows["0002"]["ir"]["flags"])
    assert not any("disagree" in f for f in rows["0001"]["ir"]["flags"])
    rep = run_check(s, BOARD, jobs=1)
    by = {r.view: r for r in rep.rows}
    assert by["0002"].has("holes_disagree") and not by["0001"].has("holes_disagree")


def test_capture_check_sees_a_flat_plate_through_its_holes(synth_set):
    """The plane fit leaves out the holes and their mixed edge pixels: tofcal's own clean hole
    board is flat (74-76 % inliers and 'depth-bent' before the edge margin)."""
    from tofcal.check import run_check

    out, _ = synth_set
    rep = run_check(out, BOARD, jobs=1)
    for r in rep.rows:
        assert not r.has("depth_not_flat"), (r.view, r.figures["depth"])
        assert r.figures["depth"]["inlier_fraction"] > 0.95, (r.view, r.figures["depth"])
