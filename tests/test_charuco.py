"""Coded boards (ChArUco, AprilGrid): specs, layout, texture, printed sheet, detection in RGB
and dark low-resolution IR against OpenCV's detector alone, wrong ids, partial views and a
joint RGB-ToF calibration that recovers the truth."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from tofcal.board import Board, cv2_charuco_board, marker_border_bits, marker_layout
from tofcal.detect.charuco import detect_coded, detect_opencv_only
from tofcal.errors import InputError
from tofcal.geometry import compose, invert, project_points
from tofcal.synth import SynthConfig, render_rgb, render_tof, sample_poses, synthesize, true_rig

CHARUCO = "charuco:6x5:50:37:DICT_4X4_50"
APRILGRID = "aprilgrid:4x3:50:0.3"


# --- boards ---------------------------------------------------------------------------------

def test_charuco_spec_ids_and_frame():
    b = Board.parse("charuco:6x5:50:37:dict_4x4_50")
    assert (b.kind, b.cols, b.rows, b.squares, b.dictionary) == ("charuco", 5, 4, (6, 5), "DICT_4X4_50")
    assert b.spec == "charuco:6x5:50:37:DICT_4X4_50" and Board.parse(b.spec) == b
    assert Board.from_dict(b.to_dict()) == b
    assert b.n_points == 20 and b.n_markers == 15 and b.coded
    # ids and positions are OpenCV's, the origin moved to the first inner corner
    cv = np.asarray(cv2_charuco_board(b).getChessboardCorners(), float)
    np.testing.assert_allclose(b.object_points(), cv - [50.0, 50.0, 0.0])
    legacy = Board.parse("charuco:6x4:40:30:DICT_4X4_50:legacy")
    assert legacy.legacy and Board.parse(legacy.spec) == legacy and legacy.spec.endswith(":legacy")


@pytest.mark.parametrize("spec", ["charuco:6x5:50:37:DICT_4X4_50", "charuco:6x4:40:30:DICT_5X5_100:legacy"])
def test_charuco_texture_is_opencvs(spec):
    """is_black (what the renderer draws) against cv2's generateImage at 5 px/mm, the marker
    bits aligned with the pixel grid (4x4 markers of 30/37 mm: 6 cells; only OpenCV's
    nearest-neighbour rounding of non-integer cell sizes differs, under 1 % of the pixels)."""
    b = Board.parse(spec)
    s = 5.0
    nx, ny = b.squares
    W, H = int(nx * b.pitch_mm * s), int(ny * b.pitch_mm * s)
    img = cv2_charuco_board(b).generateImage((W, H), marginSize=0, borderBits=1)
    yy, xx = np.mgrid[0:H, 0:W]
    mine = b.is_black((xx + 0.5) / s - b.pitch_mm, (yy + 0.5) / s - b.pitch_mm)
    assert np.mean(mine != (img < 128)) < 0.01


def test_aprilgrid_spec_ids_are_kalibrs():
    b = Board.parse(APRILGRID)
    assert (b.kind, b.cols, b.rows, b.pitch_mm, b.spacing, b.dictionary) == (
        "aprilgrid", 4, 3, 50.0, 0.3, "DICT_APRILTAG_36h11")
    assert Board.parse(b.spec) == b and Board.from_dict(b.to_dict()) == b
    obj = b.object_points()
    assert obj.shape == (48, 3)
    # Kalibr: id k = r * 2 cols + c, x = (c // 2) (1 + s) T + (c % 2) T, y likewise from the
    # bottom; tofcal's y = H - y_kalibr
    H = 2 * 65.0 + 50.0
    k = 1 * 8 + 3  # r = 1, c = 3
    np.testing.assert_allclose(obj[k], [65.0 + 50.0, H - 50.0, 0.0])
    # tag 5 (column 1, row 1 from the bottom): the order cv2.aruco reports the corners of a tag
    # Kalibr prints (turned 180 deg from OpenCV's marker): BR, BL, TL, TR as printed
    # (tests/test_aprilgrid_kalibr.py decodes a Kalibr sheet)
    ids = b.tag_corner_ids(np.array([5]))[0]
    np.testing.assert_array_equal(ids, [19, 18, 26, 27])
    c = obj[ids, :2]
    assert c[0, 1] > c[2, 1] and c[0, 0] > c[1, 0]  # bottom below top (y down), right of left


@pytest.mark.parametrize("spec, what", [
    ("charuco:6x5:50:60:DICT_4X4_50", "between 0 and the square"),
    ("charuco:6x5:50:37:DICT_NOPE", "unknown ArUco dictionary"),
    ("charuco:12x12:50:37:DICT_4X4_50", "needs 72 marker ids"),
    ("charuco:2x5:50:37:DICT_4X4_50", "at least 3x3 squares"),
    ("charuco:6x5:50", "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT"),
    ("aprilgrid:4x3:50", "aprilgrid:COLSxROWS:TAG_MM:SPACING"),
    ("aprilgrid:4x3:50:0", "spacing"),
])
def test_bad_coded_specs(spec, what):
    with pytest.raises(InputError) as e:
        Board.parse(spec)
    assert what in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("spec", [CHARUCO, APRILGRID])
def test_printed_sheet_decodes(spec):
    """The sheet `tofcal pattern` prints, rasterized at 4 px/mm: OpenCV finds every marker with
    its id, where the board frame puts it (within a pixel of the sheet raster)."""
    from tofcal.pattern import layout

    b = Board.parse(spec)
    sheet = layout(b)
    s = 4.0
    im = np.full((int(sheet.height_mm * s), int(sheet.width_mm * s)), 255, np.uint8)
    for it in sheet.items:
        if it.kind == "rect" and it.fill != "none":
            x, y, w, h = it.geom
            im[int(round(y * s)):int(round((y + h) * s)), int(round(x * s)):int(round((x + w) * s))] = 0
    assert b.spec in " ".join(it.text for it in sheet.items if it.kind == "text")
    ids, corners, _ = marker_layout(b)
    params = cv2.aruco.DetectorParameters()
    params.markerBorderBits = marker_border_bits(b)  # AprilGrid: Kalibr's 2-bit tag border
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, b.dictionary)), params)
    c, found, _ = det.detectMarkers(im)
    assert sorted(np.asarray(found).ravel().tolist()) == sorted(ids.tolist())
    # one affine board -> sheet map for every marker centre (OpenCV's integer corners of an
    # AprilGrid tag are pulled by the corner squares that touch it; its centre is not)
    obs = {int(i): np.asarray(cc).reshape(4, 2).mean(axis=0) for i, cc in zip(np.asarray(found).ravel(), c)}
    src = corners.mean(axis=1)
    dst = np.stack([obs[int(i)] for i in ids])
    A = np.column_stack([src, np.ones(len(src))])
    M, *_ = np.linalg.lstsq(A, dst, rcond=None)
    # true scale: rectangles rounded to the 0.25 mm raster and detector corners within ~0.5 px
    # each, over a board of ~700 px: a scale error below 1 px / 700 px = 1.4e-3
    np.testing.assert_allclose(M[0, 0], s, rtol=2e-3)
    assert np.abs(A @ M - dst).max() < 1.5


# --- detection on renders -------------------------------------------------------------------

def _views(spec: str, tof_size, n: int, *, distance=None, margin=10.0, seed=2):
    cfg = SynthConfig(board=spec, n_views=n, seed=seed, rgb_size=(640, 480), tof_size=tof_size,
                      distance_mm=distance, border_margin_px=margin, tof_supersample=4)
    rig = true_rig(cfg)
    return cfg, rig, sample_poses(cfg, rig)


def _truth_px(obj, R, t, cam):
    return project_points(obj @ np.asarray(R).T + t, cam)


def _score(dets_truth):
    """(found rate, median corner error px over every found point) of [(ids, px, found, true px)]."""
    found = [f for _, _, f, _ in dets_truth]
    errs = [np.linalg.norm(px - tr[ids], axis=1) for ids, px, f, tr in dets_truth if f and len(ids)]
    return float(np.mean(found)), float(np.median(np.concatenate(errs))) if errs else np.inf


# Tolerances. Corner localization noise (Cramer-Rao style): sigma_pos ~ sigma_I / (|grad I| sqrt(n)),
# |grad I| ~ contrast / (sqrt(2 pi) s) for an edge blurred by s px, n ~ the pixels on the edges in
# the window. RGB (640x480): sigma_I ~ sqrt(0.06 * 200 + 0.8^2) = 3.5 DN, contrast ~ 200 DN,
# s ~ 0.7 px (0.6 px blur + box filter), n ~ 24: sigma_pos ~ 0.006 px per axis, a median error of
# ~0.007 px; we allow 0.05 px (7x: the saddle model ignores vignetting and the blur's shape).
# IR (ToF): sigma_I ~ sqrt(A + 9) ~ 20 counts at A ~ 400, contrast ~ 0.5 A = 200 counts, s ~ 0.7 px,
# n ~ 10 (small windows at 320x240): sigma_pos ~ 0.06 px, median ~0.07 px; at 160x120 n ~ 5 and the
# markers' cells are ~1.5 px, windows clipped by them: sigma_pos ~ 0.09 px. Allowed: 4x, 0.3 px at
# 320x240 and 0.4 px at 160x120 (the systematic error of fitting a saddle in a 2-4 px window
# dominates there, measured 0.03-0.3 px per view).
RGB_MEDIAN_PX = 0.05
IR_MEDIAN_PX = {(320, 240): 0.3, (160, 120): 0.4}


@pytest.mark.parametrize("spec", [CHARUCO, APRILGRID])
def test_rgb_detection_beats_opencv(spec):
    cfg, rig, poses = _views(spec, (320, 240), 3)
    b = cfg.board_obj
    obj = b.object_points()
    ours, theirs = [], []
    for i, p in enumerate(poses):
        img = render_rgb(p, rig, cfg, np.random.default_rng([2, 100, i]))
        tr = _truth_px(obj, p.R_rgb_board, p.t_rgb_board_mm, rig.rgb)
        d = detect_coded(img, b, camera="rgb")
        ours.append((d.ids, d.points_px, d.found, tr))
        ids, px = detect_opencv_only(img, b)
        theirs.append((ids, px, len(ids) >= 6, tr))
        assert set(d.ids) >= set(ids)  # every corner OpenCV finds, tofcal finds too
    rate, med = _score(ours)
    rate_cv, med_cv = _score(theirs)
    assert rate == 1.0 and rate >= rate_cv
    assert med <= RGB_MEDIAN_PX and med <= med_cv


@functools.lru_cache(maxsize=4)
def _ir_against_opencv(spec, size, distance, margin):
    """(tofcal's found rate, OpenCV's, tofcal's median error, (tofcal, OpenCV) errors on the
    corners both find) on 6 dark IR renders (cached: two rows of one board share them)."""
    cfg, rig, poses = _views(spec, size, 6, distance=distance, margin=margin)
    b = cfg.board_obj
    obj = b.object_points()
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    ours, theirs, both = [], [], []
    for i, p in enumerate(poses):
        ir, _ = render_tof(p, rig, cfg, np.random.default_rng([2, 200, i]))
        assert ir.dtype == np.uint16 and ir.max() < 4096  # dark: a few percent of the 16-bit range
        R, t = compose(R_tof_rgb, t_tof_rgb, p.R_rgb_board, p.t_rgb_board_mm)
        tr = _truth_px(obj, R, t, rig.tof)
        d = detect_coded(ir, b, camera="ir")
        ids, px = detect_opencv_only(ir, b)
        ours.append((d.ids, d.points_px, d.found, tr))
        theirs.append((ids, px, len(ids) >= 6, tr))
        common = np.intersect1d(d.ids, ids)
        if d.found and len(common):
            e_us = np.linalg.norm(d.points_px[np.searchsorted(d.ids, common)] - tr[common], axis=1)
            order = {k: j for j, k in enumerate(ids)}
            e_cv = np.linalg.norm(px[[order[k] for k in common]] - tr[common], axis=1)
            both.append((e_us, e_cv))
    rate, med = _score(ours)
    rate_cv, _ = _score(theirs)
    return rate, rate_cv, med, both


@pytest.mark.parametrize("spec, size, distance, margin, min_rate", [
    ("charuco:5x4:60:45:DICT_4X4_50", (320, 240), None, 10.0, 0.5),
    ("charuco:5x4:60:45:DICT_4X4_50", (160, 120), (380.0, 560.0), 3.0, 0.5),
    # Kalibr's print (2-bit tag border, 10 cells across a tag: 2-3 px per cell here) is found in
    # 2 of these 6 views (OpenCV alone: 0); searching at 4x and 6x or tuning OpenCV's decoding
    # did not raise it (measured): the absolute rate of half the views is missed, said so (the
    # strict xfail row); the row after it holds the comparison with OpenCV
    pytest.param("aprilgrid:3x2:60:0.3", (320, 240), None, 10.0, 0.5,
                 marks=pytest.mark.xfail(strict=True, reason="Kalibr AprilGrid at 320x240: 2 of 6 views")),
    ("aprilgrid:3x2:60:0.3", (320, 240), None, 10.0, 0.0),
])
def test_ir_detection_at_least_opencvs(spec, size, distance, margin, min_rate):
    """Dark 16-bit ToF IR (black = half the white, shot noise), 320x240 and 160x120: tofcal
    finds the board in at least as many views as OpenCV's detector alone (and in at least
    ``min_rate`` of them) and is at least as accurate on the points both find."""
    rate, rate_cv, med, both = _ir_against_opencv(spec, size, distance, margin)
    assert rate >= rate_cv and rate >= min_rate, (rate, rate_cv)
    assert med <= IR_MEDIAN_PX[size], med
    if both:
        e_us = np.concatenate([a for a, _ in both])
        e_cv = np.concatenate([c for _, c in both])
        assert np.median(e_us) <= np.median(e_cv)


def _warp_marker(img, dictionary, marker_id, quad_px):
    """Paint marker ``marker_id`` (black border, white surround) into the quadrilateral quad_px."""
    n = dictionary.markerSize + 2
    tile = cv2.aruco.generateImageMarker(dictionary, int(marker_id), 20 * n, borderBits=1)
    src = np.array([[0, 0], [20 * n, 0], [20 * n, 20 * n], [0, 20 * n]], np.float32) - 0.5
    H = cv2.getPerspectiveTransform(src, quad_px.astype(np.float32))
    h, w = img.shape[:2]
    warped = cv2.warpPerspective(tile, H, (w, h), flags=cv2.INTER_AREA)
    mask = cv2.warpPerspective(np.full_like(tile, 255), H, (w, h)) > 127
    out = img.copy()
    grey = (0.15 + 0.7 * warped.astype(float) / 255.0) * 255.0
    for c in range(3):
        out[..., c] = np.where(mask, grey, out[..., c]).astype(np.uint8)
    return out


def test_wrong_or_foreign_ids_never_make_corners():
    """A marker of the board's dictionary with a board id printed somewhere else (a foreign
    copy) and a board marker overprinted with another board id: the layout check drops both,
    and no corner is more than a pixel from the truth; a lone foreign marker is no board."""
    cfg, rig, poses = _views(CHARUCO, (320, 240), 1, seed=4)
    b = cfg.board_obj
    p = poses[0]
    img = render_rgb(p, rig, cfg, np.random.default_rng([4, 100, 0]))
    d0 = detect_coded(img, b, camera="rgb")
    assert d0.found and d0.quality["rejected_markers"] == 0
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    ids, corners_mm, _ = marker_layout(b)
    mk = lambda k: _truth_px(np.column_stack([corners_mm[k], np.zeros(4)]), p.R_rgb_board,  # noqa: E731
                             p.t_rgb_board_mm, rig.rgb)
    # overprint marker ids[2] with ids[9] in place: a wrong id on the board
    bad = _warp_marker(img, dictionary, ids[9], mk(2))
    # a foreign copy of ids[4] in the background, away from the board
    hull = cv2.convexHull(d0.points_px.astype(np.float32)).reshape(-1, 2)
    side = float(np.linalg.norm(mk(4)[1] - mk(4)[0]))
    for cx, cy in ((40 + side, 40 + side), (600 - side, 40 + side), (40 + side, 440 - side), (600 - side, 440 - side)):
        if cv2.pointPolygonTest(hull, (cx, cy), True) < -3 * side:
            break
    a = 0.6 * side  # a marker a little larger than the board's
    quad = np.array([[cx - a, cy - a], [cx + a, cy - a], [cx + a, cy + a], [cx - a, cy + a]])
    bad = _warp_marker(bad, dictionary, ids[4], quad)
    found_ids = cv2.aruco.ArucoDetector(dictionary).detectMarkers(bad)[1].ravel().tolist()
    assert found_ids.count(int(ids[4])) == 2 and found_ids.count(int(ids[9])) == 2  # both planted markers decode
    d = detect_coded(bad, b, camera="rgb")
    assert d.found and d.quality["rejected_markers"] >= 2
    tr = _truth_px(b.object_points(), p.R_rgb_board, p.t_rgb_board_mm, rig.rgb)
    err = np.linalg.norm(d.points_px - tr[d.ids], axis=1)
    assert err.max() < 1.0, err.max()
    # the foreign marker alone (the board covered): no board, no ids
    lone = np.full_like(img, 180)
    lone = _warp_marker(lone, dictionary, ids[4], quad)
    d1 = detect_coded(lone, b, camera="rgb")
    assert not d1.found and len(d1.ids) == 0


# --- partial views and the joint solve ------------------------------------------------------

@pytest.fixture(scope="module")
def charuco_set(tmp_path_factory):
    """12 views of a ChArUco board (3 partial: a quarter to a half outside the RGB image),
    640x480 RGB, 320x240 ToF, detected and calibrated jointly (RGB + IR + depth)."""
    from tofcal.calibrate import calibrate_pair

    out = tmp_path_factory.mktemp("charuco_set")
    cfg = SynthConfig(board=CHARUCO, n_views=12, seed=5, rgb_size=(640, 480), tof_size=(320, 240),
                      partial_views=3)
    truth = synthesize(cfg, out)
    cal = calibrate_pair(out, cfg.board_obj)
    return cfg, truth, cal


def test_partial_views_detected_and_used(charuco_set):
    cfg, truth, cal = charuco_set
    b = cfg.board_obj
    partial = [v for v in truth["views"] if v["partial"]]
    assert len(partial) == 3
    used_partial = 0
    for v in partial:
        vis = set(v["rgb_visible_ids"])
        assert 0 < len(vis) < b.n_points  # the renderer put part of the board outside
        d = cal.detections.get(v["view"], "rgb")
        if not d.found:
            continue
        assert set(d.ids.tolist()) <= vis and d.n_points < b.n_points  # ids say which corners
        tr = np.asarray(v["rgb_points_px"])
        assert np.median(np.linalg.norm(d.points_px - tr[d.ids], axis=1)) < RGB_MEDIAN_PX
        row = next(r for r in cal.results["cameras"]["rgb"]["per_view"] if r["view"] == v["view"])
        assert not row["excluded"] and row["n_points"] == d.n_points
        used_partial += 1
    assert used_partial >= 2


def test_stereo_calibration_recovers_truth(charuco_set):
    """Every estimate within 4 of its standard errors (the covariance of the solve, scaled by
    the estimated noise) of the truth: intrinsics, ToF->RGB extrinsics, depth model; depth
    residuals included."""
    cfg, truth, cal = charuco_set
    d = cal.results
    assert d["solve"]["use_depth"] and d["depth_residuals"]
    for cam in ("rgb", "tof"):
        K, Kt = np.asarray(d["cameras"][cam]["K"]), np.asarray(truth["cameras"][cam]["K"])
        std = d["cameras"][cam]["std"]
        for name, (r, c) in {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}.items():
            assert abs(K[r, c] - Kt[r, c]) <= 4 * std[name] + 1e-9, (cam, name, K[r, c], Kt[r, c], std[name])
    e, et = d["extrinsics"]["tof_to_rgb"], truth["extrinsics"]["tof_to_rgb"]
    dt = np.abs(np.asarray(e["t_mm"]) - np.asarray(et["t_mm"]))
    assert np.all(dt <= 4 * np.asarray(e["std"]["t_mm"])), (dt, e["std"]["t_mm"])
    dR = np.asarray(e["R"]) @ np.asarray(et["R"]).T
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    assert ang <= 4 * e["std"]["rotation_deg"], (ang, e["std"]["rotation_deg"])
    dm, dmt = d["depth_model"], truth["depth_model"]
    assert abs(dm["scale"] - dmt["scale"]) <= 4 * dm["std"]["scale"]
    assert abs(dm["offset_mm"] - dmt["offset_mm"]) <= 4 * dm["std"]["offset_mm"]


def test_capture_check_counts_partial_views(charuco_set):
    """capture-check's RGB coverage counts every point of every found RGB detection of a
    coded board, partial views (and views the ToF missed) included."""
    from tofcal.check.run import run_check

    cfg, truth, cal = charuco_set
    rep = run_check(cal.capture_set, cfg.board_obj, detection_set=cal.detections, jobs=1, show_progress=False)
    grid = np.asarray(rep.summary["coverage"]["rgb"]["grid"])
    found = cal.detections.found("rgb")
    assert any(truth["views"][int(d.view)]["partial"] for d in found)
    assert grid.sum() == sum(d.n_points for d in found)


def test_coded_boards_bypass_the_half_turn_relabelling(charuco_set):
    """reconcile_order (the checkerboard's 180-degree ambiguity between cameras) leaves a
    coded board's ids alone, even ids a checkerboard would relabel: markers name the corners."""
    from tofcal.camera import CameraModel
    from tofcal.solve.rig import RigView, reconcile_order, rotated_ids

    cfg, truth, _ = charuco_set
    b = cfg.board_obj
    views = []
    for v in truth["views"][:6]:
        ids = np.arange(b.n_points)
        turned = rotated_ids(ids, b.cols, b.rows, 2)  # what a turned checkerboard labelling looks like
        views.append(RigView(v["view"], {"rgb": (ids, np.asarray(v["rgb_points_px"])),
                                         "tof": (turned, np.asarray(v["tof_points_px"]))}))
    before = [v.points["tof"][0].copy() for v in views]
    rgb, tof = (CameraModel.from_dict(truth["cameras"][c]) for c in ("rgb", "tof"))
    assert reconcile_order(views, b, "rgb", rgb, "tof", tof) == []
    assert all(np.array_equal(v.points["tof"][0], t) for v, t in zip(views, before))
    # the same observations on a checkerboard of the same grid would be relabelled
    checker = Board.parse(f"checkerboard:{b.cols}x{b.rows}:{b.pitch_mm:g}")
    assert reconcile_order(views, checker, "rgb", rgb, "tof", tof)
