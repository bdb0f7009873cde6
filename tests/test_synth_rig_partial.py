"""Partial views on the N-camera rigs (issue 18): the board partly outside the reference
camera's image, the other cameras seeing what they see; their truth, the CLI option, and a
rig calibration that uses them."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.errors import InputError
from tofcal.formats.results import read_json
from tofcal.geometry import project_points
from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig, plan_views, rig_preset, synthesize_rig

CHARUCO = "charuco:6x5:50:37:DICT_4X4_50"


def test_plan_views_puts_partial_views_last():
    cams, ref = rig_preset("robot")
    plans = plan_views("robot", cams, ref, 14, partial=4)
    assert [p.role for p in plans[10:]] == ["partial"] * 4
    assert all(p.anchor == ref and p.partial == (ref,) and not p.must_see for p in plans[10:])
    # the special views stay among the whole-board views, as for a set of 10
    assert [p.role for p in plans[:10]] == [p.role for p in plan_views("robot", cams, ref, 10)]
    assert plans[0].role == "all"
    assert plan_views("robot", cams, ref, 14) == plan_views("robot", cams, ref, 14, partial=0)
    with pytest.raises(InputError, match="partial views must be between 0 and the 3 views"):
        plan_views("robot", cams, ref, 3, partial=4)


@pytest.fixture(scope="module")
def robot_partial(tmp_path_factory):
    """The robot at half size, 6 views of a ChArUco board, the last 2 partial (no noise, light
    supersampling: the truth and the geometry are what is tested here)."""
    out = tmp_path_factory.mktemp("robot_partial")
    cfg = RigSynthConfig("robot", scale=0.5, synth=SynthConfig(
        board=CHARUCO, n_views=6, seed=3, partial_views=2, noise=False, supersample=2, tof_supersample=2,
        border_margin_px=5.0))
    return synthesize_rig(cfg, out), out


def test_rig_partial_views_truth(robot_partial):
    """The last views show the board a quarter to a half outside the reference (left) image:
    the truth lists, per camera, the ids its image shows, and they are the points the true
    projection puts inside the image."""
    truth, out = robot_partial
    b = Board.parse(CHARUCO)
    obj = b.object_points()
    views = truth["views"]
    assert [v["role"] == "partial" for v in views] == [False] * 4 + [True] * 2
    assert [v["partial"] for v in views] == [False] * 4 + [True] * 2
    for v in views:
        assert set(v["visible_ids"]) == {"left", "right", "tof"}
    for v in views[4:]:
        assert v["visible"] == [] and v["anchor"] == "left"
        ids = v["visible_ids"]["left"]
        assert 0 < len(ids) < b.n_points  # partly outside: some of the board, never all of it
        # the ids are those whose true projection lies inside the left image
        R, t = np.array(v["R_left_board"]), np.array(v["t_left_board_mm"])
        left = truth["cameras"]["left"]
        from tofcal.camera import CameraModel

        px = project_points(obj @ R.T + t, CameraModel.from_dict(left))
        w, h = left["image_size"]
        inside = np.flatnonzero((px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5)
                                & (px[:, 1] <= h - 0.5))
        assert ids == inside.tolist()
    for v in views[:4]:
        for name in v["visible"]:
            assert len(v["visible_ids"][name]) == b.n_points
    assert read_json(out / "truth.json")["synth"]["partial_views"] == 2


def test_cli_partial_views_on_rigs(run_cli, tmp_path):
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "robot", "--partial-views", "2")
    assert code == 2 and "must be seen whole" in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "phone", "--board", CHARUCO, "--views", "3",
                              "--partial-views", "4")
    assert code == 2 and "between 0 and the 3 views" in stderr
    assert not (tmp_path / "x").exists()


def test_rig_capture_check_counts_partial_views(robot_partial):
    """capture-check on a rig: the reference camera's coverage counts the points of its partial
    views (a view found with >= 6 points is usable by that camera, seen whole or not)."""
    from tofcal.capture import load_capture_set
    from tofcal.check.run import run_check
    from tofcal.detect.stage import detect_set

    truth, out = robot_partial
    b = Board.parse(CHARUCO)
    cs = load_capture_set(out)
    ds = detect_set(cs, b, cameras=["left"], jobs=1, progress=False)
    found = [d for d in ds.of("left") if d.found]
    partial = [d for d in found if truth["views"][int(d.view)]["partial"]]
    assert partial, "the left camera should find the board in a partial view"
    for d in partial:
        assert d.n_points < b.n_points
    rep = run_check(cs, b, detection_set=ds, jobs=1, show_progress=False)
    left = rep.summary["cameras"]["left"]
    assert all(d.view in left["usable_views"] for d in partial)
    assert np.asarray(left["coverage"]["grid"]).sum() == sum(d.n_points for d in found)


def _partial_views(board, cams, *, n, seed, ref="left"):
    """``n`` ideal views of ``board`` with its centre near the corners of the reference
    image, so that it is partly outside it: per camera the ids its image shows (>= 6), true
    projections + the camera's noise (tests/rig_sim.py's sigmas)."""
    from tofcal.geometry import R_from_rvec, undistort_pixels
    from tofcal.solve.rig import RigView
    from tofcal.synth import visible_ids

    rng = np.random.default_rng(seed)
    obj = board.object_points()
    refc = next(c for c in cams if c.name == ref)
    w, h = refc.model.image_size
    views = []
    while len(views) < n:
        corner = np.array([rng.choice([0.0, w - 1.0]), rng.choice([0.0, h - 1.0])])
        px = corner + rng.uniform(-0.05, 0.05, 2) * [w, h]
        ray = np.append(undistort_pixels(px[None], refc.model)[0], 1.0)
        z = rng.uniform(600.0, 900.0)
        R = R_from_rvec(np.radians(rng.uniform(-25, 25, 3) * [1, 1, 0.5]))
        t = z * ray - R @ np.array([*board.centre_mm, 0.0])
        v = RigView(f"p{len(views):03d}")
        for c in cams:
            P = (obj @ R.T + t - c.t_ref_cam_mm) @ c.R_ref_cam
            ids = visible_ids(P, c.model)
            if len(ids) >= 6:
                uv = project_points(P[ids], c.model)
                v.points[c.name] = (ids, uv + rng.normal(0.0, c.sigma_px, uv.shape))
        n_ref = v.n(ref)
        if 0.3 * len(obj) <= n_ref <= 0.75 * len(obj):  # a quarter to a half (and more) outside
            views.append(v)
    return views


def _corner_rms(est, true, *, corner=0.15, step=8):
    """RMS px difference of the true rays through the outer 15 % x 15 % of each image corner,
    projected by ``est`` (bench/coded.py's figure)."""
    from tofcal.geometry import undistort_pixels

    w, h = true.image_size
    u, v = np.meshgrid(np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float))
    px = np.column_stack([u.ravel(), v.ravel()])
    fu, fv = px[:, 0] / (w - 1), px[:, 1] / (h - 1)
    px = px[(np.minimum(fu, 1 - fu) <= corner) & (np.minimum(fv, 1 - fv) <= corner)]
    xy = undistort_pixels(px, true)
    d = project_points(np.column_stack([xy, np.ones(len(xy))]), est) - px
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def test_rig_solve_uses_partial_views():
    """tofcal.solve.rig.calibrate_rig on the robot rig with a ChArUco board (ideal detections,
    tests/rig_sim.py's noise): 16 whole-board views, then the same plus 8 partial ones (the board
    over a corner of the left image). The partial views' points are used, the image corners of
    the left camera and the ToF are predicted better, and the result meets issue 12's goals."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from rig_sim import make_ideal_rig, robot_rig

    from tofcal.geometry import rotation_angle_deg
    from tofcal.solve.rig import calibrate_rig

    board = Board.parse("charuco:10x7:40:30:DICT_4X4_50")
    cams = robot_rig()
    whole, rig = make_ideal_rig(board, cams, n_views=16, seed=5, spread=(0.3, 0.25))
    part = _partial_views(board, cams, n=8, seed=6)
    res_w = calibrate_rig(whole, board, rig.rig_cameras())
    res_p = calibrate_rig(whole + part, board, rig.rig_cameras())
    assert len(res_p.views) == len(whole) + len(part) and not res_p.excluded
    # every partial view's points are residuals of the solve, in every camera that saw them
    for v in part:
        for name, (ids, _) in v.points.items():
            assert res_p.residuals[name][v.view].shape == (len(ids), 2), (v.view, name)
    # what partial views buy: the image corners (whole views never reach them) of the reference
    # camera, whose corners the views are put over, and of the ToF, which sees most of them.
    # Measured (these seeds): left 0.375 -> 0.236 px RMS, ToF 4.69 -> 0.048 px; the right
    # camera sees less of them and is not better (0.208 against 0.219 px): no claim on it
    for name in ("left", "tof"):
        c = rig.cam(name)
        a, b = _corner_rms(res_w.cameras[name], c.model), _corner_rms(res_p.cameras[name], c.model)
        assert b < a, (name, a, b)
    # issue 12's goals (tests/test_rig.py): colour pair 0.3 mm / 0.02 deg, ToF 1 mm / 0.03 deg,
    # colour f 0.03 %, ToF f 0.1 %
    for name, t_lim, r_lim in (("right", 0.3, 0.02), ("tof", 1.0, 0.03)):
        c = rig.cam(name)
        t = float(np.linalg.norm(res_p.t_ref_cam_mm[name] - c.t_ref_cam_mm))
        r = rotation_angle_deg(res_p.R_ref_cam[name], c.R_ref_cam)
        assert t < t_lim and r < r_lim, (name, t, r)
    for name, lim in (("left", 0.03), ("right", 0.03), ("tof", 0.1)):
        c = rig.cam(name)
        assert 100 * abs(res_p.cameras[name].fx / c.model.fx - 1) < lim, name
        assert 100 * abs(res_p.cameras[name].fy / c.model.fy - 1) < lim, name
